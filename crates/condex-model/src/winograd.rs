//! Winograd's minimal filtering F(4x4, 5x5) on AVX2/FMA, for the trunk's 5x5 convolution
//! (conv1_2, three quarters of a grasp's multiply-adds): each 4x4 block of output pixels is
//! computed from its 8x8 input window with 64 multiply-adds per (input, output) channel pair
//! instead of 400. Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks"
//! (CVPR 2016), the transforms of their Toom-Cook construction.
//!
//! Y = A^T [ (G g G^T) ⊙ (B^T d B) ] A, for the 8x8 window d of each channel and the 5x5
//! kernel g of each channel pair, on the points 0, 1, -1, 2, -2, 1/2, -1/2 and infinity.
//! The weights are transformed once (`U`, [64][C][O]); for each row of 4x4 blocks the
//! windows are transformed (`V`, [64][blocks][C]), the 64 products are 64 small matrix
//! products V[p] U[p] over the channels, and each block's 64 sums transform back to its 16
//! pixels, where the bias and the ReLU are applied. Channels are the vector lanes
//! throughout: every transform is the same arithmetic on eight channels at once.
//!
//! **Precision.** The transforms' coefficients (up to 21 in B, down to 1/360 in G) round in
//! f32 and the transformed values grow: the tests bound the difference from the direct
//! convolution by 2e-6 of the sum of the products' magnitudes (1e-7 for a change of
//! summation order), and the trunk's probabilities stay within 1e-6 of the reference's.

use std::arch::x86_64::*;

/// B^T, the window transform on the points 0, 1, -1, 2, -2, 1/2, -1/2 and infinity (`bt`
/// computes it with the rows' shared terms). Each row j is the interpolation's column for
/// point j times a scale that makes it small integers; G's row j carries the inverse scale.
#[cfg(test)]
const BT: [[f32; 8]; 8] = [
    [4.0, 0.0, -21.0, 0.0, 21.0, 0.0, -4.0, 0.0],
    [0.0, -4.0, -4.0, 17.0, 17.0, -4.0, -4.0, 0.0],
    [0.0, 4.0, -4.0, -17.0, 17.0, 4.0, -4.0, 0.0],
    [0.0, 2.0, 1.0, -10.0, -5.0, 8.0, 4.0, 0.0],
    [0.0, -2.0, 1.0, 10.0, -5.0, -8.0, 4.0, 0.0],
    [0.0, 4.0, 8.0, -5.0, -10.0, 1.0, 2.0, 0.0],
    [0.0, -4.0, 8.0, 5.0, -10.0, -1.0, 2.0, 0.0],
    [0.0, -4.0, 0.0, 21.0, 0.0, -21.0, 0.0, 4.0],
];

/// G: the kernel transform (8 x 5), exact fractions.
const G: [[f64; 5]; 8] = [
    [1.0 / 4.0, 0.0, 0.0, 0.0, 0.0],
    [1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0],
    [1.0 / 18.0, -1.0 / 18.0, 1.0 / 18.0, -1.0 / 18.0, 1.0 / 18.0],
    [1.0 / 360.0, 1.0 / 180.0, 1.0 / 90.0, 1.0 / 45.0, 2.0 / 45.0],
    [1.0 / 360.0, -1.0 / 180.0, 1.0 / 90.0, -1.0 / 45.0, 2.0 / 45.0],
    [16.0 / 45.0, 8.0 / 45.0, 4.0 / 45.0, 2.0 / 45.0, 1.0 / 45.0],
    [16.0 / 45.0, -8.0 / 45.0, 4.0 / 45.0, -2.0 / 45.0, 1.0 / 45.0],
    [0.0, 0.0, 0.0, 0.0, 1.0 / 4.0],
];

