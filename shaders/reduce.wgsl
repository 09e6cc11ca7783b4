// Per frame: the mean of its K candidates and their spread (lift::select: the mean over
// candidates and points of |X_k - mean|), in metres after de-normalisation
// x_m = x std + mean per axis. Layout "reduce" in src/gpu/pipelines.rs.
//!include math.wgsl

struct ReduceParams {
    frames: u32,
    k: u32,
    points: u32,
    _pad0: u32,
    norm_mean: vec4<f32>,  // xyz
    norm_std: vec4<f32>,   // xyz
}

@group(0) @binding(0) var<storage, read> x: array<f32>;              // (F K, 3N) normalised
@group(0) @binding(1) var<storage, read_write> mean_m: array<f32>;   // (F, 3N) metres
@group(0) @binding(2) var<storage, read_write> spread_m: array<f32>; // (F) metres
@group(0) @binding(3) var<uniform> rp: ReduceParams;  // uniform ReduceParams (struct above)

fn metres(v: f32, axis: u32) -> f32 {
    return v * rp.norm_std[axis] + rp.norm_mean[axis];
}

// One invocation per (frame, coordinate).
@compute @workgroup_size(64)
fn cand_mean(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = flat_index(gid, nwg);
    let n3 = 3u * rp.points;
    if (idx >= rp.frames * n3) {
        return;
    }
    let f = idx / n3;
    let j = idx % n3;
    var s = 0.0;
    for (var k = 0u; k < rp.k; k = k + 1u) {
        s = s + metres(x[(f * rp.k + k) * n3 + j], j % 3u);
    }
    mean_m[idx] = s / f32(rp.k);
}

// One invocation per frame, after cand_mean.
@compute @workgroup_size(64)
fn cand_spread(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let f = flat_index(gid, nwg);
    if (f >= rp.frames) {
        return;
    }
    let n3 = 3u * rp.points;
    var total = 0.0;
    for (var k = 0u; k < rp.k; k = k + 1u) {
        let row = (f * rp.k + k) * n3;
        var s = 0.0;
        for (var p = 0u; p < rp.points; p = p + 1u) {
            var d = vec3<f32>(0.0);
            for (var a = 0u; a < 3u; a = a + 1u) {
                d[a] = metres(x[row + 3u * p + a], a) - mean_m[f * n3 + 3u * p + a];
            }
            s = s + length(d);
        }
        total = total + s / f32(rp.points);
    }
    spread_m[f] = total / f32(rp.k);
}
