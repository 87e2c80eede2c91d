#version 330
#include "common.glsl"
uniform vec3 u_color;
in vec3 v_world;
in vec3 v_normal;
out vec4 f_color;
void main() {
    float diff = max(dot(normalize(v_normal), u_sun), 0.0);
    f_color = vec4(fogged(u_color * (0.8 + 0.2 * diff), v_world), 1.0);
}
