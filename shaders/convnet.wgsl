// Kernels of a pretrained-feature network (nn::convnet::ConvNet on the device: MoveNet's
// MobileNetV2 + FPN and a detector head), NHWC throughout, one invocation per output
// value. The CPU reference is src/nn/convnet.rs; tests/gpu_convnet.rs checks each kernel
// and the whole MoveNet graph against it. Layout "convnet" in src/gpu/pipelines.rs.
//
// - conv_nhwc: y = act(conv(x) + b), weights (O, KH, KW, I), any k and stride, TF padding
//   given as the rows / columns before the first tap (pad_top, pad_left); taps outside
//   the image read zero.
// - depthwise_nhwc: one k x k filter per channel, weights (KH, KW, C), bias optional.
// - add_nhwc: y = x + w (both bindings read as activations).
// - upsample2_nhwc: bilinear x2 with half-pixel centres (TF ResizeBilinear,
//   half_pixel_centers), the taps of nn::convnet::upsample_taps.
//
// These are the plain forms: correct on every adapter, not tuned for llvmpipe (conv.wgsl
// is the tuned NCHW detector kernel). 1x1 stride-1 convolutions, nearly all of the FLOPs,
// do not come here: src/gpu/convnet.rs runs them as linear.wgsl's tiled matmul.
//!include math.wgsl

struct Params {
    n: u32,
    h_in: u32,
    w_in: u32,
    c_in: u32,
    h_out: u32,
    w_out: u32,
    c_out: u32,
    k: u32,
    stride: u32,
    pad_top: u32,
    pad_left: u32,
    // 0 none, 1 relu, 2 relu6
    act: u32,
    has_bias: u32,
    // n * h_out * w_out * c_out
    total: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;        // (N, h_in, w_in, c_in)
@group(0) @binding(1) var<storage, read> w: array<f32>;        // conv (c_out, k, k, c_in); depthwise (k, k, c); add: the second addend (N, h, w, c)
@group(0) @binding(2) var<storage, read> b: array<f32>;        // (c_out), when has_bias
@group(0) @binding(3) var<storage, read_write> y: array<f32>;  // (N, h_out, w_out, c_out)
@group(0) @binding(4) var<uniform> p: Params;                  // Params (one layer)

fn act_fused(v: f32) -> f32 {
    if (p.act == 1u) {
        return max(v, 0.0);
    }
    if (p.act == 2u) {
        return clamp(v, 0.0, 6.0);
    }
    return v;
}

// (n, oy, ox, c) of flat output index i.
fn unflat(i: u32) -> vec4<u32> {
    let c = i % p.c_out;
    let px = i / p.c_out;
    let ox = px % p.w_out;
    let oy = (px / p.w_out) % p.h_out;
    let n = px / (p.w_out * p.h_out);
    return vec4<u32>(n, oy, ox, c);
}

// The input row / column of tap t for output position o, or -1 outside the image.
fn tap(o: u32, t: u32, pad: u32, size: u32) -> i32 {
    let v = i32(o * p.stride + t) - i32(pad);
    if (v < 0 || v >= i32(size)) {
        return -1;
    }
    return v;
}

@compute @workgroup_size(64)
fn conv_nhwc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.total) {
        return;
    }
    let o = unflat(i);
    var acc = 0.0;
    if (p.has_bias == 1u) {
        acc = b[o.w];
    }
    for (var ky = 0u; ky < p.k; ky++) {
        let iy = tap(o.y, ky, p.pad_top, p.h_in);
        if (iy < 0) {
            continue;
        }
        for (var kx = 0u; kx < p.k; kx++) {
            let ix = tap(o.z, kx, p.pad_left, p.w_in);
            if (ix < 0) {
                continue;
            }
            let xs = ((o.x * p.h_in + u32(iy)) * p.w_in + u32(ix)) * p.c_in;
            let ws = ((o.w * p.k + ky) * p.k + kx) * p.c_in;
            for (var ci = 0u; ci < p.c_in; ci++) {
                acc += x[xs + ci] * w[ws + ci];
            }
        }
    }
    y[i] = act_fused(acc);
}

@compute @workgroup_size(64)
fn depthwise_nhwc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.total) {
        return;
    }
    let o = unflat(i);
    var acc = 0.0;
    for (var ky = 0u; ky < p.k; ky++) {
        let iy = tap(o.y, ky, p.pad_top, p.h_in);
        if (iy < 0) {
            continue;
        }
        for (var kx = 0u; kx < p.k; kx++) {
            let ix = tap(o.z, kx, p.pad_left, p.w_in);
            if (ix < 0) {
                continue;
            }
            acc += x[((o.x * p.h_in + u32(iy)) * p.w_in + u32(ix)) * p.c_in + o.w] * w[(ky * p.k + kx) * p.c_in + o.w];
        }
    }
    if (p.has_bias == 1u) {
        acc += b[o.w];
    }
    y[i] = act_fused(acc);
}

@compute @workgroup_size(64)
fn add_nhwc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.total) {
        return;
    }
    y[i] = x[i] + w[i];
}

// Source taps (lo, hi) and the weight of hi for output index o of a 2x up-sampling of
// `len` samples: src = (o + 0.5) / 2 - 0.5, clamped at the edges.
fn up_taps(o: u32, len: u32) -> vec3<f32> {
    let src = (f32(o) + 0.5) * 0.5 - 0.5;
    let f = floor(src);
    let lo = min(u32(max(f, 0.0)), len - 1u);
    let hi = min(u32(max(ceil(src), 0.0)), len - 1u);
    return vec3<f32>(f32(lo), f32(hi), src - max(f, 0.0));
}

@compute @workgroup_size(64)
fn upsample2_nhwc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.total) {
        return;
    }
    let o = unflat(i);
    let ty = up_taps(o.y, p.h_in);
    let tx = up_taps(o.z, p.w_in);
    let row = o.x * p.h_in;
    let at = vec4<u32>(
        ((row + u32(ty.x)) * p.w_in + u32(tx.x)) * p.c_in + o.w,
        ((row + u32(ty.x)) * p.w_in + u32(tx.y)) * p.c_in + o.w,
        ((row + u32(ty.y)) * p.w_in + u32(tx.x)) * p.c_in + o.w,
        ((row + u32(ty.y)) * p.w_in + u32(tx.y)) * p.c_in + o.w,
    );
    let top = x[at.x] + (x[at.y] - x[at.x]) * tx.z;
    let bottom = x[at.z] + (x[at.w] - x[at.z]) * tx.z;
    y[i] = top + (bottom - top) * ty.z;
}