/// A^T: the output transform (4 x 8).
#[cfg(test)]
const AT: [[f32; 8]; 4] = [
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
    [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 0.0],
    [0.0, 1.0, 1.0, 4.0, 4.0, 0.25, 0.25, 0.0],
    [0.0, 1.0, -1.0, 8.0, -8.0, 0.125, -0.125, 1.0],
];

/// Blocks of a row of 4x4 blocks per matrix-product call (12 accumulators).
const TILE_BLOCK: usize = 6;

/// A 5x5 SAME convolution (stride 1) + bias (+ ReLU) by F(4x4, 5x5): C channels in (a
/// multiple of 8), O out (a multiple of 16), on h x w images (multiples of 4).
pub(crate) struct Winograd5 {
    c: usize,
    o: usize,
    h: usize,
    w: usize,
    /// U = G g G^T, [64][C][O].
    u: Vec<f32>,
    bias: Vec<f32>,
    relu: bool,
}

/// A row of blocks' transformed windows and products: [64][blocks][C] and [64][blocks][O].
pub(crate) struct Scratch {
    v: Vec<f32>,
    m: Vec<f32>,
}

impl Winograd5 {
    pub(crate) fn supported((o, c, k): (usize, usize, usize), (h, w): (usize, usize)) -> bool {
        k == 5
            && c > 0
            && c.is_multiple_of(8)
            && o > 0
            && o.is_multiple_of(16)
            && h > 0
            && h.is_multiple_of(4)
            && w > 0
            && w.is_multiple_of(4)
    }

    /// weight [O, C, 5, 5], bias [O], then the ReLU where `relu`. Panics on a shape
    /// [`Winograd5::supported`] refuses.
    pub(crate) fn new(weight: &[f32], bias: &[f32], (o, c): (usize, usize), (h, w): (usize, usize), relu: bool) -> Self {
        assert!(Self::supported((o, c, 5), (h, w)), "{o}x{c}x5x5 on {h}x{w} does not fit F(4x4, 5x5)");
        assert_eq!(weight.len(), o * c * 25);
        assert_eq!(bias.len(), o);
        let mut u = vec![0f32; 64 * c * o];
        for oc in 0..o {
            for ci in 0..c {
                let g = &weight[(oc * c + ci) * 25..][..25];
                // G g G^T in f64, rounded once.
                let mut gg = [[0f64; 5]; 8];
                for a in 0..8 {
                    for kx in 0..5 {
                        gg[a][kx] = (0..5).map(|ky| G[a][ky] * g[ky * 5 + kx] as f64).sum();
                    }
                }
                for a in 0..8 {
                    for b in 0..8 {
                        let v: f64 = (0..5).map(|kx| gg[a][kx] * G[b][kx]).sum();
                        u[((a * 8 + b) * c + ci) * o + oc] = v as f32;
                    }
                }
            }
        }
        Self { c, o, h, w, u, bias: bias.to_vec(), relu }
    }

    pub(crate) fn scratch(&self) -> Scratch {
        let blocks = self.w / 4;
        Scratch { v: vec![0f32; 64 * blocks * self.c], m: vec![0f32; 64 * blocks * self.o] }
    }

