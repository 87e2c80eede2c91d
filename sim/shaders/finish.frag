#version 330
#include "common.glsl"
uniform vec3 u_light;
uniform vec3 u_dark;
uniform float u_cell;
in vec3 v_world;
in vec2 v_uv;
in float v_alpha;
out vec4 f_color;
void main() {
    vec2 c = floor(v_uv / u_cell);
    float odd = mod(c.x + c.y, 2.0);
    vec3 base = mix(u_light, u_dark, odd);
    f_color = vec4(fogged(base, v_world), v_alpha);
}
