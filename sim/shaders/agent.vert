#version 330
uniform mat4 u_viewproj;
uniform float u_radius;
in vec3 in_pos;
in vec3 in_normal;
in vec4 i_agent;  // position, visible flag
out vec3 v_world;
out vec3 v_normal;
void main() {
    if (i_agent.w < 0.5) {
        gl_Position = vec4(0.0, 0.0, 2.0, 1.0);  // crashed or focal: culled
        v_world = vec3(0.0);
        v_normal = vec3(0.0, 0.0, 1.0);
        return;
    }
    vec3 w = i_agent.xyz + in_pos * vec3(u_radius, u_radius, 0.6 * u_radius);
    v_world = w;
    v_normal = in_normal;
    gl_Position = u_viewproj * vec4(w, 1.0);
}
