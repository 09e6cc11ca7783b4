// y = act(x W^T + b + add1 + add2): candle's Linear (weight stored (out, in)) as a tiled
// matmul with the bias, the sampler's time and condition projections and the activation
// fused into the store. Layout "linear" in src/gpu/pipelines.rs.
//
// Tiles: a 16 x 16 workgroup computes a 64 x 64 block of y, each invocation a 4 x 4
// sub-block strided by 16 (rows ty + 16 i, columns tx + 16 j), so that neighbouring
// invocations read neighbouring shared-memory words and write neighbouring columns.
// K advances in slabs of 16 staged in workgroup memory (transposed: [k][m], [k][n]).
// Out-of-range rows, columns and k are zero-filled, so any M, N, K works.
//
// `linear_regs` is the same product for CPU adapters (lavapipe, SwiftShader, WARP),
// where every buffer or workgroup-memory load costs a per-lane loop (~10 ns on llvmpipe)
// and registers are cheap: no shared memory, an 8 x 8 block per invocation (rows
// ty + 8 i, columns tx + 8 j of the workgroup's 64 x 64 tile), 16 loads per 64 FMAs.
//!include math.wgsl

// 0: none, 1: SiLU, 2: GELU (a specialisation constant: one pipeline per activation).
override ACT: u32 = 0u;

const BM: u32 = 64u;
const BN: u32 = 64u;
const BK: u32 = 16u;

struct LinearParams {
    m: u32,
    n: u32,
    k: u32,
    // bit 0: add bias, bit 1: add add1, bit 2: add add2
    flags: u32,
    // row of add1 read for output row r: (a1_div == 0 ? 0 : r / a1_div) + a1_step * step
    a1_div: u32,
    a1_step: u32,
    a2_div: u32,
    a2_step: u32,
}

