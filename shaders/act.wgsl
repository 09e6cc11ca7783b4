// Element-wise activations (candle's silu and its tanh-approximation gelu) on a flat
// array; the score network fuses them into linear.wgsl and groupnorm.wgsl instead.
// Layout "act" in src/gpu/pipelines.rs.
//!include math.wgsl

struct ActParams {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;          // (n)
@group(0) @binding(1) var<storage, read_write> out: array<f32>;  // (n)
@group(0) @binding(2) var<uniform> ap: ActParams;  // uniform ActParams (struct above)

@compute @workgroup_size(64)
fn silu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i < ap.n) {
        out[i] = silu_f(x[i]);
    }
}

@compute @workgroup_size(64)
fn gelu(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i < ap.n) {
        out[i] = gelu_f(x[i]);
    }
}
