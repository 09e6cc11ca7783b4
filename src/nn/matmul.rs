//! Row-major f32 matrix products for the hand-written training passes, on the `gemm`
//! crate (the kernels candle's CPU matmul runs, called here without a tensor per
//! operand, so that a transposed operand or a column block of a wider matrix costs
//! nothing: both are strides).

/// A row-major matrix operand: `rows x cols` elements at `data[r * ld + c]`, or, when
/// `t` is set, the transpose of the stored `cols x rows` matrix (`data[c * ld + r]`).
#[derive(Clone, Copy)]
pub struct Mat<'a> {
    pub data: &'a [f32],
    /// Row stride of the stored matrix.
    pub ld: usize,
    pub t: bool,
}

impl<'a> Mat<'a> {
    /// The stored matrix as it is.
    pub fn n(data: &'a [f32], ld: usize) -> Self {
        Mat { data, ld, t: false }
    }
    /// The transpose of the stored matrix.
    pub fn t(data: &'a [f32], ld: usize) -> Self {
        Mat { data, ld, t: true }
    }
    /// (row stride, column stride) of the logical matrix.
    fn strides(&self) -> (isize, isize) {
        if self.t {
            (1, self.ld as isize)
        } else {
            (self.ld as isize, 1)
        }
    }
    /// The highest element index the logical `rows x cols` matrix reads, plus one.
    fn extent(&self, rows: usize, cols: usize) -> usize {
        let (rs, cs) = self.strides();
        (rows - 1) * rs as usize + (cols - 1) * cs as usize + 1
    }
}

/// `c[m x n] (row stride ldc) = [c +] a[m x k] . b[k x n]`.
///
/// Panics if an operand's slice is too short for the shape: the callers are the training
/// passes, whose buffers are sized from the network's config, so that is a bug, not input.
#[allow(clippy::too_many_arguments)]
pub fn matmul(c: &mut [f32], ldc: usize, m: usize, n: usize, k: usize, a: Mat, b: Mat, accumulate: bool) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                c[r * ldc..r * ldc + n].fill(0.0);
            }
        }
        return;
    }
    assert!(a.data.len() >= a.extent(m, k), "matmul: lhs {} elements, needs {}", a.data.len(), a.extent(m, k));
    assert!(b.data.len() >= b.extent(k, n), "matmul: rhs {} elements, needs {}", b.data.len(), b.extent(k, n));
    assert!(c.len() >= (m - 1) * ldc + n, "matmul: dst {} elements, needs {}", c.len(), (m - 1) * ldc + n);
    let (ars, acs) = a.strides();
    let (brs, bcs) = b.strides();
    // below about 32^3 multiply-adds the threads cost more than they save
    let par = if m * n * k >= 1 << 15 { gemm::Parallelism::Rayon(crate::cpu::threads()) } else { gemm::Parallelism::None };
    // SAFETY: the asserts above keep every index the strides reach inside the slices; c
    // does not alias a or b (it is borrowed mutably).
    unsafe {
        gemm::gemm(
            m, n, k,
            c.as_mut_ptr(), 1, ldc as isize, accumulate,
            a.data.as_ptr(), acs, ars,
            b.data.as_ptr(), bcs, brs,
            1.0, 1.0, false, false, false, par,
        );
    }
}

/// GFLOP/s of this machine's `gemm` on one product of the given shape (the best of
/// `reps` after a warm-up): the yardstick a training pass's rate is read against.
pub fn reference_gflops(m: usize, n: usize, k: usize, reps: usize) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; m * n];
    matmul(&mut c, n, m, n, k, Mat::n(&a, k), Mat::n(&b, n), false);
    let best = (0..reps.max(1))
        .map(|_| {
            let t = std::time::Instant::now();
            matmul(&mut c, n, m, n, k, Mat::n(&a, k), Mat::n(&b, n), false);
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * (m * n * k) as f64 / best / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &dyn Fn(usize, usize) -> f32, b: &dyn Fn(usize, usize) -> f32) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a(i, p) * b(p, j)).sum();
            }
        }
        c
    }

    #[test]
    fn all_four_transpose_cases_and_accumulate() {
        let (m, n, k) = (37, 29, 53);
        let av: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
        let bv: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
        for (at, bt) in [(false, false), (true, false), (false, true), (true, true)] {
            // stored shapes: a is m x k (or k x m when transposed), b likewise
            let (lda, ldb) = (if at { m } else { k }, if bt { k } else { n });
            let ga = |i: usize, p: usize| if at { av[p * lda + i] } else { av[i * lda + p] };
            let gb = |p: usize, j: usize| if bt { bv[j * ldb + p] } else { bv[p * ldb + j] };
            let want = naive(m, n, k, &ga, &gb);
            let a = Mat { data: &av, ld: lda, t: at };
            let b = Mat { data: &bv, ld: ldb, t: bt };
            let mut c = vec![1f32; m * n];
            matmul(&mut c, n, m, n, k, a, b, false);
            assert_eq!(c, want, "at {at} bt {bt}");
            matmul(&mut c, n, m, n, k, a, b, true);
            assert!(c.iter().zip(&want).all(|(x, w)| *x == 2.0 * w), "accumulate at {at} bt {bt}");
        }
        // a column block of a wider destination
        let mut wide = vec![0f32; m * (n + 4)];
        matmul(&mut wide[2..], n + 4, m, n, k, Mat::n(&av, k), Mat::n(&bv, n), false);
        let want = naive(m, n, k, &|i, p| av[i * k + p], &|p, j| bv[p * n + j]);
        for i in 0..m {
            assert_eq!(&wide[i * (n + 4) + 2..i * (n + 4) + 2 + n], &want[i * n..(i + 1) * n]);
            assert_eq!(wide[i * (n + 4)], 0.0);
        }
    }
}
