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
//
// `linear_vec4` is the CPU adapters' kernel where K % 4 == 0 (the caller falls back to
// `linear_regs` otherwise). On llvmpipe (Mesa 22) every storage load is a loop over the 8
// SIMD lanes, one scalar fetch per lane and component, which is nearly all of the time:
// a vec4 load costs about 3 scalar ones, and the FMAs are almost free. So x and w are
// read as vec4 along K, and each invocation computes a 32 x 16 block (rows r0 .. r0 + 31,
// columns c0 + 8 j): 48 vec4 loads per 2048 FMAs. A workgroup is one 8-lane SIMD row,
// a 32 x 128 tile. About 3x linear_regs on lavapipe; the 512 accumulators spill, but
// spills are cheap next to the loads.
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
// The same two buffers viewed as vec4 along K, for `linear_vec4` (bound only where
// K % 4 == 0: every row starts on a vec4 and the buffers hold whole vec4s).
@group(0) @binding(0) var<storage, read> xq: array<vec4<f32>>;  // x as (M, K / 4)
@group(0) @binding(1) var<storage, read> wq: array<vec4<f32>>;  // w as (N, K / 4)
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

// Offsets (in vec4) of rows r0, r0 + s, r0 + 2s, r0 + 3s of a (rows, K / 4) matrix,
// clamped into range: out-of-range rows compute values that are never stored.
fn row_offsets(r0: u32, s: u32, rows: u32, k4: u32) -> vec4<u32> {
    let last = rows - 1u;
    return vec4<u32>(min(r0, last), min(r0 + s, last), min(r0 + 2u * s, last), min(r0 + 3u * s, last)) * k4;
}

// Columns o of a vec4 view at k: a 4 x 4 matrix whose column c is row o[c]'s k-th vec4.
fn load_x4(o: vec4<u32>, k: u32) -> mat4x4<f32> {
    return mat4x4<f32>(xq[o.x + k], xq[o.y + k], xq[o.z + k], xq[o.w + k]);
}

fn load_w4(o: vec4<u32>, k: u32) -> mat4x4<f32> {
    return mat4x4<f32>(wq[o.x + k], wq[o.y + k], wq[o.z + k], wq[o.w + k]);
}

// The raw products of rows r .. r + 3 and columns c, c + 8, c + 16, c + 24 (a[col][row])
// into y; `linear_vec4` then runs the epilogue over them.
fn put_raw(r: u32, c: u32, a: mat4x4<f32>) {
    put_row(r, c, vec4<f32>(a[0][0], a[1][0], a[2][0], a[3][0]));
    put_row(r + 1u, c, vec4<f32>(a[0][1], a[1][1], a[2][1], a[3][1]));
    put_row(r + 2u, c, vec4<f32>(a[0][2], a[1][2], a[2][2], a[3][2]));
    put_row(r + 3u, c, vec4<f32>(a[0][3], a[1][3], a[2][3], a[3][3]));
}

fn put_row(r: u32, c: u32, v: vec4<f32>) {
    if (r >= lp.m) {
        return;
    }
    let o = r * lp.n;
    if (c < lp.n) {
        y[o + c] = v.x;
    }
    if (c + 8u < lp.n) {
        y[o + c + 8u] = v.y;
    }
    if (c + 16u < lp.n) {
        y[o + c + 16u] = v.z;
    }
    if (c + 24u < lp.n) {
        y[o + c + 24u] = v.w;
    }
}

