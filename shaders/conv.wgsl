// The keypoint detector's kernels (nn::detector::Program on the device): 2D convolution
// NCHW with the folded batch norm's bias, an optional residual and ReLU fused into the
// store; nearest x2 upsampling plus a skip tensor; and the heatmap decode (argmax and a
// per-axis parabola on the log heat, detect::heatmap::decode). Layout "conv" in
// src/gpu/detector.rs (all three entry points share it; unused slots get a dummy).
//
// conv2d: square maps, k in {1, 3}, stride in {1, 2}, pad k / 2 (specialisation
// constants, so each case is its own pipeline with constant loop bounds). Each invocation
// computes 8 output channels (two vec4) at PX = 8 or 16 neighbouring output pixels of one
// row (16 where rows are that long: src/gpu/detector.rs). Per input channel and kernel row
// it loads the PX - 1 + K (stride 1) or 2 PX - 1 + K (stride 2) input values those pixels
// read once, then for each tap two vec4 of weights, shared by all PX pixels. The weights
// are stored transposed, (Cin, K, K, Coutp) with Cout padded to a multiple of 8 by zeros,
// so that the 8 channels of a tap are two aligned vec4 loads, at the same address for
// every invocation of a workgroup (one channel block per workgroup). The taps are written
// out by hand: llvmpipe keeps values in registers only under constant indices, and
// constant-folds the K / STRIDE / PX branches.
//
// On llvmpipe every storage load inside a loop is a per-lane, per-component loop
// (Mesa 22's emit_load_mem), so the loads per multiply-add set the speed: with k 3,
// stride 1, an invocation loads 10 + 24 words per 192 FMAs at PX 8 and 18 + 24 per 384 at
// PX 16 (the accumulators spill, which costs less). On a GPU the weight loads are
// broadcasts and 64 or 128 accumulators fit in registers.
//
// heat_decode: one workgroup per (batch, keypoint) map; each invocation scans a strided
// part of the map keeping its first maximum, then a tree reduction keeps the larger value
// and, on a tie, the smaller index: the first maximum in row-major order, as the Rust
// loop's `v > best` finds it. The parabola takes the ln(max(v, 1e-6)) differences to the
// peak directly (`ln_ratio`), each to a few ulps, rather than subtracting two f32 logs of
// size ~10: both are <= 0, so the curvature has no cancellation and the offset matches
// the Rust f64 version to ~1e-7 px even on nearly flat peaks (equal neighbours give 0,
// as there).
//!include math.wgsl

override K: u32 = 3u;
override STRIDE: u32 = 1u;
override RELU: u32 = 0u;
override RESIDUAL: u32 = 0u;

// Output pixels per invocation along x: 8 or 16 (two halves of 8 sharing the weights).
override PX: u32 = 8u;
// Output channels per invocation.
const CB: u32 = 8u;
const DECODE_WG: u32 = 64u;

struct ConvParams {
    cin: u32,
    cout: u32,
    // Cout rounded up to a multiple of CB (the weights' and bias's padded width)
    coutp: u32,
    n_in: u32,
    n_out: u32,
    // pixel blocks per output row: ceil(n_out / PX)
    blocks_x: u32,
    _pad0: u32,
    _pad1: u32,
}

struct UpParams {
    // batch x channels
    planes: u32,
    n_in: u32,
    _pad0: u32,
    _pad1: u32,
}

