//! The GQ-CNN's conv trunk for inference on AVX2 and FMA: f32 throughout, one image at a
//! time through all four convolutions, both LRNs and both max-pools while it stays in L1/L2,
//! for the CPUs without AMX tiles (Intel Core, AMD Ryzen and EPYC).
//!
//! **Layout.** Activations are NHWC, zero-padded by k / 2, f32. For output pixel x of row y
//! and kernel row ky, the (kx, channel) values the convolution reads are contiguous:
//! padded[y + ky][x .. x + k][0 .. C], k C floats (80 for conv1_2). Weights are packed once
//! per group of 16 outputs as [ky][kx C][16]: the 16 outputs' weights of one (ky, kx, c)
//! are two 8-float vectors.
//!
//! **The kernel** ([`ConvLayer::block`]): 6 neighbouring output pixels x 16 outputs held in
//! 12 accumulator registers. Each step loads the two weight vectors once and broadcasts each
//! pixel's input value: 12 FMAs for 8 loads, so the two FMA pipes, not the loads, set the
//! pace. A row's last pixels run the same kernel with fewer pixels (4 or 2). The bias starts
//! the sums and the ReLU is applied at the store, which writes straight into the next
//! layer's padded input where no LRN follows.
//!
//! **LRN and max-pool** ([`lrn_pool`]) read the layer's dense result once: a pixel's window
//! of five channels is five unaligned loads at offsets -2..2 from its own channels, with the
//! lanes that fall outside the pixel masked to zero, then x (bias + alpha s)^-0.75 as the f32
//! LRN computes it (two square roots, a reciprocal), and the maximum of the 2x2 pixels.
//!
//! **Precision.** The same f32 arithmetic as the reference kernels in another order: the
//! features agree to float rounding (about 1e-6 relative; the tests measure it).

use crate::fast_trunk::ConvWeights;
#[cfg(target_arch = "x86_64")]
use crate::winograd::{Scratch, Winograd5};
/// Elsewhere there is no Winograd form (nor any AVX2 kernel: [`available`] is false).
#[cfg(not(target_arch = "x86_64"))]
pub(crate) struct Scratch;
use rayon::prelude::*;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// TensorFlow's LRN parameters: (radius, alpha, beta, bias).
pub(crate) type Lrn = (usize, f32, f32, f32);

/// Output pixels per kernel call (12 accumulators of the 16 ymm registers).
const BLOCK: usize = 6;

/// Whether this CPU runs the AVX2/FMA kernels.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// One SAME convolution (stride 1, odd k) + bias + ReLU, weights packed for the kernel.
pub(crate) struct ConvLayer {
    pub(crate) c: usize,
    pub(crate) o: usize,
    k: usize,
    h: usize,
    w: usize,
    /// Padded input rows and columns.
    ph: usize,
    pw: usize,
    /// [o / 16][ky][kx * c + ci][16] f32.
    packed: Vec<f32>,
    bias: Vec<f32>,
    /// Whether the ReLU follows (the trunk's layers; not a gradient's convolution).
    relu: bool,
    /// The same layer by F(4x4, 5x5) where its shape allows (`crate::winograd`): what runs.
    #[cfg(target_arch = "x86_64")]
    winograd: Option<Winograd5>,
}

/// Where a convolution's activated pixels go: `base + y * row + x * o`, channel by channel,
/// in a buffer borrowed mutably for `'a` (so it outlives the write and aliases nothing).
struct Dst<'a> {
    ptr: *mut f32,
    len: usize,
    base: usize,
    row: usize,
    _buffer: std::marker::PhantomData<&'a mut [f32]>,
}

impl ConvLayer {
    /// Whether a layer of these widths runs here: odd k, outputs in sixteens.
    pub(crate) fn supported((o, c, k): (usize, usize, usize), (h, w): (usize, usize)) -> bool {
        c > 0 && o > 0 && o.is_multiple_of(16) && k % 2 == 1 && h > 0 && w > 0
    }

