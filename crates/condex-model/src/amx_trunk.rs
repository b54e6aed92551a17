//! The GQ-CNN's conv trunk for inference on AMX tiles: bf16 inputs and weights, f32
//! accumulation, one image at a time through all four convolutions, both LRNs and both
//! max-pools while it stays in L1/L2. Scoring is what the grasp planner waits for. The same
//! tile convolution serves mixed-precision training ([`conv_nchw`]: forward passes and input
//! gradients), with a weight-gradient kernel for the layers whose rows are 32 pixels and
//! channels a multiple of 16 ([`conv_grad_weight_nchw`]: conv1_2); the other weight
//! gradients stay in the f32 kernels of [`crate::conv`].
//!
//! **Layout.** Activations are NHWC, zero-padded, bf16. For output pixel x of row y and
//! kernel row ky, the (kx, channel) values the convolution needs are contiguous in memory:
//! padded[y + ky][x .. x + k][0 .. C]. So a tile of 16 output pixels' inputs is one
//! `tileloadd` of 64 bytes a row, `2 C` bytes apart: the im2col is the load's stride, no
//! columns are ever written. A kernel row is cut into chunks of 32 bf16 (the tile's K); the
//! weights are packed once per chunk as 32x16 tiles, zero where a chunk runs past the
//! kernel. conv1_1 (C = 1) reads 32 pixels a chunk and uses 7 of them; it is 9% of the
//! multiply-adds. Each 16x16 f32 result tile is stored straight into the NHWC output.
//!
//! **Inputs must be finite.** Chunk lanes past the kernel (zero weights) still read real
//! pixels, and 0 x NaN is NaN, so a NaN would spread beyond its receptive field. Frames
//! with NaN or inf are rejected at ingest, before any crop is made.
//!
//! **Precision.** Inputs and weights rounded to bf16 (8 significant bits), products summed in
//! f32. Against the f32 trunk, success probabilities differ by about 1e-3 (the tests and
//! `condex bench model` measure it); the rank order of candidates is what the planner uses.

use crate::amx::{self, TileConfig, bf16};
use crate::avx2_trunk::Lrn;
use crate::fast_trunk::ConvWeights;
use rayon::prelude::*;

/// One SAME convolution (stride 1, odd k) + bias + ReLU, weights packed as bf16 tiles.
struct ConvLayer {
    c: usize,
    o: usize,
    k: usize,
    h: usize,
    w: usize,
    /// Chunks of 32 bf16 per kernel row (k * c values, rounded up).
    chunks: usize,
    /// Padded input rows and columns.
    ph: usize,
    pw: usize,
    /// [ky][chunk][o / 16][16 pairs][16 outputs][2] bf16.
    packed: Vec<u16>,
    bias: Vec<f32>,
}

impl ConvLayer {
    /// weight [O, C, k, k] (f32, row-major), bias [O], on images h x w. Panics on a shape
    /// [`ConvLayer::supported`] refuses or on buffers of the wrong length: the tile loads'
    /// bounds rest on both.
    fn new(weight: &[f32], bias: &[f32], (o, c, k): (usize, usize, usize), (h, w): (usize, usize)) -> Self {
        assert!(c > 0 && Self::supported((o, c, k), (h, w)), "conv {o}x{c}x{k}x{k} on {h}x{w} does not fit the tiles");
        assert_eq!(weight.len(), o * c * k * k, "weight [O, C, k, k]");
        assert_eq!(bias.len(), o, "bias [O]");
        let chunks = (k * c).div_ceil(32);
        let p = k / 2;
        let ph = h + 2 * p;
        // The last pixel's chunks read chunks * 32 values from its first one.
        let pw = (w + 2 * p).max(w - 1 + (chunks * 32).div_ceil(c));
        let nb = o / 16;
        let mut packed = vec![0u16; k * chunks * nb * 512];
        for ky in 0..k {
            for j in 0..chunks {
                for t in 0..nb {
                    for e in 0..32 {
                        let q = j * 32 + e;
                        let (kx, ci) = (q / c, q % c);
                        if kx >= k {
                            continue;
                        }
                        for n in 0..16 {
                            let oc = t * 16 + n;
                            let v = weight[((oc * c + ci) * k + ky) * k + kx];
                            packed[(((ky * chunks + j) * nb + t) * 16 + e / 2) * 32 + n * 2 + e % 2] = bf16(v);
                        }
                    }
                }
            }
        }
        Self { c, o, k, h, w, chunks, ph, pw, packed, bias: bias.to_vec() }
    }