// The sampler step being recorded (one 256-byte entry per step, dynamic offset).
struct StepIndex {
    index: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;        // (M, K) row-major
@group(0) @binding(1) var<storage, read> w: array<f32>;        // (N, K): Linear weight (out, in)
@group(0) @binding(2) var<storage, read> bias: array<f32>;     // (N), read when flags & 1
@group(0) @binding(3) var<storage, read> add1: array<f32>;     // (R1, N), read when flags & 2
@group(0) @binding(4) var<storage, read> add2: array<f32>;     // (R2, N), read when flags & 4
@group(0) @binding(5) var<storage, read_write> y: array<f32>;  // (M, N) row-major
@group(0) @binding(6) var<uniform> lp: LinearParams;  // uniform LinearParams (struct above)
@group(1) @binding(0) var<uniform> step: StepIndex;            // one entry of the step table

var<workgroup> xs: array<f32, 1024>;  // BK x BM: xs[k * BM + m]
var<workgroup> ws: array<f32, 1024>;  // BK x BN: ws[k * BN + n]

// The fused epilogue: y[r, c] = act(v + bias + add1 + add2).
fn store(r: u32, c: u32, acc: f32) {
    var v = acc;
    if ((lp.flags & 1u) != 0u) {
        v = v + bias[c];
    }
    if ((lp.flags & 2u) != 0u) {
        v = v + add1[add_row(lp.a1_div, lp.a1_step, r) * lp.n + c];
    }
    if ((lp.flags & 4u) != 0u) {
        v = v + add2[add_row(lp.a2_div, lp.a2_step, r) * lp.n + c];
    }
    y[r * lp.n + c] = activate(v, ACT);
}

fn add_row(div: u32, per_step: u32, r: u32) -> u32 {
    var row = per_step * step.index;
    if (div != 0u) {
        row = row + r / div;
    }
    return row;
}

@compute @workgroup_size(16, 16)
fn linear(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let tx = lid.x;
    let ty = lid.y;
    let tid = ty * 16u + tx;
    let m0 = wid.y * BM;
    let n0 = wid.x * BN;
    let kdim = lp.k;

    var acc: array<vec4<f32>, 4>;
    for (var i = 0u; i < 4u; i = i + 1u) {
        acc[i] = vec4<f32>(0.0);
    }

    // Staging: invocation tid loads 4 consecutive k of row tid / 4 of each tile.
    let lrow = tid >> 2u;
    let lk = (tid & 3u) * 4u;
    let xrow = m0 + lrow;
    let wrow = n0 + lrow;

    for (var k0 = 0u; k0 < kdim; k0 = k0 + BK) {
        for (var c = 0u; c < 4u; c = c + 1u) {
            let kk = k0 + lk + c;
            var xv = 0.0;
            var wv = 0.0;
            if (kk < kdim) {
                if (xrow < lp.m) {
                    xv = x[xrow * kdim + kk];
                }
                if (wrow < lp.n) {
                    wv = w[wrow * kdim + kk];
                }
            }
            xs[(lk + c) * BM + lrow] = xv;
            ws[(lk + c) * BN + lrow] = wv;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk = kk + 1u) {
            let a = vec4<f32>(xs[kk * BM + ty], xs[kk * BM + ty + 16u], xs[kk * BM + ty + 32u], xs[kk * BM + ty + 48u]);
            let b = vec4<f32>(ws[kk * BN + tx], ws[kk * BN + tx + 16u], ws[kk * BN + tx + 32u], ws[kk * BN + tx + 48u]);
            acc[0] = acc[0] + a.x * b;
            acc[1] = acc[1] + a.y * b;
            acc[2] = acc[2] + a.z * b;
            acc[3] = acc[3] + a.w * b;
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < 4u; i = i + 1u) {
        let r = m0 + ty + 16u * i;
        if (r >= lp.m) {
            continue;
        }
        for (var j = 0u; j < 4u; j = j + 1u) {
            let c = n0 + tx + 16u * j;
            if (c < lp.n) {
                store(r, c, acc[i][j]);
            }
        }
    }
}

@compute @workgroup_size(8, 8)
fn linear_regs(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let r0 = wid.y * 64u + lid.y;
    let c0 = wid.x * 64u + lid.x;
    let kd = lp.k;
    // Row offsets, clamped into range: out-of-range rows and columns compute garbage
    // that is never stored, without a branch in the k loop.
    var xo: array<u32, 8>;
    var wo: array<u32, 8>;
    for (var i = 0u; i < 8u; i = i + 1u) {
        xo[i] = min(r0 + 8u * i, lp.m - 1u) * kd;
        wo[i] = min(c0 + 8u * i, lp.n - 1u) * kd;
    }
    var lo: array<vec4<f32>, 8>;  // columns j = 0..3
    var hi: array<vec4<f32>, 8>;  // columns j = 4..7
    for (var i = 0u; i < 8u; i = i + 1u) {
        lo[i] = vec4<f32>(0.0);
        hi[i] = vec4<f32>(0.0);
    }
    for (var k = 0u; k < kd; k = k + 1u) {
        let wl = vec4<f32>(w[wo[0] + k], w[wo[1] + k], w[wo[2] + k], w[wo[3] + k]);
        let wh = vec4<f32>(w[wo[4] + k], w[wo[5] + k], w[wo[6] + k], w[wo[7] + k]);
        // unrolled by hand: llvmpipe keeps lo / hi in registers only with constant indices
        var xv = x[xo[0] + k];
        lo[0] = lo[0] + xv * wl;
        hi[0] = hi[0] + xv * wh;
        xv = x[xo[1] + k];
        lo[1] = lo[1] + xv * wl;
        hi[1] = hi[1] + xv * wh;
        xv = x[xo[2] + k];
        lo[2] = lo[2] + xv * wl;
        hi[2] = hi[2] + xv * wh;
        xv = x[xo[3] + k];
        lo[3] = lo[3] + xv * wl;
        hi[3] = hi[3] + xv * wh;
        xv = x[xo[4] + k];
        lo[4] = lo[4] + xv * wl;
        hi[4] = hi[4] + xv * wh;
        xv = x[xo[5] + k];
        lo[5] = lo[5] + xv * wl;
        hi[5] = hi[5] + xv * wh;
        xv = x[xo[6] + k];
        lo[6] = lo[6] + xv * wl;
        hi[6] = hi[6] + xv * wh;
        xv = x[xo[7] + k];
        lo[7] = lo[7] + xv * wl;
        hi[7] = hi[7] + xv * wh;
    }
    for (var i = 0u; i < 8u; i = i + 1u) {
        let r = r0 + 8u * i;
        if (r >= lp.m) {
            break;
        }
        for (var j = 0u; j < 8u; j = j + 1u) {
            let c = c0 + 8u * j;
            if (c >= lp.n) {
                continue;
            }
            if (j < 4u) {
                store(r, c, lo[i][j]);
            } else {
                store(r, c, hi[i][j - 4u]);
            }
        }
    }
}