    /// relu(conv(input) + bias): `input` zero-padded by 2, [h + 4][w + 4][C]; output pixel
    /// (y, x), channel oc at `out[base + y * row + x * o + oc]`.
    ///
    /// # Safety
    /// AVX2 and FMA available.
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn run(&self, input: &[f32], scratch: &mut Scratch, out: &mut [f32], base: usize, row: usize) {
        let (c, o, w) = (self.c, self.o, self.w);
        let pw = w + 4;
        assert_eq!(input.len(), (self.h + 4) * pw * c, "the padded input");
        assert!(base + (self.h - 1) * row + w * o <= out.len(), "the output holds every pixel");
        let blocks = w / 4;
        assert!(scratch.v.len() >= 64 * blocks * c && scratch.m.len() >= 64 * blocks * o);
        for by in 0..self.h / 4 {
            // SAFETY: AVX2 and FMA (this function's contract); the window of block (by, bx)
            // is padded rows 4 by .. 4 by + 8 and columns 4 bx .. 4 bx + 8, inside the input
            // (asserted); the scratch holds 64 x blocks x C and 64 x blocks x O (asserted);
            // the block's pixels lie inside `out` (asserted).
            unsafe {
                for bx in 0..blocks {
                    for cv in (0..c).step_by(8) {
                        let src = input.as_ptr().add(((4 * by) * pw + 4 * bx) * c + cv);
                        let dst = scratch.v.as_mut_ptr().add(bx * c + cv);
                        transform_window(src, pw * c, c, dst, blocks * c);
                    }
                }
                for p in 0..64 {
                    let v = scratch.v.as_ptr().add(p * blocks * c);
                    let u = self.u.as_ptr().add(p * c * o);
                    let m = scratch.m.as_mut_ptr().add(p * blocks * o);
                    for g in (0..o).step_by(16) {
                        let mut t = 0;
                        while t < blocks {
                            let n = (blocks - t).min(TILE_BLOCK);
                            let (v, m) = (v.add(t * c), m.add(t * o + g));
                            match n {
                                6 => products::<6>(v, u.add(g), m, (c, o)),
                                5 => products::<5>(v, u.add(g), m, (c, o)),
                                4 => products::<4>(v, u.add(g), m, (c, o)),
                                3 => products::<3>(v, u.add(g), m, (c, o)),
                                2 => products::<2>(v, u.add(g), m, (c, o)),
                                _ => products::<1>(v, u.add(g), m, (c, o)),
                            }
                            t += n;
                        }
                    }
                }
                for bx in 0..blocks {
                    for ov in (0..o).step_by(8) {
                        let src = scratch.m.as_ptr().add(bx * o + ov);
                        let dst = out.as_mut_ptr().add(base + (4 * by) * row + (4 * bx) * o + ov);
                        let bias = _mm256_loadu_ps(self.bias.as_ptr().add(ov));
                        transform_back(src, blocks * o, dst, (row, o), bias, self.relu);
                    }
                }
            }
        }
    }
}

/// One 8-vector column of B^T x: out[i] = sum_j BT[i][j] x[j], with the rows' shared terms
/// (rows 1-2, 3-4 and 5-6 are even part +- odd part).
#[target_feature(enable = "avx2,fma")]
#[inline]
fn bt(x: [__m256; 8]) -> [__m256; 8] {
    let s = _mm256_set1_ps;
    let (m4, p17, m21, p21) = (s(-4.0), s(17.0), s(-21.0), s(21.0));
    let y0 = _mm256_fmadd_ps(s(4.0), _mm256_sub_ps(x[0], x[6]), _mm256_mul_ps(p21, _mm256_sub_ps(x[4], x[2])));
    // Rows 1, 2: e = -4 x2 + 17 x4 - 4 x6, o = -4 x1 + 17 x3 - 4 x5.
    let e = _mm256_fmadd_ps(m4, _mm256_add_ps(x[2], x[6]), _mm256_mul_ps(p17, x[4]));
    let od = _mm256_fmadd_ps(m4, _mm256_add_ps(x[1], x[5]), _mm256_mul_ps(p17, x[3]));
    let (y1, y2) = (_mm256_add_ps(e, od), _mm256_sub_ps(e, od));
    // Rows 3, 4: e = x2 - 5 x4 + 4 x6, o = 2 x1 - 10 x3 + 8 x5.
    let e = _mm256_fmadd_ps(s(-5.0), x[4], _mm256_fmadd_ps(s(4.0), x[6], x[2]));
    let od = _mm256_fmadd_ps(s(2.0), x[1], _mm256_fmadd_ps(s(-10.0), x[3], _mm256_mul_ps(s(8.0), x[5])));
    let (y3, y4) = (_mm256_add_ps(e, od), _mm256_sub_ps(e, od));
    // Rows 5, 6: e = 8 x2 - 10 x4 + 2 x6, o = 4 x1 - 5 x3 + x5.
    let e = _mm256_fmadd_ps(s(8.0), x[2], _mm256_fmadd_ps(s(-10.0), x[4], _mm256_mul_ps(s(2.0), x[6])));
    let od = _mm256_fmadd_ps(s(4.0), x[1], _mm256_fmadd_ps(s(-5.0), x[3], x[5]));
    let (y5, y6) = (_mm256_add_ps(e, od), _mm256_sub_ps(e, od));
    let y7 = _mm256_fmadd_ps(s(4.0), _mm256_sub_ps(x[7], x[1]), _mm256_mul_ps(m21, _mm256_sub_ps(x[5], x[3])));
    [y0, y1, y2, y3, y4, y5, y6, y7]
}