    fn padded_len(&self) -> usize {
        self.ph * self.pw * self.c
    }

    /// Index in the padded input of interior pixel (y, x), channel 0.
    fn interior(&self, y: usize, x: usize) -> usize {
        let p = self.k / 2;
        ((y + p) * self.pw + x + p) * self.c
    }

    /// acc [h * w][o] := conv(input) (no bias), on tiles.
    ///
    /// # Safety
    /// AMX available and this thread's tiles configured with [`TileConfig::all_full`].
    unsafe fn run(&self, input: &[u16], acc: &mut [f32]) {
        assert_eq!(input.len(), self.padded_len());
        assert!(acc.len() >= self.h * self.w * self.o);
        // Highest value a tile load touches: row 15 of the last block's last chunk.
        let last = ((self.h - 1 + self.k - 1) * self.pw + self.w - 1) * self.c + self.chunks * 32;
        assert!(last <= input.len(), "the padded width covers every chunk");
        let blocks = self.h * self.w / 16;
        let nb = self.o / 16;
        // The groups of blocks are whole because `new` accepted only `supported` shapes.
        let a_ptr = |m: usize, ky: usize, j: usize| -> *const u8 {
            let (y, x0) = (m * 16 / self.w, m * 16 % self.w);
            // SAFETY: `m`, `ky` and `j` index pixel blocks, kernel rows and channel chunks of
            // the padded input, whose last row lies inside `input` (asserted above).
            unsafe { input.as_ptr().add(((y + ky) * self.pw + x0) * self.c + j * 32).cast() }
        };
        let b_ptr = |ky: usize, j: usize, t: usize| -> *const u8 {
            // SAFETY: the packed weights hold k x chunks x nb tiles of 512 bytes, and `ky`,
            // `j`, `t` stay below those counts.
            unsafe { self.packed.as_ptr().add(((ky * self.chunks + j) * nb + t) * 512).cast() }
        };
        let acc = acc.as_mut_ptr();
        // SAFETY: `acc` holds blocks x 16 rows of `o` floats; `m` < blocks and `t` < o / 16.
        let c_ptr = |m: usize, t: usize| -> *mut u8 { unsafe { acc.add(m * 16 * self.o + t * 16).cast() } };
        let (a_stride, c_stride) = (self.c * 2, self.o * 4);
        // SAFETY: AMX available and the tiles configured (this function's contract); the
        // pointers above stay inside their buffers.
        unsafe {
            match nb {
                // Four pixel blocks against one tile of outputs: B loaded once, used 4 times.
                1 => {
                    for m in (0..blocks).step_by(4) {
                        amx::zero_accumulators();
                        for ky in 0..self.k {
                            for j in 0..self.chunks {
                                amx::load::<5>(b_ptr(ky, j, 0), 64);
                                amx::load::<4>(a_ptr(m, ky, j), a_stride);
                                amx::dot_bf16::<0, 4, 5>();
                                amx::load::<6>(a_ptr(m + 1, ky, j), a_stride);
                                amx::dot_bf16::<1, 6, 5>();
                                amx::load::<4>(a_ptr(m + 2, ky, j), a_stride);
                                amx::dot_bf16::<2, 4, 5>();
                                amx::load::<6>(a_ptr(m + 3, ky, j), a_stride);
                                amx::dot_bf16::<3, 6, 5>();
                            }
                        }
                        amx::store_accumulators([c_ptr(m, 0), c_ptr(m + 1, 0), c_ptr(m + 2, 0), c_ptr(m + 3, 0)], c_stride);
                    }
                }
                // Two pixel blocks against two output tiles.
                2 => {
                    for m in (0..blocks).step_by(2) {
                        amx::zero_accumulators();
                        for ky in 0..self.k {
                            for j in 0..self.chunks {
                                amx::load::<5>(b_ptr(ky, j, 0), 64);
                                amx::load::<7>(b_ptr(ky, j, 1), 64);
                                amx::load::<4>(a_ptr(m, ky, j), a_stride);
                                amx::dot_bf16::<0, 4, 5>();
                                amx::dot_bf16::<1, 4, 7>();
                                amx::load::<6>(a_ptr(m + 1, ky, j), a_stride);
                                amx::dot_bf16::<2, 6, 5>();
                                amx::dot_bf16::<3, 6, 7>();
                            }
                        }
                        amx::store_accumulators([c_ptr(m, 0), c_ptr(m, 1), c_ptr(m + 1, 0), c_ptr(m + 1, 1)], c_stride);
                    }
                }
                // One pixel block against four output tiles at a time (64 outputs).
                _ => {
                    for m in 0..blocks {
                        for t in (0..nb).step_by(4) {
                            amx::zero_accumulators();
                            for ky in 0..self.k {
                                for j in 0..self.chunks {
                                    amx::load::<4>(a_ptr(m, ky, j), a_stride);
                                    amx::load::<5>(b_ptr(ky, j, t), 64);
                                    amx::load::<6>(b_ptr(ky, j, t + 1), 64);
                                    amx::load::<7>(b_ptr(ky, j, t + 2), 64);
                                    amx::dot_bf16::<0, 4, 5>();
                                    amx::dot_bf16::<1, 4, 6>();
                                    amx::dot_bf16::<2, 4, 7>();
                                    amx::load::<5>(b_ptr(ky, j, t + 3), 64);
                                    amx::dot_bf16::<3, 4, 5>();
                                }
                            }
                            amx::store_accumulators([c_ptr(m, t), c_ptr(m, t + 1), c_ptr(m, t + 2), c_ptr(m, t + 3)], c_stride);
                        }
                    }
                }
            }
        }
    }

