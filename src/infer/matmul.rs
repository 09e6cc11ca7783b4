//! Row-major f32 matrix products for the hand-written training passes and the flat CPU
//! inference pass, on the `gemm` crate (the kernels candle's CPU matmul runs, called here
//! without a tensor per operand, so that a transposed operand or a column block of a wider
//! matrix costs nothing: both are strides), and a loop of its own for products of a few
//! rows ([`linear_rows`]).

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
    // below about 32^3 multiply-adds the threads cost more than they save
    matmul_with(c, ldc, m, n, k, a, b, accumulate, m * n * k >= 1 << 15)
}

/// [`matmul`] on gemm's threads (`threaded`) or on the calling thread alone, for callers
/// that split a product across threads themselves.
#[allow(clippy::too_many_arguments)]
pub fn matmul_with(c: &mut [f32], ldc: usize, m: usize, n: usize, k: usize, a: Mat, b: Mat, accumulate: bool, threaded: bool) {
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
    let par = if threaded { gemm::Parallelism::Rayon(crate::cpu::threads()) } else { gemm::Parallelism::None };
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

/// Rows per thread below which splitting a product by hand is not worth it.
const SPLIT_ROWS: usize = 2048;

/// [`matmul`] for tall, thin products (many pixels, few channels: a 1x1 convolution):
/// the rows of `a` (stored as it is, not transposed) and of `c` split into one block per
/// thread, each block on the calling thread's gemm. gemm's own threads split such a
/// product too little to use both cores (measured on MoveNet's 1x1 layers).
#[allow(clippy::too_many_arguments)]
pub fn matmul_tall(c: &mut [f32], ldc: usize, m: usize, n: usize, k: usize, a: Mat, b: Mat, accumulate: bool) {
    let threads = crate::cpu::threads();
    if a.t || threads < 2 || m < SPLIT_ROWS * threads {
        return matmul(c, ldc, m, n, k, a, b, accumulate);
    }
    use rayon::prelude::*;
    let rows = m.div_ceil(threads);
    c.par_chunks_mut(rows * ldc).enumerate().for_each(|(i, cb)| {
        let r = rows.min(m - i * rows);
        let ab = Mat { data: &a.data[i * rows * a.ld..], ..a };
        matmul_with(cb, ldc, r, n, k, ab, b, accumulate, false)
    });
}

/// `c [+]= a^T . b` for `a` stored (k x m) and `b` stored (k x n) with a long shared
/// dimension k (a weight gradient summed over every pixel): one partial product per
/// thread over a block of k, added in block order, so the sum does not depend on timing.
#[allow(clippy::too_many_arguments)]
pub fn matmul_long_inner(c: &mut [f32], ldc: usize, m: usize, n: usize, k: usize, a: &[f32], lda: usize, b: &[f32], ldb: usize, accumulate: bool) {
    let threads = crate::cpu::threads();
    if threads < 2 || k < SPLIT_ROWS * threads {
        return matmul(c, ldc, m, n, k, Mat::t(a, lda), Mat::n(b, ldb), accumulate);
    }
    use rayon::prelude::*;
    let rows = k.div_ceil(threads);
    let parts: Vec<Vec<f32>> = (0..threads)
        .into_par_iter()
        .map(|i| {
            let r = rows.min(k - i * rows);
            let mut part = vec![0f32; m * n];
            matmul_with(&mut part, n, m, n, r, Mat::t(&a[i * rows * lda..], lda), Mat::n(&b[i * rows * ldb..], ldb), false, false);
            part
        })
        .collect();
    for r in 0..m {
        let row = &mut c[r * ldc..r * ldc + n];
        if !accumulate {
            row.fill(0.0);
        }
        for part in &parts {
            row.iter_mut().zip(&part[r * n..(r + 1) * n]).for_each(|(c, p)| *c += p);
        }
    }
}

/// Rows up to which [`linear_rows`] uses its own loop rather than gemm.
pub const SMALL_ROWS: usize = 16;

/// `out (m x n) = x (m x k) . w^T` for `w` stored (n x k), a Linear's weight as candle
/// keeps it. For up to [`SMALL_ROWS`] rows, one dot product per (row, output) with the
/// weight row read once for all rows: gemm packs both operands for every m > 1, and at the
/// few rows of online lifting (K = 3 candidates of one frame) the packing costs more than
/// the product. Above that, gemm.
pub fn linear_rows(out: &mut [f32], x: &[f32], m: usize, w: &[f32], n: usize, k: usize) {
    linear_rows_with(out, x, m, w, n, k, Kernel::BySize)
}

/// Which kernel [`linear_rows_with`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The fastest at every size: the own loop up to [`SMALL_ROWS`] rows, gemm above. A
    /// row's last bits then depend on how many rows share its call (gemm's order of sums
    /// changes with the shape, and differs from the loop's).
    BySize,
    /// The own loop at every size, its rows split across the threads above
    /// [`SMALL_ROWS`]: each row's sums run in one order whatever rows come with it, so a
    /// row gets the same bits in any batch (single-frame lifting, where a frame lifted
    /// alone and in a batch gets one answer). Up to [`SMALL_ROWS`] rows the same bits as
    /// `BySize`.
    Rows,
}

