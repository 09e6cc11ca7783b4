// Shared functions, pasted into the kernels that name them with `//!include math.wgsl`
// (src/gpu/shaders.rs expands the directive; this file has no bindings or entry points).
//
// log, sin and cos are written out from +, * and fma (Cephes' single-precision
// algorithms) instead of using the builtins: Vulkan only promises 2^-11 absolute error
// for the builtin sin/cos, and only on [-pi, pi], while the time embedding needs
// arguments up to ~1000 rad. Multiply-adds are written as fma (one rounding where the
// device fuses). The Philox words and the uniforms are bit-exact on every device; the
// normals agree with the CPU's libm to about 1 ulp (WGSL lets drivers reassociate and
// fuse float arithmetic, and libm itself differs between platforms).
// Philox4x32-10 and Box-Muller follow src/diffusion/rng.rs.

const SQRT_HALF: f32 = 0.70710678118654752440;
const FOUR_OVER_PI: f32 = 1.27323954473516268615;
// pi/4 split in three so that j * DP1 and j * DP2 are exact for the j we see (< 2^13).
const DP1: f32 = 0.78515625;
const DP2: f32 = 2.4187564849853515625e-4;
const DP3: f32 = 3.77489497744594108e-8;
const TAU: f32 = 6.28318530717958647692;

// Natural log of a positive normal f32 (Cephes logf, about 1 ulp).
fn log_acc(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    // x = m 2^e with m in [0.5, 1)
    var e = i32((bits >> 23u) & 0xffu) - 126;
    let m = bitcast<f32>((bits & 0x007fffffu) | 0x3f000000u);
    var f: f32;
    if (m < SQRT_HALF) {
        e = e - 1;
        f = m + m - 1.0;
    } else {
        f = m - 1.0;
    }
    let z = f * f;
    var y: f32 = 7.0376836292e-2;
    y = fma(y, f, -1.1514610310e-1);
    y = fma(y, f, 1.1676998740e-1);
    y = fma(y, f, -1.2420140846e-1);
    y = fma(y, f, 1.4249322787e-1);
    y = fma(y, f, -1.6668057665e-1);
    y = fma(y, f, 2.0000714765e-1);
    y = fma(y, f, -2.4999993993e-1);
    y = fma(y, f, 3.3333331174e-1);
    y = (y * f) * z;
    let fe = f32(e);
    y = fma(-2.12194440e-4, fe, y);
    y = fma(-0.5, z, y);
    let r = f + y;
    return fma(0.693359375, fe, r);
}

// Polynomials on [-pi/4, pi/4].
fn sin_poly(x: f32) -> f32 {
    let z = x * x;
    let p = fma(fma(-1.9515295891e-4, z, 8.3321608736e-3), z, -1.6666654611e-1);
    return fma(p * z, x, x);
}
fn cos_poly(x: f32) -> f32 {
    let z = x * x;
    let p = fma(fma(2.443315711809948e-5, z, -1.388731625493765e-3), z, 4.166664568298827e-2);
    return fma(p * z, z, fma(-0.5, z, 1.0));
}

// (sin x, cos x) for |x| < 8192 (Cephes sinf/cosf range reduction), about 1 ulp.
fn sincos_acc(xx: f32) -> vec2<f32> {
    let x = abs(xx);
    var j = u32(x * FOUR_OVER_PI);
    var y = f32(j);
    if ((j & 1u) == 1u) {
        j = j + 1u;
        y = y + 1.0;
    }
    j = j & 7u;
    let r = fma(-y, DP3, fma(-y, DP2, fma(-y, DP1, x)));
    let ps = sin_poly(r);
    let pc = cos_poly(r);
    // octant j in {0, 2, 4, 6}: rotate (sin, cos) by j * pi/4
    var s: f32;
    var c: f32;
    switch (j) {
        case 0u: { s = ps; c = pc; }
        case 2u: { s = pc; c = -ps; }
        case 4u: { s = -ps; c = -pc; }
        default: { s = -pc; c = ps; }
    }
    if (xx < 0.0) {
        s = -s;
    }
    return vec2<f32>(s, c);
}

