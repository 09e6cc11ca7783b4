// The fused DDIM update over frames x K candidates (diffusion::ddim_sample): noise drawn
// in place from each frame's own Philox stream stream_id(frame, step) = 1024 frame + step,
// so a frame's samples do not depend on which frames share its batch.
//   init:  x = z0 (pure noise) or x = sqrt(ab) prev + sqrt(1 - ab) z0
//   step:  x0 = (x - sqrt(1 - ab) eps) / sqrt(ab); x = sqrt(ab') x0 + c2 eps [+ c1 z]
// The f32 coefficients are made on the CPU from f64, as candle's affine does.
// One invocation per Philox block: 4 consecutive elements of one frame's K x 3N block.
// Layout "ddim" in src/gpu/pipelines.rs.
//!include math.wgsl

struct DdimParams {
    seed: vec2<u32>,      // (lo, hi)
    per_frame: u32,       // K * 3N elements of one frame
    frames: u32,
    blocks_per_frame: u32,  // ceil(per_frame / 4)
    // 0: x = z0, 1: x = init_a prev + init_b z0
    init_mode: u32,
    init_a: f32,
    init_b: f32,
}

// One 256-byte entry per sampler step (dynamic offset).
struct DdimStep {
    index: u32,
    noise_step: u32,   // step + 1: the stream step of this update's noise
    use_noise: u32,    // c1 > 0
    _pad0: u32,
    m_eps: f32,        // sqrt(1 - ab)
    inv_sqrt_ab: f32,  // 1 / sqrt(ab)
    sqrt_abn: f32,     // sqrt(ab')
    c1: f32,
    c2: f32,
}

@group(0) @binding(0) var<storage, read_write> x: array<f32>;    // (F K, 3N) samples, in place
@group(0) @binding(1) var<storage, read> eps: array<f32>;        // (F K, 3N) predicted noise
@group(0) @binding(2) var<storage, read> prev: array<f32>;       // (F K, 3N) online start
@group(0) @binding(3) var<storage, read> streams: array<vec2<u32>>;  // (F) 1024 frame, (lo, hi)
@group(0) @binding(4) var<uniform> dp: DdimParams;  // uniform DdimParams (struct above)
@group(1) @binding(0) var<uniform> st: DdimStep;                 // one entry of the step table

@compute @workgroup_size(64)
fn ddim_init(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = flat_index(gid, nwg);
    if (idx >= dp.frames * dp.blocks_per_frame) {
        return;
    }
    let f = idx / dp.blocks_per_frame;
    let b = idx % dp.blocks_per_frame;
    let z = normals4(dp.seed, streams[f], b);
    for (var c = 0u; c < 4u; c = c + 1u) {
        let j = 4u * b + c;
        if (j >= dp.per_frame) {
            break;
        }
        let i = f * dp.per_frame + j;
        if (dp.init_mode == 0u) {
            x[i] = z[c];
        } else {
            x[i] = prev[i] * dp.init_a + z[c] * dp.init_b;
        }
    }
}

@compute @workgroup_size(64)
fn ddim_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = flat_index(gid, nwg);
    if (idx >= dp.frames * dp.blocks_per_frame) {
        return;
    }
    let f = idx / dp.blocks_per_frame;
    let b = idx % dp.blocks_per_frame;
    var z = vec4<f32>(0.0);
    if (st.use_noise != 0u) {
        z = normals4(dp.seed, add64(streams[f], st.noise_step), b);
    }
    for (var c = 0u; c < 4u; c = c + 1u) {
        let j = 4u * b + c;
        if (j >= dp.per_frame) {
            break;
        }
        let i = f * dp.per_frame + j;
        let e = eps[i];
        let x0 = (x[i] - e * st.m_eps) * st.inv_sqrt_ab;
        var xn = x0 * st.sqrt_abn + e * st.c2;
        if (st.use_noise != 0u) {
            xn = xn + z[c] * st.c1;
        }
        x[i] = xn;
    }
}