    /// Whether the tile kernels handle this shape: outputs in whole tiles (16, 32 or a
    /// multiple of 64, at most 256: [`activate`] holds a pixel's channels in 16 vectors),
    /// rows in whole 16-pixel blocks, blocks in whole groups, a non-empty image.
    fn supported((o, c, k): (usize, usize, usize), (h, w): (usize, usize)) -> bool {
        if c == 0 || h == 0 || w == 0 {
            return false;
        }
        let group = match o / 16 {
            1 => 4,
            2 => 2,
            _ => 1,
        };
        k % 2 == 1 && (o == 16 || o == 32 || (o > 0 && o % 64 == 0 && o <= 256)) && w % 16 == 0 && (h * w / 16) % group == 0
    }
}

/// Per-thread buffers: each layer's padded input (borders stay zero) and the f32 result.
pub(crate) struct Buffers {
    inputs: [Vec<u16>; 4],
    acc: Vec<f32>,
}

/// The four convolutions of the trunk as bf16 tiles: normalized crop -> the flattened
/// features fc3 reads (`crate::fast_trunk` adds fc3 and the pose stream).
pub(crate) struct AmxConvs {
    layers: [ConvLayer; 4],
    lrn: Lrn,
}

impl AmxConvs {
    /// `None` where AMX is not available, the LRN is not DexNet's or a layer's widths do not
    /// fit the tiles. `convs`: (weight [O, C, k, k], bias [O]) with their shapes, on the
    /// trunk's 32, 32, 16 and 16 pixel images.
    pub(crate) fn new(convs: &[ConvWeights; 4], lrn: Lrn) -> Option<Self> {
        if !amx::available() || lrn.0 != 2 || lrn.2 != 0.75 {
            return None;
        }
        let sizes = [(32, 32), (32, 32), (16, 16), (16, 16)];
        if convs.iter().zip(sizes).any(|(l, hw)| l.shape.1 == 0 || !ConvLayer::supported(l.shape, hw)) || !ConvWeights::chain(convs) {
            return None;
        }
        let layers = std::array::from_fn(|i| ConvLayer::new(&convs[i].weight, &convs[i].bias, convs[i].shape, sizes[i]));
        Some(Self { layers, lrn })
    }

    pub(crate) fn buffers(&self) -> Buffers {
        Buffers {
            inputs: std::array::from_fn(|i| vec![0u16; self.layers[i].padded_len()]),
            acc: vec![0f32; 32 * 32 * self.layers.iter().map(|l| l.o).max().unwrap_or(0)],
        }
    }