// tanh without exp overflow (Cephes tanhf).
fn tanh_acc(x: f32) -> f32 {
    let a = abs(x);
    if (a > 44.0) {
        return sign(x);
    }
    if (a >= 0.625) {
        let t = exp(a + a);
        let r = 1.0 - 2.0 / (t + 1.0);
        return select(r, -r, x < 0.0);
    }
    let z = x * x;
    return ((((-5.70498872745e-3 * z + 2.06390887954e-2) * z - 5.37397155531e-2) * z + 1.33314422036e-1) * z - 3.33332819422e-1) * z * x + x;
}

// candle's silu: v / (1 + exp(-v)); exp's argument clamped so that it stays finite.
fn silu_f(v: f32) -> f32 {
    return v / (1.0 + exp(min(-v, 88.0)));
}

// candle's gelu (the tanh approximation).
fn gelu_f(v: f32) -> f32 {
    return 0.5 * v * (1.0 + tanh_acc(0.79788456080286535588 * v * (1.0 + 0.044715 * v * v)));
}

// 0: none, 1: SiLU, 2: GELU, 3: ReLU, 4: ReLU6 (gpu::kernels::Act).
fn activate(v: f32, act: u32) -> f32 {
    switch (act) {
        case 1u: { return silu_f(v); }
        case 2u: { return gelu_f(v); }
        case 3u: { return max(v, 0.0); }
        case 4u: { return clamp(v, 0.0, 6.0); }
        default: { return v; }
    }
}

// (hi, lo) of the 64-bit product a b.
fn mul_hi_lo(a: u32, b: u32) -> vec2<u32> {
    let al = a & 0xffffu;
    let ah = a >> 16u;
    let bl = b & 0xffffu;
    let bh = b >> 16u;
    let ll = al * bl;
    let lh = al * bh;
    let hl = ah * bl;
    let hh = ah * bh;
    let mid = (ll >> 16u) + (lh & 0xffffu) + (hl & 0xffffu);
    let hi = hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
    return vec2<u32>(hi, a * b);
}

// Philox4x32 with 10 rounds (rng::philox4x32).
fn philox4x32(ctr_in: vec4<u32>, key_in: vec2<u32>) -> vec4<u32> {
    var ctr = ctr_in;
    var key = key_in;
    for (var i = 0u; i < 10u; i = i + 1u) {
        let p0 = mul_hi_lo(0xD2511F53u, ctr.x);
        let p1 = mul_hi_lo(0xCD9E8D57u, ctr.z);
        ctr = vec4<u32>(p1.x ^ ctr.y ^ key.x, p1.y, p0.x ^ ctr.w ^ key.y, p0.y);
        key = vec2<u32>(key.x + 0x9E3779B9u, key.y + 0xBB67AE85u);
    }
    return ctr;
}

// Four normals of block `block` of stream (seed, stream) (NoiseStream::block); seed and
// stream as (lo, hi) words.
fn normals4(seed: vec2<u32>, stream: vec2<u32>, block: u32) -> vec4<f32> {
    let r = philox4x32(vec4<u32>(block, 0u, stream.x, stream.y), seed);
    // uniforms in (0, 1]: never log(0); exact in f32
    let u = (vec4<f32>(r >> vec4<u32>(8u)) + 1.0) * (1.0 / 16777216.0);
    let r0 = sqrt(-2.0 * log_acc(u.x));
    let r1 = sqrt(-2.0 * log_acc(u.z));
    let a = sincos_acc(TAU * u.y);
    let b = sincos_acc(TAU * u.w);
    return vec4<f32>(r0 * a.y, r0 * a.x, r1 * b.y, r1 * b.x);
}

// 64-bit (lo, hi) + small u32.
fn add64(a: vec2<u32>, b: u32) -> vec2<u32> {
    let lo = a.x + b;
    return vec2<u32>(lo, a.y + select(0u, 1u, lo < a.x));
}

// Flat invocation index of a 1D-by-rows dispatch of 64-wide workgroups: dispatches larger
// than 65535 workgroups are folded into y (src/gpu/kernels.rs: `grid_1d`).
fn flat_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}