/// [`linear_rows`] with the kernel chosen by the caller.
pub fn linear_rows_with(out: &mut [f32], x: &[f32], m: usize, w: &[f32], n: usize, k: usize, kernel: Kernel) {
    if m <= SMALL_ROWS {
        // One thread: at these sizes waking a second one costs more than it saves
        // (measured: a noisy online first frame's sampler 6.4 ms with the outputs split
        // across both cores, 4.7 ms on one).
        return dot_rows(out, x, m, w, n, k);
    }
    match kernel {
        Kernel::BySize => matmul(out, n, m, n, k, Mat::n(x, k), Mat::t(w, k), false),
        Kernel::Rows => {
            use rayon::prelude::*;
            let rows = m.div_ceil(crate::cpu::threads().max(1)).max(SMALL_ROWS);
            out[..m * n].par_chunks_mut(rows * n).zip(x[..m * k].par_chunks(rows * k)).for_each(|(o, xb)| dot_rows(o, xb, xb.len() / k, w, n, k));
        }
    }
}

/// `out (m x n) = x (m x k) . w^T` by [`dot4`], four outputs at a time: each x chunk is
/// loaded once for four weight rows; the last group repeats the last row where fewer than
/// four are left.
fn dot_rows(out: &mut [f32], x: &[f32], m: usize, w: &[f32], n: usize, k: usize) {
    assert!(x.len() >= m * k && w.len() >= n * k && out.len() >= m * n, "linear_rows: operands too short for ({m} x {k}) . ({n} x {k})^T");
    let wr = |j: usize| &w[j.min(n - 1) * k..(j.min(n - 1) + 1) * k];
    for j in (0..n).step_by(4) {
        let ws = [wr(j), wr(j + 1), wr(j + 2), wr(j + 3)];
        let left = (n - j).min(4);
        for r in 0..m {
            let d = dot4(&x[r * k..(r + 1) * k], ws);
            out[r * n + j..r * n + j + left].copy_from_slice(&d[..left]);
        }
    }
}

/// The dot products of `a` with four slices of its length: AVX2 and FMA where the CPU has
/// them (the build targets plain x86-64, and the compiler does not vectorise a reduction
/// it must keep in order), else a plain loop.
pub fn dot4(a: &[f32], b: [&[f32]; 4]) -> [f32; 4] {
    assert!(b.iter().all(|b| b.len() == a.len()), "dot4: lengths differ");
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has both features (checked above); the lengths are equal.
            return unsafe { dot4_avx2(a, b) };
        }
    }
    b.map(|b| a.iter().zip(b).map(|(x, y)| x * y).sum())
}

