// Group normalisation of (B, C) activations (nn::layers::GroupNorm1d): C split into G
// groups of C / G channels, each normalised over its channels (biased variance, eps),
// then the per-channel affine; optionally SiLU, optionally added into `out` (the score
// network's residual h = h + sub(sub(h))). Layout "groupnorm" in src/gpu/pipelines.rs.
//!include math.wgsl

struct GroupNormParams {
    rows: u32,
    channels: u32,
    groups: u32,
    // bit 0: SiLU after the affine, bit 1: out += result instead of out = result
    flags: u32,
    // 1 / (C / G) as candle's mean computes it (f64 then f32)
    inv_n: f32,
    eps: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;          // (B, C)
@group(0) @binding(1) var<storage, read> gamma: array<f32>;      // (C) norm.weight
@group(0) @binding(2) var<storage, read> beta: array<f32>;       // (C) norm.bias
@group(0) @binding(3) var<storage, read_write> out: array<f32>;  // (B, C)
@group(0) @binding(4) var<uniform> gp: GroupNormParams;  // uniform GroupNormParams (struct above)

// One invocation per (row, group): two passes over the group's channels, as candle does
// (mean, then the mean of the centred squares).
@compute @workgroup_size(64)
fn groupnorm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = flat_index(gid, nwg);
    if (idx >= gp.rows * gp.groups) {
        return;
    }
    let row = idx / gp.groups;
    let g = idx % gp.groups;
    let cg = gp.channels / gp.groups;
    let base = row * gp.channels + g * cg;
    var sum = 0.0;
    for (var c = 0u; c < cg; c = c + 1u) {
        sum = sum + x[base + c];
    }
    let mean = sum * gp.inv_n;
    var sq = 0.0;
    for (var c = 0u; c < cg; c = c + 1u) {
        let d = x[base + c] - mean;
        sq = sq + d * d;
    }
    let sd = sqrt(sq * gp.inv_n + gp.eps);
    for (var c = 0u; c < cg; c = c + 1u) {
        let ch = g * cg + c;
        var v = (x[base + c] - mean) / sd * gamma[ch] + beta[ch];
        if ((gp.flags & 1u) != 0u) {
            v = silu_f(v);
        }
        if ((gp.flags & 2u) != 0u) {
            v = out[base + c] + v;
        }
        out[base + c] = v;
    }
}
