#version 330
uniform mat4 u_viewproj;
uniform vec3 u_right;   // camera right (horizontal), the same for both eyes
uniform float u_scale;
in vec3 in_pos;
in vec3 in_normal;
in vec4 i_star;   // centre, trigger radius
in float i_visible;
out vec3 v_world;
out vec3 v_normal;
void main() {
    if (i_visible < 0.5) {
        gl_Position = vec4(0.0, 0.0, 2.0, 1.0);  // outside the clip volume: culled
        v_world = vec3(0.0);
        v_normal = vec3(0.0, 0.0, 1.0);
        return;
    }
    vec3 up = vec3(0.0, 0.0, 1.0);
    vec3 toward = cross(u_right, up);  // horizontal, towards the camera
    vec3 p = in_pos * i_star.w * u_scale;
    vec3 w = i_star.xyz + p.x * u_right + p.y * toward + p.z * up;
    v_normal = in_normal.x * u_right + in_normal.y * toward + in_normal.z * up;
    v_world = w;
    gl_Position = u_viewproj * vec4(w, 1.0);
}
