#version 330
uniform mat4 u_viewproj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 i_center;
in vec3 i_half;
in vec2 i_rot;    // cos, sin of the yaw
in vec4 i_color;  // rgb, grid strength
out vec3 v_world;
out vec3 v_local; // position in the box's axes (not centred), for the grid
out vec3 v_lnormal;
out vec3 v_normal;
out vec4 v_color;
void main() {
    vec3 l = in_pos * i_half;
    float c = i_rot.x, s = i_rot.y;
    vec3 w = vec3(c * l.x - s * l.y, s * l.x + c * l.y, l.z) + i_center;
    vec3 cr = vec3(c * i_center.x + s * i_center.y, -s * i_center.x + c * i_center.y, i_center.z);
    v_local = l + cr;
    v_lnormal = in_normal;
    v_normal = vec3(c * in_normal.x - s * in_normal.y, s * in_normal.x + c * in_normal.y,
                    in_normal.z);
    v_world = w;
    v_color = i_color;
    gl_Position = u_viewproj * vec4(w, 1.0);
}