    /// Normalized crops (`v * scale + shift` of crops [N * 32 * 32] in meters) -> `flat`
    /// [N][8][8][f] (HWC), the images shared among the threads.
    pub(crate) fn flat_features(&self, crops: &[f32], (scale, shift): (f32, f32), flat: &mut [f32]) {
        let f = self.layers[3].o;
        flat.par_chunks_mut(f * 64).zip(crops.par_chunks(1024)).for_each_init(
            || self.buffers(),
            |bufs, (out, crop)| {
                // SAFETY: `new` returned Some only where `amx::available()`; the tiles are
                // configured for this thread right here and released after the image.
                unsafe {
                    TileConfig::all_full().load();
                    self.image(crop, (scale, shift), bufs, out);
                    amx::release();
                }
            },
        );
    }

    /// One crop through the four convolutions -> out [8][8][f] (HWC).
    ///
    /// # Safety
    /// AMX available and this thread's tiles configured.
    unsafe fn image(&self, crop: &[f32], (scale, shift): (f32, f32), bufs: &mut Buffers, out: &mut [f32]) {
        let [l0, l1, l2, l3] = &self.layers;
        let Buffers { inputs: [i0, i1, i2, i3], acc } = bufs;
        for y in 0..32 {
            let dst = l0.interior(y, 0);
            for (d, &v) in i0[dst..dst + 32].iter_mut().zip(&crop[y * 32..(y + 1) * 32]) {
                *d = bf16(v * scale + shift);
            }
        }
        // SAFETY: AMX available and the tiles configured (this function's contract); every buffer
        // is the size `buffers` gave it for these layers.
        unsafe {
            l0.run(i0, acc);
            activate(acc, l0, None, Sink::Next(l1, i1));
            l1.run(i1, acc);
            activate(acc, l1, Some(self.lrn), Sink::Next(l2, i2));
            l2.run(i2, acc);
            activate(acc, l2, None, Sink::Next(l3, i3));
            l3.run(i3, acc);
            activate(acc, l3, Some(self.lrn), Sink::Features(out));
        }
    }
}

/// Where each activated pixel's channels go: the next layer's padded bf16 input, or the
/// flattened f32 features (HWC) fc3 reads.
enum Sink<'a> {
    Next(&'a ConvLayer, &'a mut [u16]),
    Features(&'a mut [f32]),
}