    /// weight [O, C, k, k] (f32, row-major), bias [O], on images h x w. Panics on a shape
    /// [`ConvLayer::supported`] refuses or on buffers of the wrong length: the kernel's
    /// bounds rest on both.
    pub(crate) fn new(weight: &[f32], bias: &[f32], (o, c, k): (usize, usize, usize), (h, w): (usize, usize), relu: bool) -> Self {
        assert!(Self::supported((o, c, k), (h, w)), "conv {o}x{c}x{k}x{k} on {h}x{w} does not fit the AVX2 kernel");
        assert_eq!(weight.len(), o * c * k * k, "weight [O, C, k, k]");
        assert_eq!(bias.len(), o, "bias [O]");
        let kc = k * c;
        let mut packed = vec![0f32; o * k * kc];
        for g in 0..o / 16 {
            for ky in 0..k {
                for kx in 0..k {
                    for ci in 0..c {
                        for n in 0..16 {
                            let oc = g * 16 + n;
                            packed[((g * k + ky) * kc + kx * c + ci) * 16 + n] = weight[((oc * c + ci) * k + ky) * k + kx];
                        }
                    }
                }
            }
        }
        let p = k / 2;
        Self {
            c,
            o,
            k,
            h,
            w,
            ph: h + 2 * p,
            pw: w + 2 * p,
            packed,
            bias: bias.to_vec(),
            relu,
            #[cfg(target_arch = "x86_64")]
            winograd: Winograd5::supported((o, c, k), (h, w)).then(|| Winograd5::new(weight, bias, (o, c), (h, w), relu)),
        }
    }

    /// The per-thread scratch its Winograd form needs, if it has one.
    fn scratch(&self) -> Option<Scratch> {
        #[cfg(target_arch = "x86_64")]
        {
            self.winograd.as_ref().map(Winograd5::scratch)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            None
        }
    }

    pub(crate) fn padded_len(&self) -> usize {
        self.ph * self.pw * self.c
    }

    /// Index in the padded input of interior pixel (y, x), channel 0.
    pub(crate) fn interior(&self, y: usize, x: usize) -> usize {
        let p = self.k / 2;
        ((y + p) * self.pw + x + p) * self.c
    }

    /// Where this layer's outputs land in `next`'s padded input.
    fn to_next<'a>(&self, next: &ConvLayer, buf: &'a mut [f32]) -> Dst<'a> {
        assert_eq!(next.c, self.o, "the next layer reads this one's channels");
        assert_eq!((next.h, next.w), (self.h, self.w), "the next layer's images are this one's");
        assert_eq!(buf.len(), next.padded_len());
        Dst { ptr: buf.as_mut_ptr(), len: buf.len(), base: next.interior(0, 0), row: next.pw * next.c, _buffer: std::marker::PhantomData }
    }

    /// Where this layer's outputs land in a dense [h][w][o] buffer starting at `at`.
    fn to_dense<'a>(&self, buf: &'a mut [f32], at: usize) -> Dst<'a> {
        assert!(buf.len() >= at + self.h * self.w * self.o);
        Dst { ptr: buf.as_mut_ptr(), len: buf.len(), base: at, row: self.w * self.o, _buffer: std::marker::PhantomData }
    }

    /// relu(conv(input) + bias) into `dst`: by F(4x4, 5x5) where the layer has that form
    /// (with `scratch`, from [`ConvLayer::scratch`]), else directly.
    ///
    /// # Safety
    /// AVX2 and FMA available ([`available`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run(&self, input: &[f32], dst: Dst, scratch: Option<&mut Scratch>) {
        assert_eq!(input.len(), self.padded_len());
        // The farthest write: the last pixel's last channel.
        assert!(dst.base + (self.h - 1) * dst.row + self.w * self.o <= dst.len, "the destination holds every pixel");
        if let (Some(winograd), Some(scratch)) = (&self.winograd, scratch) {
            // SAFETY: AVX2 and FMA (this function's contract); `dst` holds `dst.len` floats of
            // a slice borrowed mutably for its lifetime, which outlives this call.
            unsafe {
                let out = std::slice::from_raw_parts_mut(dst.ptr, dst.len);
                winograd.run(input, scratch, out, dst.base, dst.row);
            }
            return;
        }
        let kc = self.k * self.c;
        let row = self.pw * self.c;
        for g in 0..self.o / 16 {
            let weights = &self.packed[g * self.k * kc * 16..(g + 1) * self.k * kc * 16];
            let bias = &self.bias[g * 16..(g + 1) * 16];
            for y in 0..self.h {
                let mut x = 0;
                while x < self.w {
                    let n = (self.w - x).min(BLOCK);
                    // Pixel x's window starts at padded (y, x), channel 0; the kernel reads
                    // k rows of `row` floats from there, (n - 1) c + k c floats each: inside
                    // the padded input, whose rows are w + k - 1 pixels.
                    let src = input[(y * self.pw + x) * self.c..].as_ptr();
                    let out = dst.base + y * dst.row + x * self.o + g * 16;
                    debug_assert!(out + (n - 1) * self.o + 16 <= dst.len);
                    // SAFETY: AVX2 and FMA (this function's contract); `src` and `out` bound
                    // the kernel's reads and writes as the comments above say.
                    unsafe {
                        let out = dst.ptr.add(out);
                        match n {
                            6 => block::<6>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                            5 => block::<5>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                            4 => block::<4>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                            3 => block::<3>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                            2 => block::<2>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                            _ => block::<1>(src, weights.as_ptr(), bias.as_ptr(), out, (self.c, self.o, kc, row, self.k), self.relu),
                        }
                    }
                    x += n;
                }
            }
        }
    }
}

