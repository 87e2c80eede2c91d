#version 330
uniform mat4 u_viewproj;
in vec3 in_pos;
in vec2 in_uv;
in float in_alpha;
out vec3 v_world;
out vec2 v_uv;
out float v_alpha;
void main() {
    v_world = in_pos;
    v_uv = in_uv;
    v_alpha = in_alpha;
    gl_Position = u_viewproj * vec4(in_pos, 1.0);
}