/// One 8-vector column of A^T m: four outputs.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn at(m: [__m256; 8]) -> [__m256; 4] {
    let s = _mm256_set1_ps;
    let (s1, d1) = (_mm256_add_ps(m[1], m[2]), _mm256_sub_ps(m[1], m[2]));
    let (s2, d2) = (_mm256_add_ps(m[3], m[4]), _mm256_sub_ps(m[3], m[4]));
    let (s3, d3) = (_mm256_add_ps(m[5], m[6]), _mm256_sub_ps(m[5], m[6]));
    let y0 = _mm256_add_ps(_mm256_add_ps(m[0], s1), _mm256_add_ps(s2, s3));
    let y1 = _mm256_fmadd_ps(s(0.5), d3, _mm256_fmadd_ps(s(2.0), d2, d1));
    let y2 = _mm256_fmadd_ps(s(0.25), s3, _mm256_fmadd_ps(s(4.0), s2, s1));
    let y3 = _mm256_add_ps(_mm256_fmadd_ps(s(0.125), d3, _mm256_fmadd_ps(s(8.0), d2, d1)), m[7]);
    [y0, y1, y2, y3]
}

/// V = B^T d B for one 8x8 window of 8 channels: window row i, column j at
/// `src + i * row + j * px`; V[p] (p = 8 a + b) stored at `dst + p * stride`.
///
/// # Safety
/// AVX2 and FMA; the reads and writes inside their buffers.
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::needless_range_loop)] // `j` indexes the window's columns in memory and in `t` alike
unsafe fn transform_window(src: *const f32, row: usize, px: usize, dst: *mut f32, stride: usize) {
    // SAFETY: the caller's contract.
    unsafe {
        // T = B^T d, column by column, then V = T B row by row.
        let mut t = [[_mm256_setzero_ps(); 8]; 8];
        for j in 0..8 {
            let col: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add(i * row + j * px)));
            let y = bt(col);
            for a in 0..8 {
                t[a][j] = y[a];
            }
        }
        for (a, ta) in t.iter().enumerate() {
            let y = bt(*ta);
            for (b, v) in y.iter().enumerate() {
                _mm256_storeu_ps(dst.add((a * 8 + b) * stride), *v);
            }
        }
    }
}

/// Y = A^T M A for one block's 64 sums of 8 channels (M[p] at `src + p * stride`), plus
/// `bias`, then the ReLU where `relu`, stored as its 4x4 pixels at `dst + y * row + x * px`.
///
/// # Safety
/// AVX2 and FMA; the reads and writes inside their buffers.
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::needless_range_loop)] // `b` indexes the sums in memory and in `t` alike
unsafe fn transform_back(src: *const f32, stride: usize, dst: *mut f32, (row, px): (usize, usize), bias: __m256, relu: bool) {
    // SAFETY: the caller's contract.
    unsafe {
        let mut t = [[_mm256_setzero_ps(); 8]; 4];
        for b in 0..8 {
            let col: [__m256; 8] = std::array::from_fn(|a| _mm256_loadu_ps(src.add((a * 8 + b) * stride)));
            let y = at(col);
            for i in 0..4 {
                t[i][b] = y[i];
            }
        }
        let zero = _mm256_setzero_ps();
        for (i, ti) in t.iter().enumerate() {
            let y = at(*ti);
            for (j, v) in y.iter().enumerate() {
                let v = _mm256_add_ps(*v, bias);
                _mm256_storeu_ps(dst.add(i * row + j * px), if relu { _mm256_max_ps(v, zero) } else { v });
            }
        }
    }
}