/// P output pixels x 16 outputs: bias + sum over (ky, kx, c) of input x weight, then the
/// ReLU where `relu`.
/// `src` is the first pixel's window origin in the padded input, `weights` the group's
/// [k][kc][16] packed weights, `out` the first pixel's first output; (c, o, kc, row, k):
/// channels in, pixel stride of the output, floats of a window row, floats of a padded row,
/// kernel size.
///
/// # Safety
/// AVX2 and FMA available; the reads and writes described above inside their buffers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn block<const P: usize>(
    src: *const f32,
    weights: *const f32,
    bias: *const f32,
    out: *mut f32,
    (c, o, kc, row, k): (usize, usize, usize, usize, usize),
    relu: bool,
) {
    // SAFETY: the caller's contract bounds every pointer below.
    unsafe {
        let (b0, b1) = (_mm256_loadu_ps(bias), _mm256_loadu_ps(bias.add(8)));
        let mut acc = [[b0, b1]; P];
        for ky in 0..k {
            let s = src.add(ky * row);
            let wk = weights.add(ky * kc * 16);
            for q in 0..kc {
                let w0 = _mm256_loadu_ps(wk.add(q * 16));
                let w1 = _mm256_loadu_ps(wk.add(q * 16 + 8));
                for (p, a) in acc.iter_mut().enumerate() {
                    let x = _mm256_broadcast_ss(&*s.add(p * c + q));
                    a[0] = _mm256_fmadd_ps(x, w0, a[0]);
                    a[1] = _mm256_fmadd_ps(x, w1, a[1]);
                }
            }
        }
        let zero = _mm256_setzero_ps();
        for (p, a) in acc.iter().enumerate() {
            let (a0, a1) = if relu { (_mm256_max_ps(a[0], zero), _mm256_max_ps(a[1], zero)) } else { (a[0], a[1]) };
            _mm256_storeu_ps(out.add(p * o), a0);
            _mm256_storeu_ps(out.add(p * o + 8), a1);
        }
    }
}

