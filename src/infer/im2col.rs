//! Convolution for training as im2col + matmul, with a backward pass made of matmuls and
//! col2im. candle's CPU conv2d backward computes the input gradient with a direct
//! transposed convolution that runs about ten times slower than its forward; here both
//! directions go through the gemm kernels. Inference uses it too: at the detector's small
//! channel counts it is about 4x faster than candle's conv2d (`robokeygen bench detect
//! --backend cpu`).
//!
//! `conv2d_im2col(x, w, stride)` equals `x.conv2d(w, k / 2, stride, 1, 1)` for square
//! kernels of odd side k (checked in the tests).

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

/// Unfolds (B, C, H, W) into (B, Ho Wo, C k k) patches, zero padding k / 2.
#[derive(Debug, Clone, Copy)]
struct Im2col {
    k: usize,
    stride: usize,
}

/// Folds (B, Ho Wo, C k k) patch gradients back onto (B, C, H, W), summing overlaps.
#[derive(Debug, Clone, Copy)]
struct Col2im {
    k: usize,
    stride: usize,
    c: usize,
    h: usize,
    w: usize,
}

fn out_size(n: usize, k: usize, stride: usize) -> usize {
    (n + 2 * (k / 2) - k) / stride + 1
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let (a, b) = l.contiguous_offsets().ok_or_else(|| candle_core::Error::Msg("im2col: expected a contiguous tensor".into()))?;
    Ok(&s.as_slice::<f32>()?[a..b])
}

/// Runs `f(b, chunk)` over the batch on [`crate::cpu::threads`] threads (the work is per image).
fn per_image(out: &mut [f32], b: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let per = out.len() / b.max(1);
    let threads = crate::cpu::threads().min(b).max(1);
    let chunk = b.div_ceil(threads);
    std::thread::scope(|s| {
        for (t, part) in out.chunks_mut(per * chunk).enumerate() {
            let f = &f;
            s.spawn(move || {
                for (i, img) in part.chunks_mut(per).enumerate() {
                    f(t * chunk + i, img);
                }
            });
        }
    });
}

/// Calls `f(patch_index, image_index)` for every in-image tap of every output pixel of one
/// image: patch_index into the (Ho Wo, C k k) patch matrix, image_index into (C, H, W).
#[allow(clippy::too_many_arguments)]
fn for_each_tap(c: usize, h: usize, w: usize, k: usize, st: usize, ho: usize, wo: usize, mut f: impl FnMut(usize, usize)) {
    let (p, row) = (k / 2, c * k * k);
    for oy in 0..ho {
        for ox in 0..wo {
            let base = (oy * wo + ox) * row;
            for ci in 0..c {
                for ky in 0..k {
                    let y = (oy * st + ky) as isize - p as isize;
                    if y < 0 || y >= h as isize {
                        continue;
                    }
                    for kx in 0..k {
                        let xx = (ox * st + kx) as isize - p as isize;
                        if xx >= 0 && xx < w as isize {
                            f(base + (ci * k + ky) * k + kx, (ci * h + y as usize) * w + xx as usize);
                        }
                    }
                }
            }
        }
    }
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l.shape().dims4()?;
        let x = contiguous(s, l)?;
        let (k, st) = (self.k, self.stride);
        let (ho, wo) = (out_size(h, k, st), out_size(w, k, st));
        let row = c * k * k;
        let mut out = vec![0f32; b * ho * wo * row];
        per_image(&mut out, b, |bi, o| {
            let xi = &x[bi * c * h * w..(bi + 1) * c * h * w];
            for_each_tap(c, h, w, k, st, ho, wo, |pi, ii| o[pi] = xi[ii]);
        });
        Ok((CpuStorage::F32(out), Shape::from((b, ho * wo, row))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, c, h, w) = arg.dims4()?;
        let op = Col2im { k: self.k, stride: self.stride, c, h, w };
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&op)?))
    }
}

impl CustomOp1 for Col2im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, _, _) = l.shape().dims3()?;
        let g = contiguous(s, l)?;
        let (k, st, c, h, w) = (self.k, self.stride, self.c, self.h, self.w);
        let (ho, wo) = (out_size(h, k, st), out_size(w, k, st));
        let row = c * k * k;
        let mut out = vec![0f32; b * c * h * w];
        per_image(&mut out, b, |bi, o| {
            let gi = &g[bi * ho * wo * row..(bi + 1) * ho * wo * row];
            for_each_tap(c, h, w, k, st, ho, wo, |pi, ii| o[ii] += gi[pi]);
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, h, w))))
    }
}

/// conv2d of (B, C, H, W) with (Cout, C, k, k), padding k / 2, as patches x weights.
pub fn conv2d_im2col(x: &Tensor, w: &Tensor, stride: usize) -> Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (cout, cin, k, k2) = w.dims4()?;
    if cin != c || k != k2 || k % 2 == 0 {
        return Err(candle_core::Error::Msg(format!("conv2d_im2col: input has {c} channels, kernel {:?}; expected matching channels and an odd square kernel", w.dims())));
    }
    let (ho, wo) = (out_size(h, k, stride), out_size(wd, k, stride));
    let cols = if k == 1 && stride == 1 {
        x.reshape((b, c, h * wd))?.transpose(1, 2)?
    } else {
        x.contiguous()?.apply_op1(Im2col { k, stride })?
    };
    let y = cols.reshape((b * ho * wo, c * k * k))?.matmul(&w.reshape((cout, c * k * k))?.t()?)?;
    y.reshape((b, ho * wo, cout))?.transpose(1, 2)?.reshape((b, cout, ho, wo))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn close(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn matches_candle_conv_forward_and_backward() {
        let dev = Device::Cpu;
        for &(k, stride, h) in &[(3usize, 1usize, 9usize), (3, 2, 11), (1, 1, 6), (1, 2, 7), (3, 2, 8)] {
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (7, 5, k, k), &dev).unwrap()).unwrap();
            // non-square forward (candle's own backward cannot do non-square with stride 2)
            let xr = Tensor::randn(0f32, 1.0, (2, 5, h, h + 3), &dev).unwrap();
            let a = conv2d_im2col(&xr, w.as_tensor(), stride).unwrap();
            assert!(close(&a, &xr.conv2d(w.as_tensor(), k / 2, stride, 1, 1).unwrap()) < 1e-4, "non-square forward k{k} s{stride}");
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 5, h, h), &dev).unwrap()).unwrap();
            let a = conv2d_im2col(x.as_tensor(), w.as_tensor(), stride).unwrap();
            let b = x.as_tensor().conv2d(w.as_tensor(), k / 2, stride, 1, 1).unwrap();
            assert_eq!(a.dims(), b.dims());
            assert!(close(&a, &b) < 1e-4, "forward k{k} s{stride}");
            let ga = (a.sqr().unwrap().sum_all().unwrap()).backward().unwrap();
            let gb = (b.sqr().unwrap().sum_all().unwrap()).backward().unwrap();
            for v in [&x, &w] {
                let (da, db) = (ga.get(v.as_tensor()).unwrap(), gb.get(v.as_tensor()).unwrap());
                let scale = db.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                assert!(close(da, db) / scale < 1e-4, "gradient k{k} s{stride}");
            }
        }
    }
}
