#version 330
#include "common.glsl"
uniform vec3 u_color;
in vec3 v_world;
in vec3 v_normal;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float diff = max(dot(n, u_sun), 0.0);
    f_color = vec4(fogged(u_color * (0.55 + 0.45 * diff), v_world), 1.0);
}