/// M[t][g..g + 16] = sum over channels of V[t][ci] U[ci][g..g + 16], for P blocks: `v` the
/// first block's C values (blocks C apart), `u` row 0 at output g (rows O apart), `m` the
/// first block's 16 sums (blocks O apart).
///
/// # Safety
/// AVX2 and FMA; the reads and writes inside their buffers.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn products<const P: usize>(v: *const f32, u: *const f32, m: *mut f32, (c, o): (usize, usize)) {
    // SAFETY: the caller's contract.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); 2]; P];
        for ci in 0..c {
            let u0 = _mm256_loadu_ps(u.add(ci * o));
            let u1 = _mm256_loadu_ps(u.add(ci * o + 8));
            for (t, a) in acc.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*v.add(t * c + ci));
                a[0] = _mm256_fmadd_ps(x, u0, a[0]);
                a[1] = _mm256_fmadd_ps(x, u1, a[1]);
            }
        }
        for (t, a) in acc.iter().enumerate() {
            _mm256_storeu_ps(m.add(t * o), a[0]);
            _mm256_storeu_ps(m.add(t * o + 8), a[1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The transforms compute a 1D correlation exactly (up to rounding): y_i = sum_k g_k d_{i+k}.
    #[test]
    fn the_transforms_are_a_correlation() {
        let g = [0.3f64, -1.2, 0.7, 2.0, -0.4];
        let d = [1.0f64, -2.0, 0.5, 3.0, -1.5, 0.25, 2.5, -0.75];
        let gg: Vec<f64> = (0..8).map(|a| (0..5).map(|k| G[a][k] * g[k]).sum()).collect();
        let bd: Vec<f64> = (0..8).map(|a| (0..8).map(|j| BT[a][j] as f64 * d[j]).sum()).collect();
        for i in 0..4 {
            let y: f64 = (0..8).map(|a| AT[i][a] as f64 * gg[a] * bd[a]).sum();
            let want: f64 = (0..5).map(|k| g[k] * d[i + k]).sum();
            assert!((y - want).abs() < 1e-12, "output {i}: {y} against {want}");
        }
    }

    /// The vector transforms are the matrices.
    #[test]
    fn the_vector_transforms_are_the_matrices() {
        if !crate::avx2_trunk::available() {
            eprintln!("AVX2/FMA not available on this CPU: not tested here");
            return;
        }
        let x: [f32; 8] = [1.0, -2.0, 0.5, 3.0, -1.5, 0.25, 2.5, -0.75];
        // SAFETY: AVX2 and FMA are available (checked above).
        unsafe {
            let lanes = |v: __m256| {
                let mut out = [0f32; 8];
                _mm256_storeu_ps(out.as_mut_ptr(), v);
                out[3]
            };
            let y = bt(std::array::from_fn(|i| _mm256_set1_ps(x[i])));
            for a in 0..8 {
                let want: f32 = (0..8).map(|j| BT[a][j] * x[j]).sum();
                assert!((lanes(y[a]) - want).abs() < 1e-4, "B^T row {a}");
            }
            let y = at(std::array::from_fn(|i| _mm256_set1_ps(x[i])));
            for a in 0..4 {
                let want: f32 = (0..8).map(|j| AT[a][j] * x[j]).sum();
                assert!((lanes(y[a]) - want).abs() < 1e-5, "A^T row {a}");
            }
        }
    }
}
