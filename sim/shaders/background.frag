#version 330
#include "common.glsl"
uniform vec3 u_zenith;
uniform vec3 u_horizon;
uniform vec3 u_ground;
in vec3 v_dir;
out vec4 f_color;
void main() {
    vec3 d = normalize(v_dir);
    if (d.z < -1e-4 && u_eye.z > 0.0) {
        float t = -u_eye.z / d.z;
        vec3 hit = u_eye + t * d;
        vec3 c = u_ground * (1.0 - 0.35 * grid_line(hit.xy));
        f_color = vec4(fogged(c * (0.62 + 0.38 * u_sun.z), hit), 1.0);
    } else {
        f_color = vec4(mix(u_horizon, u_zenith, sqrt(clamp(d.z, 0.0, 1.0))), 1.0);
    }
}