struct DecodeParams {
    // map side
    n: u32,
    // maps decoded per batch item (K)
    keypoints: u32,
    // maps stored per batch item (K + 1: the mask logit follows the heatmaps)
    channels: u32,
    _pad0: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;          // conv: (B, Cin, n_in, n_in); upsample: (B, C, n, n); decode: (B, channels, n, n)
@group(0) @binding(1) var<storage, read> wq: array<vec4<f32>>;   // conv: (Cin, K, K, Coutp / 4): weight (Cout, Cin, K, K) transposed, zero-padded
@group(0) @binding(2) var<storage, read> bias: array<vec4<f32>>; // conv: (Coutp / 4), zero-padded
@group(0) @binding(3) var<storage, read> add: array<f32>;        // conv: residual (B, Cout, n_out, n_out) when RESIDUAL; upsample: skip (B, C, 2n, 2n)
@group(0) @binding(4) var<storage, read_write> y: array<f32>;    // conv: (B, Cout, n_out, n_out); upsample: (B, C, 2n, 2n); decode: (B, K, 3) x, y, confidence
@group(0) @binding(5) var<uniform> cp: ConvParams;    // uniform ConvParams (conv2d)
@group(0) @binding(5) var<uniform> up: UpParams;      // uniform UpParams (upsample2_add)
@group(0) @binding(5) var<uniform> dp: DecodeParams;  // uniform DecodeParams (heat_decode)

// 8 pixels x 8 channels of accumulators: pixel i's channels 0..3 in li, 4..7 in hi.
struct Acc {
    l0: vec4<f32>, h0: vec4<f32>,
    l1: vec4<f32>, h1: vec4<f32>,
    l2: vec4<f32>, h2: vec4<f32>,
    l3: vec4<f32>, h3: vec4<f32>,
    l4: vec4<f32>, h4: vec4<f32>,
    l5: vec4<f32>, h5: vec4<f32>,
    l6: vec4<f32>, h6: vec4<f32>,
    l7: vec4<f32>, h7: vec4<f32>,
}

// One tap: the input values of pixels 0..3 (p) and 4..7 (q) times the 8 channels'
// weights (wl: channels 0..3, wh: 4..7).
fn tap(a: Acc, p: vec4<f32>, q: vec4<f32>, wl: vec4<f32>, wh: vec4<f32>) -> Acc {
    var r: Acc;
    r.l0 = fma(vec4<f32>(p.x), wl, a.l0);
    r.h0 = fma(vec4<f32>(p.x), wh, a.h0);
    r.l1 = fma(vec4<f32>(p.y), wl, a.l1);
    r.h1 = fma(vec4<f32>(p.y), wh, a.h1);
    r.l2 = fma(vec4<f32>(p.z), wl, a.l2);
    r.h2 = fma(vec4<f32>(p.z), wh, a.h2);
    r.l3 = fma(vec4<f32>(p.w), wl, a.l3);
    r.h3 = fma(vec4<f32>(p.w), wh, a.h3);
    r.l4 = fma(vec4<f32>(q.x), wl, a.l4);
    r.h4 = fma(vec4<f32>(q.x), wh, a.h4);
    r.l5 = fma(vec4<f32>(q.y), wl, a.l5);
    r.h5 = fma(vec4<f32>(q.y), wh, a.h5);
    r.l6 = fma(vec4<f32>(q.z), wl, a.l6);
    r.h6 = fma(vec4<f32>(q.z), wh, a.h6);
    r.l7 = fma(vec4<f32>(q.w), wl, a.l7);
    r.h7 = fma(vec4<f32>(q.w), wh, a.h7);
    return r;
}

// x[base + ix], or 0 in the padding (ix outside [0, n)). The index is clamped so that the
// load is always in range and needs no branch.
fn ld(base: u32, ix: i32, n: i32) -> f32 {
    let v = x[base + u32(clamp(ix, 0, n - 1))];
    return select(0.0, v, ix >= 0 && ix < n);
}

// x at ix, ix + step, ix + 2 step, ix + 3 step of one row.
fn ld4(base: u32, ix: i32, step: i32, n: i32) -> vec4<f32> {
    return vec4<f32>(ld(base, ix, n), ld(base, ix + step, n), ld(base, ix + 2 * step, n), ld(base, ix + 3 * step, n));
}

fn store_px(b: u32, oy: u32, ox: u32, cb: u32, l: vec4<f32>, h: vec4<f32>) {
    let n = cp.n_out;
    if (ox >= n) {
        return;
    }
    for (var c = 0u; c < CB; c = c + 1u) {
        let co = cb * CB + c;
        if (co >= cp.cout) {
            return;
        }
        let idx = ((b * cp.cout + co) * n + oy) * n + ox;
        var v: f32;
        if (c < 4u) {
            v = l[c];
        } else {
            v = h[c - 4u];
        }
        if (RESIDUAL != 0u) {
            v = v + add[idx];
        }
        if (RELU != 0u) {
            v = max(v, 0.0);
        }
        y[idx] = v;
    }
}

// The store of one half (8 pixels from ox0).
fn store8(b: u32, oy: u32, ox0: u32, cb: u32, a: Acc) {
    store_px(b, oy, ox0, cb, a.l0, a.h0);
    store_px(b, oy, ox0 + 1u, cb, a.l1, a.h1);
    store_px(b, oy, ox0 + 2u, cb, a.l2, a.h2);
    store_px(b, oy, ox0 + 3u, cb, a.l3, a.h3);
    store_px(b, oy, ox0 + 4u, cb, a.l4, a.h4);
    store_px(b, oy, ox0 + 5u, cb, a.l5, a.h5);
    store_px(b, oy, ox0 + 6u, cb, a.l6, a.h6);
    store_px(b, oy, ox0 + 7u, cb, a.l7, a.h7);
}

// Grid: x = pixel blocks (n_out rows x blocks_x), y = channel blocks, z = batch.
@compute @workgroup_size(64)
fn conv2d(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let bx = cp.blocks_x;
    let oy = gid.x / bx;
    if (oy >= cp.n_out) {
        return;
    }
    let ox0 = (gid.x % bx) * PX;
    let cb = wid.y;
    let b = wid.z;
    let n_in = cp.n_in;
    let ni = i32(n_in);
    let q = cp.coutp / 4u;
    let pad = i32(K / 2u);
    let ix0 = i32(ox0 * STRIDE) - pad;
    let bl = bias[cb * 2u];
    let bh = bias[cb * 2u + 1u];
    // pixels ox0 .. ox0 + 7 in a, ox0 + 8 .. ox0 + 15 in c (PX 16)
    var a = Acc(bl, bh, bl, bh, bl, bh, bl, bh, bl, bh, bl, bh, bl, bh, bl, bh);
    var c = a;
    let wide = PX == 16u;
    for (var ci = 0u; ci < cp.cin; ci = ci + 1u) {
        let plane = (b * cp.cin + ci) * n_in * n_in;
        for (var ky = 0u; ky < K; ky = ky + 1u) {
            let iy = i32(oy * STRIDE + ky) - pad;
            if (iy < 0 || iy >= ni) {
                continue;
            }
            let row = plane + u32(iy) * n_in;
            // tap (ky, kx)'s 8 weights: wq[wt + kx q], wq[wt + kx q + 1]
            let wt = (ci * K + ky) * K * q + cb * 2u;
            let w0l = wq[wt];
            let w0h = wq[wt + 1u];
            if (STRIDE == 1u) {
                // the PX - 1 + K input values ix0 .. of this row, 4 at a time
                let r0 = ld4(row, ix0, 1, ni);
                let r1 = ld4(row, ix0 + 4, 1, ni);
                a = tap(a, r0, r1, w0l, w0h);
                var r2 = vec4<f32>(0.0);
                var r3 = vec4<f32>(0.0);
                var r4 = vec4<f32>(0.0);
                if (wide) {
                    r2 = ld4(row, ix0 + 8, 1, ni);
                    r3 = ld4(row, ix0 + 12, 1, ni);
                    c = tap(c, r2, r3, w0l, w0h);
                }
                if (K == 3u) {
                    if (wide) {
                        r4 = vec4<f32>(ld(row, ix0 + 16, ni), ld(row, ix0 + 17, ni), 0.0, 0.0);
                    } else {
                        r2 = vec4<f32>(ld(row, ix0 + 8, ni), ld(row, ix0 + 9, ni), 0.0, 0.0);
                    }
                    let w1l = wq[wt + q];
                    let w1h = wq[wt + q + 1u];
                    let w2l = wq[wt + 2u * q];
                    let w2h = wq[wt + 2u * q + 1u];
                    a = tap(a, vec4<f32>(r0.yzw, r1.x), vec4<f32>(r1.yzw, r2.x), w1l, w1h);
                    a = tap(a, vec4<f32>(r0.zw, r1.xy), vec4<f32>(r1.zw, r2.xy), w2l, w2h);
                    if (wide) {
                        c = tap(c, vec4<f32>(r2.yzw, r3.x), vec4<f32>(r3.yzw, r4.x), w1l, w1h);
                        c = tap(c, vec4<f32>(r2.zw, r3.xy), vec4<f32>(r3.zw, r4.xy), w2l, w2h);
                    }
                }
            } else {
                // even (ix0 + 2j) and odd (ix0 + 2j + 1) input values of this row
                let e0 = ld4(row, ix0, 2, ni);
                let e1 = ld4(row, ix0 + 8, 2, ni);
                a = tap(a, e0, e1, w0l, w0h);
                var e2 = vec4<f32>(0.0);
                var e3 = vec4<f32>(0.0);
                var e4 = 0.0;
                if (wide) {
                    e2 = ld4(row, ix0 + 16, 2, ni);
                    e3 = ld4(row, ix0 + 24, 2, ni);
                    c = tap(c, e2, e3, w0l, w0h);
                }
                if (K == 3u) {
                    let w1l = wq[wt + q];
                    let w1h = wq[wt + q + 1u];
                    let w2l = wq[wt + 2u * q];
                    let w2h = wq[wt + 2u * q + 1u];
                    let o0 = ld4(row, ix0 + 1, 2, ni);
                    let o1 = ld4(row, ix0 + 9, 2, ni);
                    if (wide) {
                        e4 = ld(row, ix0 + 32, ni);
                    } else {
                        e2 = vec4<f32>(ld(row, ix0 + 16, ni), 0.0, 0.0, 0.0);
                    }
                    a = tap(a, o0, o1, w1l, w1h);
                    a = tap(a, vec4<f32>(e0.yzw, e1.x), vec4<f32>(e1.yzw, e2.x), w2l, w2h);
                    if (wide) {
                        let o2 = ld4(row, ix0 + 17, 2, ni);
                        let o3 = ld4(row, ix0 + 25, 2, ni);
                        c = tap(c, o2, o3, w1l, w1h);
                        c = tap(c, vec4<f32>(e2.yzw, e3.x), vec4<f32>(e3.yzw, e4), w2l, w2h);
                    }
                }
            }
        }
    }
    store8(b, oy, ox0, cb, a);
    if (wide) {
        store8(b, oy, ox0 + 8u, cb, c);
    }
}

// y[p, Y, X] = x[p, Y / 2, X / 2] + add[p, Y, X] over planes p = batch x channels.
@compute @workgroup_size(64)
fn upsample2_add(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    let n = up.n_in;
    let m = 2u * n;
    if (i >= up.planes * m * m) {
        return;
    }
    let p = i / (m * m);
    let r = i % (m * m);
    let yy = r / m;
    let xx = r % m;
    y[i] = x[(p * n + yy / 2u) * n + xx / 2u] + add[i];
}

var<workgroup> red_v: array<f32, DECODE_WG>;
var<workgroup> red_i: array<u32, DECODE_WG>;

// ln(max(v, 1e-6)) - ln(max(c, 1e-6)) for the peak value c >= v, to a few ulps of the
// result even where v is within a hair of c (a flat peak, where log(v / c) would keep
// only the digits of the rounding): there as -2 atanh(t) = ln(1 - d) with d = (c - v) / c
// (c - v exact for v >= c / 2) and t = d / (2 - d) <= 1 / 3, by its series.
fn ln_ratio(v: f32, c: f32) -> f32 {
    let vm = max(v, 1e-6);
    let cm = max(c, 1e-6);
    if (vm >= cm) {
        return 0.0;
    }
    let d = (cm - vm) / cm;
    if (d > 0.5) {
        // log_acc wants a normal number; only a peak above ~1e32 gets this close to zero
        return log_acc(max(vm / cm, 1.17549435e-38));
    }
    let t = d / (2.0 - d);
    let z = t * t;
    // sum of z^k / (2k + 1), k = 0..8: the rest is below 2^-32 for z <= 1 / 9
    var p = 1.0 / 17.0;
    p = fma(p, z, 1.0 / 15.0);
    p = fma(p, z, 1.0 / 13.0);
    p = fma(p, z, 1.0 / 11.0);
    p = fma(p, z, 1.0 / 9.0);
    p = fma(p, z, 1.0 / 7.0);
    p = fma(p, z, 1.0 / 5.0);
    p = fma(p, z, 1.0 / 3.0);
    p = fma(p, z, 1.0);
    return -2.0 * t * p;
}

// The parabola vertex through (-1, ln a), (0, ln c), (1, ln b), clamped to half a pixel;
// 0 where the log heat is not strictly concave there.
fn parabola(a: f32, c: f32, b: f32) -> f32 {
    let la = ln_ratio(a, c);
    let lb = ln_ratio(b, c);
    let curv = la + lb;
    if (curv < -1e-9) {
        return clamp(0.5 * (la - lb) / curv, -0.5, 0.5);
    }
    return 0.0;
}

// Grid: x = keypoint, y = batch item.
@compute @workgroup_size(64)
fn heat_decode(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let t = lid.x;
    let kp = wid.x;
    let b = wid.y;
    let n = dp.n;
    let nn = n * n;
    let base = (b * dp.channels + kp) * nn;
    // -FLT_MAX and an index past the map: WGSL has no infinity literal
    var best = -3.40282347e38;
    var bi = 0xffffffffu;
    for (var i = t; i < nn; i = i + DECODE_WG) {
        let v = x[base + i];
        if (v > best) {
            best = v;
            bi = i;
        }
    }
    red_v[t] = best;
    red_i[t] = bi;
    workgroupBarrier();
    for (var s = DECODE_WG / 2u; s > 0u; s = s >> 1u) {
        if (t < s) {
            let ov = red_v[t + s];
            let oi = red_i[t + s];
            if (ov > red_v[t] || (ov == red_v[t] && oi < red_i[t])) {
                red_v[t] = ov;
                red_i[t] = oi;
            }
        }
        workgroupBarrier();
    }
    if (t != 0u) {
        return;
    }
    best = red_v[0];
    bi = red_i[0];
    if (bi >= nn) {
        // nothing above -FLT_MAX (all -inf): the Rust loop keeps index 0
        bi = 0u;
        best = x[base];
    }
    let px = bi % n;
    let py = bi / n;
    var dx = 0.0;
    var dy = 0.0;
    if (px > 0u && px + 1u < n) {
        dx = parabola(x[base + bi - 1u], best, x[base + bi + 1u]);
    }
    if (py > 0u && py + 1u < n) {
        dy = parabola(x[base + bi - n], best, x[base + bi + n]);
    }
    let o = (b * dp.keypoints + kp) * 3u;
    y[o] = f32(px) + dx;
    y[o + 1u] = f32(py) + dy;
    y[o + 2u] = clamp(best, 0.0, 1.0);
}
