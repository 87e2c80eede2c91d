// Shared by the fragment shaders: lighting inputs, fog and the grid lines.
// Each fragment shader pulls it in with an include line, expanded by sim/render.py.
uniform vec3 u_eye;
uniform vec3 u_sun;
uniform vec3 u_fog_color;
uniform float u_fog;
uniform float u_grid;

float grid_line(vec2 uv) {
    vec2 g = uv / u_grid;
    vec2 w = max(fwidth(g), vec2(1e-5));
    vec2 d = abs(fract(g - 0.5) - 0.5) / w;
    float line = 1.0 - clamp(min(d.x, d.y) - 0.5, 0.0, 1.0);
    // fade the lines out where the cells get smaller than a few pixels (no moire)
    return line * clamp(1.6 - 4.0 * max(w.x, w.y), 0.0, 1.0);
}

vec3 fogged(vec3 c, vec3 world) {
    float f = exp(-u_fog * length(world - u_eye));
    return mix(u_fog_color, c, f);
}
