#version 330
uniform vec4 u_tan;        // tan of the left, right, up, down angles
uniform mat3 u_eye_rot;    // eye-to-world rotation
in vec2 in_ndc;
out vec3 v_dir;
void main() {
    vec2 t = (in_ndc + 1.0) * 0.5;
    vec3 d = vec3(mix(u_tan.x, u_tan.y, t.x), mix(u_tan.w, u_tan.z, t.y), -1.0);
    v_dir = u_eye_rot * d;
    gl_Position = vec4(in_ndc, 1.0, 1.0);  // on the far plane, behind everything
}
