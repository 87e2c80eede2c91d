#version 330
#include "common.glsl"
in vec3 v_world;
in vec3 v_local;
in vec3 v_lnormal;
in vec3 v_normal;
in vec4 v_color;
out vec4 f_color;
void main() {
    vec3 an = abs(v_lnormal);
    vec2 uv = an.z > 0.5 ? v_local.xy : (an.x > 0.5 ? v_local.yz : v_local.xz);
    vec3 base = v_color.rgb * (1.0 - v_color.a * grid_line(uv));
    float diff = max(dot(normalize(v_normal), u_sun), 0.0);
    f_color = vec4(fogged(base * (0.62 + 0.38 * diff), v_world), 1.0);
}