/// Two 8-wide accumulators per product (eight independent chains of fused multiply-adds,
/// so the loop is not bound by one chain's latency), each x chunk loaded once for all four.
///
/// # Safety
/// The CPU must have AVX2 and FMA, and every slice of `b` the length of `a`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot4_avx2(a: &[f32], b: [&[f32]; 4]) -> [f32; 4] {
    use std::arch::x86_64::*;
    let n = a.len();
    let mut acc = [_mm256_setzero_ps(); 8];
    let mut i = 0;
    while i + 16 <= n {
        let x0 = _mm256_loadu_ps(a.as_ptr().add(i));
        let x1 = _mm256_loadu_ps(a.as_ptr().add(i + 8));
        for q in 0..4 {
            let p = b[q].as_ptr().add(i);
            acc[2 * q] = _mm256_fmadd_ps(x0, _mm256_loadu_ps(p), acc[2 * q]);
            acc[2 * q + 1] = _mm256_fmadd_ps(x1, _mm256_loadu_ps(p.add(8)), acc[2 * q + 1]);
        }
        i += 16;
    }
    let mut out = [0f32; 4];
    for q in 0..4 {
        let mut lanes = [0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), _mm256_add_ps(acc[2 * q], acc[2 * q + 1]));
        let tail: f32 = a[i..].iter().zip(&b[q][i..]).map(|(x, y)| x * y).sum();
        out[q] = lanes.iter().sum::<f32>() + tail;
    }
    out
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

    /// The small-row loop and gemm agree with the plain product, at row counts on both
    /// sides of the switch and a width that leaves a remainder, on both kernels.
    #[test]
    fn linear_rows_equals_the_plain_product() {
        let (n, k) = (37, 53);
        let w: Vec<f32> = (0..n * k).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
        for m in [1, 3, SMALL_ROWS, SMALL_ROWS + 1, 5 * SMALL_ROWS + 3] {
            let x: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
            let want = naive(m, n, k, &|i, p| x[i * k + p], &|p, j| w[j * k + p]);
            for kernel in [Kernel::BySize, Kernel::Rows] {
                let mut out = vec![f32::NAN; m * n];
                linear_rows_with(&mut out, &x, m, &w, n, k, kernel);
                assert_eq!(out, want, "m {m} {kernel:?}");
            }
        }
    }

    /// Under `Kernel::Rows` a row's bits do not depend on the rows computed with it (random
    /// operands, where the order of the sums shows in the last bits), at the score
    /// network's widths and from one row up: what makes a single frame's lift the same alone
    /// and in a batch.
    #[test]
    fn gemm_gives_a_row_the_same_bits_in_any_batch() {
        let mut s = 1u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        for (n, k) in [(512, 512), (1536, 512), (42, 512), (512, 42), (512, 70)] {
            let x: Vec<f32> = (0..200 * k).map(|_| r()).collect();
            let w: Vec<f32> = (0..n * k).map(|_| r()).collect();
            let rows = |m: usize, from: usize| {
                let mut out = vec![0f32; m * n];
                linear_rows_with(&mut out, &x[from * k..], m, &w, n, k, Kernel::Rows);
                out
            };
            let all = rows(200, 0);
            for (m, from) in [(1, 0), (2, 0), (3, 7), (16, 100), (17, 33), (64, 0), (199, 1)] {
                let part = rows(m, from);
                let same = part.iter().zip(&all[from * n..]).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "({n} x {k}): rows {from}..{} alone differ from the same rows among 200", from + m);
            }
        }
    }

    /// The split products equal the plain one exactly (small integers: every partial sum
    /// is exact in f32, whatever the order).
    #[test]
    fn split_products_equal_the_plain_one() {
        let (m, n, k) = (SPLIT_ROWS * crate::cpu::threads().max(2) + 37, 19, 23);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
        let want = naive(m, n, k, &|i, p| a[i * k + p], &|p, j| b[p * n + j]);
        let mut c = vec![1f32; m * n];
        matmul_tall(&mut c, n, m, n, k, Mat::n(&a, k), Mat::n(&b, n), false);
        assert_eq!(c, want, "matmul_tall");
        // a^T . d with the long dimension m shared: (k x n) from a (m x k) and d (m x n)
        let d: Vec<f32> = (0..m * n).map(|i| ((i * 3) % 7) as f32 - 3.0).collect();
        let want = naive(k, n, m, &|i, p| a[p * k + i], &|p, j| d[p * n + j]);
        let mut g = vec![1f32; k * n];
        matmul_long_inner(&mut g, n, k, n, m, &a, k, &d, n, true);
        assert_eq!(g, want.iter().map(|w| w + 1.0).collect::<Vec<_>>(), "matmul_long_inner, accumulating");
    }
}