/// A SAME convolution of an NCHW f32 batch on the AVX2 kernels (F(4x4, 5x5) for 5x5
/// layers whose widths allow it, else direct): y [N, O, H, W] = x [N, C, H, W] (*) weight
/// [O, C, k, k] (+ bias) (then ReLU), what `crate::conv`'s forward computes, to float
/// rounding. f32 training runs its forward passes and input gradients on this. `None` where
/// AVX2/FMA is not available or the shape does not fit (the caller's kernel then serves).
pub(crate) fn conv_nchw(
    x: &[f32],
    (n, c, h, w): (usize, usize, usize, usize),
    weight: &[f32],
    o: usize,
    k: usize,
    bias: Option<&[f32]>,
    relu: bool,
) -> Option<Vec<f32>> {
    if !available() || !ConvLayer::supported((o, c, k), (h, w)) || x.len() != n * c * h * w || weight.len() != o * c * k * k {
        return None;
    }
    let zeros = vec![0f32; o];
    let layer = ConvLayer::new(weight, bias.unwrap_or(&zeros), (o, c, k), (h, w), relu);
    let hw = h * w;
    let mut out = vec![0f32; n * o * hw];
    out.par_chunks_mut(o * hw).zip(x.par_chunks(c * hw)).for_each_init(
        || (vec![0f32; layer.padded_len()], vec![0f32; hw * o], layer.scratch()),
        |(padded, dense, scratch), (y, xb)| {
            for ci in 0..c {
                for row in 0..h {
                    for (col, &v) in xb[(ci * h + row) * w..][..w].iter().enumerate() {
                        padded[layer.interior(row, col) + ci] = v;
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 and FMA are available (checked above); the buffers are the layer's sizes.
            unsafe {
                layer.run(padded, layer.to_dense(dense, 0), scratch.as_mut())
            };
            for (oc, yo) in y.chunks_exact_mut(hw).enumerate() {
                for (px, v) in yo.iter_mut().enumerate() {
                    *v = dense[px * o + oc];
                }
            }
        },
    );
    Some(out)
}

/// Floats before and after a dense layer result in its buffer: the LRN's window loads reach
/// two channels past the first and last pixel (masked, but read).
pub(crate) const GUARD: usize = 8;

/// Where pooled pixels go: the next layer's padded input, or the flattened features (HWC).
pub(crate) enum PoolSink<'a> {
    Next(&'a ConvLayer, &'a mut [f32]),
    Features(&'a mut [f32]),
}

/// LRN across each pixel's channels (radius 2, beta 0.75) of the dense activated result
/// `dense[GUARD..]` [h][w][o] of layer `l`, then a 2x2 max-pool, into `sink`.
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn lrn_pool(dense: &[f32], l: &ConvLayer, (radius, alpha, beta, bias): Lrn, sink: PoolSink) {
    assert!(radius == 2 && beta == 0.75, "the AVX2 LRN is DexNet's: radius 2, beta 0.75");
    let (h, w, o) = (l.h, l.w, l.o);
    assert!(dense.len() >= GUARD + h * w * o + GUARD);
    let (dst, base, row) = match sink {
        PoolSink::Next(next, buf) => {
            assert_eq!(next.c, o);
            assert_eq!((next.h, next.w), (h / 2, w / 2), "the next layer's images are the pooled ones");
            assert_eq!(buf.len(), next.padded_len());
            (buf, next.interior(0, 0), next.pw * o)
        }
        PoolSink::Features(buf) => {
            assert!(buf.len() >= (h / 2) * (w / 2) * o);
            (buf, 0, (w / 2) * o)
        }
    };
    assert!(h / 2 == 0 || base + (h / 2 - 1) * row + (w / 2) * o <= dst.len());
    let nt = o / 8;
    // SAFETY: AVX2 and FMA (this function's contract). Every load is of pixel (y, x)'s
    // channels -2 ..= o + 1 inside `dense`, which has GUARD floats on both sides (asserted);
    // every store is pooled pixel (y, x)'s o channels inside `dst` (asserted).
    unsafe {
        let src = dense.as_ptr().add(GUARD);
        let out = dst.as_mut_ptr();
        let (alpha, bias, one) = (_mm256_set1_ps(alpha), _mm256_set1_ps(bias), _mm256_set1_ps(1.0));
        let all = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
        // Lanes of the window loads that are this pixel's channels, for the first and last
        // vector of a pixel.
        let lo1 = _mm256_castsi256_ps(_mm256_setr_epi32(0, -1, -1, -1, -1, -1, -1, -1));
        let lo2 = _mm256_castsi256_ps(_mm256_setr_epi32(0, 0, -1, -1, -1, -1, -1, -1));
        let hi1 = _mm256_castsi256_ps(_mm256_setr_epi32(-1, -1, -1, -1, -1, -1, -1, 0));
        let hi2 = _mm256_castsi256_ps(_mm256_setr_epi32(-1, -1, -1, -1, -1, -1, 0, 0));
        let lrn = |px: usize, t: usize| -> __m256 {
            let at = src.add(px * o + 8 * t);
            let x = _mm256_loadu_ps(at);
            let (m1, m2) = if t == 0 { (lo1, lo2) } else { (all, all) };
            let (p1, p2) = if t + 1 == nt { (hi1, hi2) } else { (all, all) };
            let xm1 = _mm256_and_ps(_mm256_loadu_ps(at.sub(1)), m1);
            let xm2 = _mm256_and_ps(_mm256_loadu_ps(at.sub(2)), m2);
            let xp1 = _mm256_and_ps(_mm256_loadu_ps(at.add(1)), p1);
            let xp2 = _mm256_and_ps(_mm256_loadu_ps(at.add(2)), p2);
            let mut sum = _mm256_mul_ps(x, x);
            sum = _mm256_fmadd_ps(xm1, xm1, sum);
            sum = _mm256_fmadd_ps(xm2, xm2, sum);
            sum = _mm256_fmadd_ps(xp1, xp1, sum);
            sum = _mm256_fmadd_ps(xp2, xp2, sum);
            let s = _mm256_fmadd_ps(alpha, sum, bias);
            let r = _mm256_sqrt_ps(s);
            // x * s^-0.75 = x * 1 / (sqrt(s) * sqrt(sqrt(s))), as the f32 LRN computes it.
            _mm256_mul_ps(x, _mm256_div_ps(one, _mm256_mul_ps(r, _mm256_sqrt_ps(r))))
        };
        for y in 0..h / 2 {
            for x in 0..w / 2 {
                let (a, b) = ((2 * y) * w + 2 * x, (2 * y + 1) * w + 2 * x);
                for t in 0..nt {
                    let m = _mm256_max_ps(_mm256_max_ps(lrn(a, t), lrn(a + 1, t)), _mm256_max_ps(lrn(b, t), lrn(b + 1, t)));
                    _mm256_storeu_ps(out.add(base + y * row + x * o + 8 * t), m);
                }
            }
        }
    }
}

/// The four layers' buffers for one thread: each layer's padded input (borders stay zero)
/// and the dense results of the two layers an LRN follows.
pub(crate) struct Buffers {
    inputs: [Vec<f32>; 4],
    dense: Vec<f32>,
    /// Each layer's Winograd scratch, where it has that form.
    scratch: [Option<Scratch>; 4],
}

/// The four convolutions of the trunk, packed for the AVX2 kernel.
pub(crate) struct Avx2Convs {
    layers: [ConvLayer; 4],
    lrn: Lrn,
}

impl Avx2Convs {
    /// `None` where the CPU lacks AVX2/FMA, the LRN is not DexNet's or a layer's widths do not
    /// fit the kernel. `convs`: (weight [O, C, k, k], bias [O]) with their shapes, on the
    /// trunk's 32, 32, 16 and 16 pixel images.
    pub(crate) fn new(convs: &[ConvWeights; 4], lrn: Lrn) -> Option<Self> {
        if !available() || lrn.0 != 2 || lrn.2 != 0.75 {
            return None;
        }
        let sizes = [(32, 32), (32, 32), (16, 16), (16, 16)];
        if convs.iter().zip(sizes).any(|(l, hw)| !ConvLayer::supported(l.shape, hw)) || !ConvWeights::chain(convs) {
            return None;
        }
        let layers = std::array::from_fn(|i| ConvLayer::new(&convs[i].weight, &convs[i].bias, convs[i].shape, sizes[i], true));
        Some(Self { layers, lrn })
    }

    /// How each layer runs, for the benches and the planner's log.
    pub(crate) fn paths(&self) -> String {
        let names = ["conv1_1", "conv1_2", "conv2_1", "conv2_2"];
        let path = |l: &ConvLayer| {
            #[cfg(target_arch = "x86_64")]
            if l.winograd.is_some() {
                return "Winograd F(4x4, 5x5)".to_string();
            }
            format!("direct {}x{}", l.k, l.k)
        };
        let layers: Vec<String> = names.iter().zip(&self.layers).map(|(n, l)| format!("{n} {}", path(l))).collect();
        format!("{}; LRN and max-pool fused", layers.join(", "))
    }

    pub(crate) fn buffers(&self) -> Buffers {
        let dense = self.layers.iter().map(|l| l.h * l.w * l.o).max().unwrap_or(0);
        Buffers {
            inputs: std::array::from_fn(|i| vec![0f32; self.layers[i].padded_len()]),
            dense: vec![0f32; GUARD + dense + GUARD],
            scratch: std::array::from_fn(|i| self.layers[i].scratch()),
        }
    }

    /// Normalized crops (`v * scale + shift` of crops [N * 32 * 32] in meters) -> `flat`
    /// [N][8][8][f] (HWC), the images shared among the threads.
    pub(crate) fn flat_features(&self, crops: &[f32], normalize: (f32, f32), flat: &mut [f32]) {
        let f = self.layers[3].o;
        flat.par_chunks_mut(f * 64)
            .zip(crops.par_chunks(1024))
            .for_each_init(|| self.buffers(), |bufs, (out, crop)| self.image(crop, normalize, bufs, out));
    }

    /// One crop [32 * 32] (meters) normalized as `v * scale + shift` -> `out` [8][8][f] (HWC).
    fn image(&self, crop: &[f32], (scale, shift): (f32, f32), bufs: &mut Buffers, out: &mut [f32]) {
        let [l0, l1, l2, l3] = &self.layers;
        let Buffers { inputs: [i0, i1, i2, i3], dense, scratch: [s0, s1, s2, s3] } = bufs;
        for y in 0..32 {
            let dst = l0.interior(y, 0);
            for (d, &v) in i0[dst..dst + 32].iter_mut().zip(&crop[y * 32..(y + 1) * 32]) {
                *d = v * scale + shift;
            }
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `new` returned Some only where `available()`; every buffer is the size
        // `buffers` gave it for these layers.
        unsafe {
            l0.run(i0, l0.to_next(l1, i1), s0.as_mut());
            l1.run(i1, l1.to_dense(dense, GUARD), s1.as_mut());
            lrn_pool(dense, l1, self.lrn, PoolSink::Next(l2, i2));
            l2.run(i2, l2.to_next(l3, i3), s2.as_mut());
            l3.run(i3, l3.to_dense(dense, GUARD), s3.as_mut());
            lrn_pool(dense, l3, self.lrn, PoolSink::Features(out));
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (l0, l1, l2, l3, i1, i2, i3, dense, out, s0, s1, s2, s3);
            unreachable!("AVX2 kernels run on x86_64 only (`available()` is false elsewhere)")
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    fn data(len: usize, salt: usize) -> Vec<f32> {
        (0..len).map(|i| (((i * 7919 + salt * 104_729) % 2001) as f32 / 1000.0) - 1.0).collect()
    }

    /// The kernel against the convolution's definition, in f64, for every block width (rows
    /// of 1 to 13 pixels), several output groups, odd kernels and channel counts.
    #[test]
    fn convolution_matches_the_definition_for_every_block_width() {
        if !available() {
            eprintln!("AVX2/FMA not available on this CPU: the kernel is not tested here");
            return;
        }
        for &(o, c, k, h, w, winograd) in &[
            (16, 1, 7, 5, 13, false),
            (32, 3, 3, 4, 7, false),
            (16, 16, 5, 3, 11, false),
            (48, 2, 1, 2, 5, false),
            (16, 5, 3, 6, 1, false),
            (16, 16, 5, 8, 12, true),
            (32, 8, 5, 4, 28, true),
            (16, 64, 5, 12, 4, true),
        ] {
            let (weight, bias, x) = (data(o * c * k * k, 1), data(o, 2), data(c * h * w, 3));
            let layer = ConvLayer::new(&weight, &bias, (o, c, k), (h, w), true);
            let mut padded = vec![0f32; layer.padded_len()];
            for ci in 0..c {
                for y in 0..h {
                    for xx in 0..w {
                        padded[layer.interior(y, xx) + ci] = x[(ci * h + y) * w + xx];
                    }
                }
            }
            let mut dense = vec![0f32; h * w * o];
            let mut scratch = layer.scratch();
            assert_eq!(scratch.is_some(), winograd, "{o}x{c}x{k} on {h}x{w}: the Winograd form where it fits");
            // SAFETY: AVX2 and FMA are available (checked above).
            unsafe { layer.run(&padded, layer.to_dense(&mut dense, 0), scratch.as_mut()) };
            let p = (k / 2) as i64;
            for y in 0..h {
                for xx in 0..w {
                    for oc in 0..o {
                        let mut want = bias[oc] as f64;
                        let mut magnitude = (bias[oc] as f64).abs();
                        for ci in 0..c {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let (sy, sx) = (y as i64 + ky as i64 - p, xx as i64 + kx as i64 - p);
                                    if (0..h as i64).contains(&sy) && (0..w as i64).contains(&sx) {
                                        let product = weight[((oc * c + ci) * k + ky) * k + kx] as f64
                                            * x[(ci * h + sy as usize) * w + sx as usize] as f64;
                                        want += product;
                                        magnitude += product.abs();
                                    }
                                }
                            }
                        }
                        let got = dense[(y * w + xx) * o + oc] as f64;
                        // Against the sum of the products' magnitudes: f32 rounding in another
                        // order, and for Winograd also its transforms' coefficients (up to 21
                        // and down to 1/360) rounded to f32.
                        let tol = if winograd { 2e-6 } else { 2e-7 } * magnitude + 1e-6;
                        assert!(
                            (got - want.max(0.0)).abs() <= tol,
                            "{o}x{c}x{k} on {h}x{w}, ({y}, {xx}, {oc}): {got} against {want} (products' magnitude {magnitude})"
                        );
                    }
                }
            }
        }
    }

    /// LRN and the 2x2 max-pool against the formula, with an alpha large enough that a wrong
    /// neighbour would show (DexNet's 2e-5 barely moves the values), for one, two and four
    /// vectors of channels a pixel.
    #[test]
    fn lrn_and_pool_match_the_formula_across_channel_vectors() {
        if !available() {
            eprintln!("AVX2/FMA not available on this CPU: the LRN is not tested here");
            return;
        }
        let (h, w, c, k) = (6, 10, 16, 3);
        let lrn: Lrn = (2, 0.1, 0.75, 1.0);
        for o in [16, 32, 64] {
            let layer = ConvLayer::new(&vec![0.0; o * c * k * k], &vec![0.0; o], (o, c, k), (h, w), true);
            let values: Vec<f32> = data(h * w * o, o).iter().map(|v| (v * 2.0).max(0.0)).collect();
            let mut dense = vec![f32::NAN; GUARD + h * w * o + GUARD];
            dense[GUARD..GUARD + h * w * o].copy_from_slice(&values);
            let mut want = vec![0f32; h * w * o];
            for px in 0..h * w {
                let v = &values[px * o..(px + 1) * o];
                for ch in 0..o {
                    let s: f32 = (ch.saturating_sub(2)..=(ch + 2).min(o - 1)).map(|j| v[j] * v[j]).sum();
                    want[px * o + ch] = v[ch] / (1.0 + 0.1 * s).powf(0.75);
                }
            }
            let mut got = vec![0f32; h / 2 * w / 2 * o];
            // SAFETY: AVX2 and FMA are available (checked above).
            unsafe { lrn_pool(&dense, &layer, lrn, PoolSink::Features(&mut got)) };
            for y in 0..h / 2 {
                for x in 0..w / 2 {
                    for ch in 0..o {
                        let at = |dy: usize, dx: usize| want[((2 * y + dy) * w + 2 * x + dx) * o + ch];
                        let e = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                        let g = got[(y * w / 2 + x) * o + ch];
                        assert!((g - e).abs() <= 1e-5 * e.abs().max(1.0), "o = {o}, pooled ({y}, {x}, {ch}): {g} against {e}");
                    }
                }
            }
        }
    }
}