/// relu(acc + bias) [h * w][o], then where `lrn` is given LRN across each pixel's channels
/// and a 2x2 max-pool, into `sink`. AVX-512, 16 channels a vector; the LRN's neighbours
/// across vectors come from `valignd` on the next and previous vectors.
///
/// # Safety
/// AVX-512F available (implied by AMX); `o` a multiple of 16, at most 256, LRN radius 2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // `t` indexes the vectors, their neighbours and memory alike
unsafe fn activate(acc: &mut [f32], l: &ConvLayer, lrn: Option<Lrn>, mut sink: Sink) {
    use std::arch::x86_64::*;
    let (o, nt) = (l.o, l.o / 16);
    debug_assert!(o % 16 == 0 && nt <= 16);
    assert!(acc.len() >= l.h * l.w * o);
    let ptr = acc.as_mut_ptr();
    // SAFETY: AVX-512F available (this function's contract); every access is within the h x w x o
    // floats of `acc` (asserted above).
    unsafe {
        let zero = _mm512_setzero_ps();
        for px in 0..l.h * l.w {
            let mut v = [zero; 16];
            for t in 0..nt {
                let b = _mm512_loadu_ps(l.bias.as_ptr().add(16 * t));
                v[t] = _mm512_max_ps(_mm512_add_ps(_mm512_loadu_ps(ptr.add(px * o + 16 * t)), b), zero);
            }
            if let Some((radius, alpha, beta, bias)) = lrn {
                debug_assert!(radius == 2 && beta == 0.75);
                let mut sq = [zero; 16];
                for t in 0..nt {
                    sq[t] = _mm512_mul_ps(v[t], v[t]);
                }
                let (alpha, bias) = (_mm512_set1_ps(alpha), _mm512_set1_ps(bias));
                for t in 0..nt {
                    let (cur, prev, next) = (
                        _mm512_castps_si512(sq[t]),
                        _mm512_castps_si512(if t > 0 { sq[t - 1] } else { zero }),
                        _mm512_castps_si512(if t + 1 < nt { sq[t + 1] } else { zero }),
                    );
                    // Channel c gets c - 1, c - 2 (from prev at the start) and c + 1, c + 2.
                    let down1 = _mm512_castsi512_ps(_mm512_alignr_epi32::<15>(cur, prev));
                    let down2 = _mm512_castsi512_ps(_mm512_alignr_epi32::<14>(cur, prev));
                    let up1 = _mm512_castsi512_ps(_mm512_alignr_epi32::<1>(next, cur));
                    let up2 = _mm512_castsi512_ps(_mm512_alignr_epi32::<2>(next, cur));
                    let sum = _mm512_add_ps(_mm512_add_ps(sq[t], _mm512_add_ps(down1, down2)), _mm512_add_ps(up1, up2));
                    let s = _mm512_fmadd_ps(alpha, sum, bias);
                    let r = _mm512_sqrt_ps(s);
                    // x * s^-0.75 = x / (sqrt(s) * sqrt(sqrt(s))), as the f32 LRN computes it.
                    v[t] = _mm512_div_ps(v[t], _mm512_mul_ps(r, _mm512_sqrt_ps(r)));
                }
            }
            if lrn.is_some() {
                for t in 0..nt {
                    _mm512_storeu_ps(ptr.add(px * o + 16 * t), v[t]);
                }
            } else if let Sink::Next(next, dst) = &mut sink {
                let at = next.interior(px / l.w, px % l.w);
                for t in 0..nt {
                    store_bf16(dst[at + 16 * t..][..16].as_mut_ptr(), v[t]);
                }
            } else {
                unreachable!("features come from the pooled layer");
            }
        }
        if lrn.is_none() {
            return;
        }
        let at = |y: usize, x: usize, t: usize| ptr.add((y * l.w + x) * o + 16 * t);
        for y in 0..l.h / 2 {
            for x in 0..l.w / 2 {
                for t in 0..nt {
                    let m = _mm512_max_ps(
                        _mm512_max_ps(_mm512_loadu_ps(at(2 * y, 2 * x, t)), _mm512_loadu_ps(at(2 * y, 2 * x + 1, t))),
                        _mm512_max_ps(_mm512_loadu_ps(at(2 * y + 1, 2 * x, t)), _mm512_loadu_ps(at(2 * y + 1, 2 * x + 1, t))),
                    );
                    match &mut sink {
                        Sink::Next(next, dst) => store_bf16(dst[next.interior(y, x) + 16 * t..][..16].as_mut_ptr(), m),
                        Sink::Features(out) => _mm512_storeu_ps(out[(y * (l.w / 2) + x) * o + 16 * t..][..16].as_mut_ptr(), m),
                    }
                }
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn activate(_: &mut [f32], _: &ConvLayer, _: Option<Lrn>, _: Sink) {
    unreachable!("AMX kernels run on x86_64 only (`amx::available()` is false elsewhere)")
}

/// 16 f32 -> 16 bf16 at `dst`, rounding to nearest even as [`bf16`] does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn store_bf16(dst: *mut u16, v: std::arch::x86_64::__m512) {
    use std::arch::x86_64::*;
    let bits = _mm512_castps_si512(v);
    let lsb = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
    let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(_mm512_add_epi32(bits, _mm512_set1_epi32(0x7fff)), lsb));
    // SAFETY: `dst` points at 16 writable u16 (this function's contract).
    unsafe { _mm256_storeu_si256(dst.cast(), _mm512_cvtepi32_epi16(rounded)) };
}

/// A SAME convolution of an NCHW f32 batch on AMX tiles (bf16 inputs and weights, f32 sums):
/// y [N, O, H, W] = x [N, C, H, W] (*) weight [O, C, k, k] (+ bias) (then ReLU), what
/// `crate::conv`'s f32 forward computes, to bf16 precision. Mixed-precision training runs its
/// forward pass and input gradient on this. `None` where AMX is not available or the shape
/// does not fit the tiles (the caller's f32 kernel then serves).
pub(crate) fn conv_nchw(
    x: &[f32],
    (n, c, h, w): (usize, usize, usize, usize),
    weight: &[f32],
    o: usize,
    k: usize,
    bias: Option<&[f32]>,
    relu: bool,
) -> Option<Vec<f32>> {
    if !amx::available() || !ConvLayer::supported((o, c, k), (h, w)) || x.len() != n * c * h * w || weight.len() != o * c * k * k {
        return None;
    }
    let zeros = vec![0f32; o];
    let layer = ConvLayer::new(weight, bias.unwrap_or(&zeros), (o, c, k), (h, w));
    let hw = h * w;
    let mut out = vec![0f32; n * o * hw];
    out.par_chunks_mut(o * hw).zip(x.par_chunks(c * hw)).for_each_init(
        || (vec![0u16; layer.padded_len()], vec![0f32; hw * o]),
        |(padded, acc), (y, xb)| {
            for ci in 0..c {
                for row in 0..h {
                    for (col, &v) in xb[(ci * h + row) * w..][..w].iter().enumerate() {
                        padded[layer.interior(row, col) + ci] = bf16(v);
                    }
                }
            }
            // SAFETY: AMX is available (checked above); the tiles are configured here, for
            // this thread, and released after the image.
            unsafe {
                TileConfig::all_full().load();
                layer.run(padded, acc);
                amx::release();
            }
            for (oc, (yo, b)) in y.chunks_exact_mut(hw).zip(&layer.bias).enumerate() {
                for (px, v) in yo.iter_mut().enumerate() {
                    let s = acc[px * o + oc] + b;
                    *v = if relu { s.max(0.0) } else { s };
                }
            }
        },
    );
    Some(out)
}

/// The weight gradient of a SAME convolution on AMX tiles: dW [O, C, k, k] = sum over
/// images and pixels of grad [N, O, H, W] x shifted x [N, C, H, W], bf16 inputs, f32 sums.
/// Computed transposed, dW^T [(c / 16, ky, kx, c % 16), O]: a tile of 16 channels' rows,
/// each 32 pixels of one image row shifted by (ky, kx), is a single strided load from the
/// padded bf16 image (no columns are built), and the gradient is packed once per image as
/// the tiles' second operand. `None` where AMX is not available or the shape does not fit:
/// channels in sixteens, rows of 32k pixels, 16 or 64k outputs.
pub(crate) fn conv_grad_weight_nchw(
    x: &[f32],
    (n, c, h, w): (usize, usize, usize, usize),
    grad: &[f32],
    o: usize,
    k: usize,
) -> Option<Vec<f32>> {
    if !amx::available()
        || c == 0
        || h == 0
        || w == 0
        || c % 16 != 0
        || w % 32 != 0
        || !(o == 16 || (o > 0 && o.is_multiple_of(64)))
        || k.is_multiple_of(2)
    {
        return None;
    }
    let p = k / 2;
    let (ph, pw, hw) = (h + 2 * p, w + 2 * p, h * w);
    let (groups, ot, chunks) = (c / 16, o / 16, hw / 32);
    let rtiles = groups * k * k;
    let threads = rayon::current_num_threads().max(1);
    let per = n.div_ceil(threads);
    let partials: Vec<Vec<f32>> = (0..threads)
        .into_par_iter()
        .map(|t| {
            let mut dwt = vec![0f32; rtiles * 16 * o];
            let mut padded = vec![0u16; c * ph * pw];
            let mut packed = vec![0u16; chunks * ot * 512];
            for b in t * per..((t + 1) * per).min(n) {
                let (xb, gb) = (&x[b * c * hw..(b + 1) * c * hw], &grad[b * o * hw..(b + 1) * o * hw]);
                for ci in 0..c {
                    for row in 0..h {
                        let dst = (ci * ph + row + p) * pw + p;
                        for (d, &v) in padded[dst..dst + w].iter_mut().zip(&xb[(ci * h + row) * w..][..w]) {
                            *d = bf16(v);
                        }
                    }
                }
                // packed [chunk][o tile][16 pixel pairs][16 outputs][2]
                for oc in 0..o {
                    let (tile, col) = (oc / 16, oc % 16);
                    for (px, &v) in gb[oc * hw..(oc + 1) * hw].iter().enumerate() {
                        let (chunk, q) = (px / 32, px % 32);
                        packed[((chunk * ot + tile) * 16 + q / 2) * 32 + col * 2 + q % 2] = bf16(v);
                    }
                }
                // SAFETY: AMX is available (checked above), the tiles are configured here for
                // this thread; every pointer below stays inside its buffer: A rows start at
                // most at (c - 1, h - 1 + 2p, kx + x0) and read 32 values, within pw.
                unsafe {
                    TileConfig::all_full().load();
                    grad_weight_image(&padded, &packed, &mut dwt, (ph, pw, w), (groups, k, ot, chunks));
                    amx::release();
                }
            }
            dwt
        })
        .collect();
    let mut dw = vec![0f32; o * c * k * k];
    for part in partials {
        for g in 0..groups {
            for ky in 0..k {
                for kx in 0..k {
                    let rt = (g * k + ky) * k + kx;
                    for ci in 0..16 {
                        for oc in 0..o {
                            dw[((oc * c + g * 16 + ci) * k + ky) * k + kx] += part[(rt * 16 + ci) * o + oc];
                        }
                    }
                }
            }
        }
    }
    Some(dw)
}

/// One image's contribution to dW^T ([`conv_grad_weight_nchw`]): accumulator tiles loaded
/// from `dwt`, every pixel chunk added, stored back.
///
/// # Safety
/// AMX available, this thread's tiles configured; the buffers sized as the caller makes them.
unsafe fn grad_weight_image(
    padded: &[u16],
    packed: &[u16],
    dwt: &mut [f32],
    (ph, pw, w): (usize, usize, usize),
    (groups, k, ot, chunks): (usize, usize, usize, usize),
) {
    let o = ot * 16;
    let rtiles = groups * k * k;
    let (a_stride, c_stride) = (ph * pw * 2, o * 4);
    let dwt = dwt.as_mut_ptr();
    // A: channels g*16.., image row y + ky, columns x0 + kx .. + 32 of the padded image.
    let a_ptr = |rt: usize, chunk: usize| -> *const u8 {
        let (g, ky, kx) = (rt / (k * k), rt / k % k, rt % k);
        let (y, x0) = (chunk * 32 / w, chunk * 32 % w);
        // SAFETY: `rt`, `chunk` index the groups x k x k row tiles and the pixel chunks of the
        // padded image, inside `padded` as the caller sizes it (this function's contract).
        unsafe { padded.as_ptr().add((g * 16 * ph + y + ky) * pw + x0 + kx).cast() }
    };
    // SAFETY: `chunk` < chunks and `t` < ot: inside `packed` as the caller sizes it.
    let b_ptr = |chunk: usize, t: usize| -> *const u8 { unsafe { packed.as_ptr().add((chunk * ot + t) * 512).cast() } };
    // SAFETY: `rt` < groups x k x k and `t` < ot: inside `dwt`, rtiles x 16 rows of `o` floats.
    let c_ptr = |rt: usize, t: usize| -> *mut u8 { unsafe { dwt.add(rt * 16 * o + t * 16).cast() } };
    // SAFETY: AMX available and the tiles configured (this function's contract); the pointers above
    // stay inside their buffers.
    unsafe {
        if ot >= 4 {
            // One tile of rows against four output tiles: A loaded once, used 4 times.
            for rt in 0..rtiles {
                for t in (0..ot).step_by(4) {
                    amx::load_accumulators([c_ptr(rt, t), c_ptr(rt, t + 1), c_ptr(rt, t + 2), c_ptr(rt, t + 3)], c_stride);
                    for chunk in 0..chunks {
                        amx::load::<4>(a_ptr(rt, chunk), a_stride);
                        amx::load::<5>(b_ptr(chunk, t), 64);
                        amx::load::<6>(b_ptr(chunk, t + 1), 64);
                        amx::load::<7>(b_ptr(chunk, t + 2), 64);
                        amx::dot_bf16::<0, 4, 5>();
                        amx::dot_bf16::<1, 4, 6>();
                        amx::dot_bf16::<2, 4, 7>();
                        amx::load::<5>(b_ptr(chunk, t + 3), 64);
                        amx::dot_bf16::<3, 4, 5>();
                    }
                    amx::store_accumulators([c_ptr(rt, t), c_ptr(rt, t + 1), c_ptr(rt, t + 2), c_ptr(rt, t + 3)], c_stride);
                }
            }
        } else {
            // 16 outputs: four tiles of rows against the one output tile, B used 4 times.
            let mut rt = 0;
            while rt + 4 <= rtiles {
                amx::load_accumulators([c_ptr(rt, 0), c_ptr(rt + 1, 0), c_ptr(rt + 2, 0), c_ptr(rt + 3, 0)], c_stride);
                for chunk in 0..chunks {
                    amx::load::<5>(b_ptr(chunk, 0), 64);
                    amx::load::<4>(a_ptr(rt, chunk), a_stride);
                    amx::dot_bf16::<0, 4, 5>();
                    amx::load::<6>(a_ptr(rt + 1, chunk), a_stride);
                    amx::dot_bf16::<1, 6, 5>();
                    amx::load::<4>(a_ptr(rt + 2, chunk), a_stride);
                    amx::dot_bf16::<2, 4, 5>();
                    amx::load::<6>(a_ptr(rt + 3, chunk), a_stride);
                    amx::dot_bf16::<3, 6, 5>();
                }
                amx::store_accumulators([c_ptr(rt, 0), c_ptr(rt + 1, 0), c_ptr(rt + 2, 0), c_ptr(rt + 3, 0)], c_stride);
                rt += 4;
            }
            for rt in rt..rtiles {
                amx::load::<0>(c_ptr(rt, 0), c_stride);
                for chunk in 0..chunks {
                    amx::load::<5>(b_ptr(chunk, 0), 64);
                    amx::load::<4>(a_ptr(rt, chunk), a_stride);
                    amx::dot_bf16::<0, 4, 5>();
                }
                amx::store::<0>(c_ptr(rt, 0), c_stride);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX-512 activation (bias, ReLU, LRN across vectors, 2x2 max-pool) against the
    /// formula, with an alpha large enough that a wrong neighbour would show (DexNet's 2e-5
    /// barely moves the values).
    #[test]
    fn activation_matches_the_lrn_formula_across_channel_vectors() {
        if !amx::available() {
            eprintln!("AMX not available on this machine: the AVX-512 activation is not tested here");
            return;
        }
        let (h, w, k, c) = (16, 16, 3, 16);
        let lrn: Lrn = (2, 0.1, 0.75, 1.0);
        for o in [16, 32, 64] {
            let bias: Vec<f32> = (0..o).map(|i| (i % 5) as f32 * 0.1 - 0.2).collect();
            let layer = ConvLayer::new(&vec![0.0; o * c * k * k], &bias, (o, c, k), (h, w));
            let mut acc: Vec<f32> = (0..h * w * o).map(|i| ((i * 7919 % 1000) as f32 / 250.0) - 1.5).collect();
            // The formula, pixel by pixel (HWC).
            let mut want = vec![0f32; h * w * o];
            for px in 0..h * w {
                let v: Vec<f32> = (0..o).map(|ch| (acc[px * o + ch] + bias[ch]).max(0.0)).collect();
                for ch in 0..o {
                    let s: f32 = (ch.saturating_sub(2)..=(ch + 2).min(o - 1)).map(|j| v[j] * v[j]).sum();
                    want[px * o + ch] = v[ch] / (1.0 + 0.1 * s).powf(0.75);
                }
            }
            let mut pooled = vec![0f32; h / 2 * w / 2 * o];
            for y in 0..h / 2 {
                for x in 0..w / 2 {
                    for ch in 0..o {
                        let at = |dy: usize, dx: usize| want[((2 * y + dy) * w + 2 * x + dx) * o + ch];
                        pooled[(y * w / 2 + x) * o + ch] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                    }
                }
            }
            let mut got = vec![0f32; pooled.len()];
            // SAFETY: AMX (and so AVX-512) is available; o is 16, 32 or 64.
            unsafe { activate(&mut acc, &layer, Some(lrn), Sink::Features(&mut got)) };
            for (i, (g, e)) in got.iter().zip(&pooled).enumerate() {
                assert!((g - e).abs() <= 1e-5 * e.abs().max(1.0), "o = {o}, value {i}: {g} against {e}");
            }
        }
    }
}