@compute @workgroup_size(8)
fn linear_vec4(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let r0 = wid.y * 32u;
    let c0 = wid.x * 128u + lid.x;
    let k4 = lp.k / 4u;
    // rows r0 + 4 p + (0..3) of x; columns c0 + 32 q + 8 (0..3) of y (rows of w)
    let xo0 = row_offsets(r0, 1u, lp.m, k4);
    let xo1 = row_offsets(r0 + 4u, 1u, lp.m, k4);
    let xo2 = row_offsets(r0 + 8u, 1u, lp.m, k4);
    let xo3 = row_offsets(r0 + 12u, 1u, lp.m, k4);
    let xo4 = row_offsets(r0 + 16u, 1u, lp.m, k4);
    let xo5 = row_offsets(r0 + 20u, 1u, lp.m, k4);
    let xo6 = row_offsets(r0 + 24u, 1u, lp.m, k4);
    let xo7 = row_offsets(r0 + 28u, 1u, lp.m, k4);
    let wo0 = row_offsets(c0, 8u, lp.n, k4);
    let wo1 = row_offsets(c0 + 32u, 8u, lp.n, k4);
    let wo2 = row_offsets(c0 + 64u, 8u, lp.n, k4);
    let wo3 = row_offsets(c0 + 96u, 8u, lp.n, k4);
    // a_p_q[c][r] = y[r0 + 4 p + r, c0 + 32 q + 8 c]: named variables, not an array, so
    // that llvmpipe keeps them in registers
    let z = mat4x4<f32>();
    var a00 = z; var a01 = z; var a02 = z; var a03 = z;
    var a10 = z; var a11 = z; var a12 = z; var a13 = z;
    var a20 = z; var a21 = z; var a22 = z; var a23 = z;
    var a30 = z; var a31 = z; var a32 = z; var a33 = z;
    var a40 = z; var a41 = z; var a42 = z; var a43 = z;
    var a50 = z; var a51 = z; var a52 = z; var a53 = z;
    var a60 = z; var a61 = z; var a62 = z; var a63 = z;
    var a70 = z; var a71 = z; var a72 = z; var a73 = z;
    for (var k = 0u; k < k4; k = k + 1u) {
        let w0 = load_w4(wo0, k);
        let w1 = load_w4(wo1, k);
        let w2 = load_w4(wo2, k);
        let w3 = load_w4(wo3, k);
        // transpose(x) * w: entry [c][r] = dot(x row r, w row c)
        var t = transpose(load_x4(xo0, k));
        a00 += t * w0; a01 += t * w1; a02 += t * w2; a03 += t * w3;
        t = transpose(load_x4(xo1, k));
        a10 += t * w0; a11 += t * w1; a12 += t * w2; a13 += t * w3;
        t = transpose(load_x4(xo2, k));
        a20 += t * w0; a21 += t * w1; a22 += t * w2; a23 += t * w3;
        t = transpose(load_x4(xo3, k));
        a30 += t * w0; a31 += t * w1; a32 += t * w2; a33 += t * w3;
        t = transpose(load_x4(xo4, k));
        a40 += t * w0; a41 += t * w1; a42 += t * w2; a43 += t * w3;
        t = transpose(load_x4(xo5, k));
        a50 += t * w0; a51 += t * w1; a52 += t * w2; a53 += t * w3;
        t = transpose(load_x4(xo6, k));
        a60 += t * w0; a61 += t * w1; a62 += t * w2; a63 += t * w3;
        t = transpose(load_x4(xo7, k));
        a70 += t * w0; a71 += t * w1; a72 += t * w2; a73 += t * w3;
    }
    // Raw products first, then the epilogue in a loop: 512 inlined copies of `store`
    // (with GELU) made llvmpipe's compile ten times slower.
    put_raw(r0, c0, a00); put_raw(r0, c0 + 32u, a01); put_raw(r0, c0 + 64u, a02); put_raw(r0, c0 + 96u, a03);
    put_raw(r0 + 4u, c0, a10); put_raw(r0 + 4u, c0 + 32u, a11); put_raw(r0 + 4u, c0 + 64u, a12); put_raw(r0 + 4u, c0 + 96u, a13);
    put_raw(r0 + 8u, c0, a20); put_raw(r0 + 8u, c0 + 32u, a21); put_raw(r0 + 8u, c0 + 64u, a22); put_raw(r0 + 8u, c0 + 96u, a23);
    put_raw(r0 + 12u, c0, a30); put_raw(r0 + 12u, c0 + 32u, a31); put_raw(r0 + 12u, c0 + 64u, a32); put_raw(r0 + 12u, c0 + 96u, a33);
    put_raw(r0 + 16u, c0, a40); put_raw(r0 + 16u, c0 + 32u, a41); put_raw(r0 + 16u, c0 + 64u, a42); put_raw(r0 + 16u, c0 + 96u, a43);
    put_raw(r0 + 20u, c0, a50); put_raw(r0 + 20u, c0 + 32u, a51); put_raw(r0 + 20u, c0 + 64u, a52); put_raw(r0 + 20u, c0 + 96u, a53);
    put_raw(r0 + 24u, c0, a60); put_raw(r0 + 24u, c0 + 32u, a61); put_raw(r0 + 24u, c0 + 64u, a62); put_raw(r0 + 24u, c0 + 96u, a63);
    put_raw(r0 + 28u, c0, a70); put_raw(r0 + 28u, c0 + 32u, a71); put_raw(r0 + 28u, c0 + 64u, a72); put_raw(r0 + 28u, c0 + 96u, a73);
    if (lp.flags == 0u && ACT == 0u) {
        return;
    }
    // this invocation reads back only what it wrote itself
    for (var i = 0u; i < 32u; i = i + 1u) {
        let r = r0 + i;
        if (r >= lp.m) {
            break;
        }
        for (var j = 0u; j < 16u; j = j + 1u) {
            let c = c0 + 8u * j;
            if (c >= lp.n) {
                break;
            }
            store(r, c, y[r * lp.n + c]);
        }
    }
}
