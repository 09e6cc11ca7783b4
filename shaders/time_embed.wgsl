// Sinusoidal embedding of diffusion time (nn::layers::time_embedding): label = 999 t,
// out[r] = [sin(label f_k), cos(label f_k)] for k < half, with the frequencies f_k
// computed on the CPU exactly as candle's reference does (f64, then f32).
// Layout "time_embed" in src/gpu/pipelines.rs.
//!include math.wgsl

struct TimeParams {
    rows: u32,
    half: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> t: array<f32>;          // (T) times
@group(0) @binding(1) var<storage, read> freqs: array<f32>;      // (half)
@group(0) @binding(2) var<storage, read_write> out: array<f32>;  // (T, 2 half)
@group(0) @binding(3) var<uniform> tp: TimeParams;  // uniform TimeParams (struct above)

@compute @workgroup_size(64)
fn time_embed(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = flat_index(gid, nwg);
    if (idx >= tp.rows * tp.half) {
        return;
    }
    let r = idx / tp.half;
    let k = idx % tp.half;
    let label = t[r] * 999.0;
    let sc = sincos_acc(label * freqs[k]);
    out[r * 2u * tp.half + k] = sc.x;
    out[r * 2u * tp.half + tp.half + k] = sc.y;
}
