//! The GQ-CNN's convolutions: SAME-padded, stride 1, followed by ReLU, as fused CPU kernels
//! (candle CustomOps). Each builds im2col columns for a band of output rows of one image at a
//! time into a reused buffer and calls a GEMM on it.
//!
//! Why: candle 0.11's CPU conv2d backward goes through conv_transpose2d, about 10x its
//! forward. A first im2col-op version fixed that, but it materialized the whole batch's
//! columns (786 MB per step for the light network's conv1_2 at 480 crops). That is above
//! glibc's mmap threshold, so every step mapped fresh pages, and 35% of the time went into the
//! kernel zeroing them. These kernels never hold more than one band's columns per thread, in
//! the transposed layout (one row per kernel offset: long copies, not k-float ones), and add
//! the bias and apply the ReLU while the band is in cache. The input gradient is the forward
//! kernel on the gradient with the flipped kernel; the weight gradient reuses the columns'
//! layout band by band. The backward recomputes columns rather than storing them. Columns
//! are copied from a zero-padded copy of each image, so every column row is whole W-float
//! copies of a width fixed at compile time (32, 16 or 8 for this network): clipped copies of
//! runtime lengths had made im2col, memmove and memset a fifth of a training step.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: the input must be contiguous"),
    }
}

/// Column floats per band of the forward pass (256 KB, within L2 with room to spare).
const FORWARD_BAND_FLOATS: usize = 64 * 1024;

#[derive(Clone, Copy)]
struct Geometry {
    c: usize,
    h: usize,
    w: usize,
    k: usize,
}

impl Geometry {
    fn row(&self) -> usize {
        self.c * self.k * self.k
    }
    fn hw(&self) -> usize {
        self.h * self.w
    }

    /// Rows and columns of an image padded by k / 2 on every side.
    fn padded_hw(&self) -> (usize, usize) {
        (self.h + 2 * (self.k / 2), self.w + 2 * (self.k / 2))
    }

    /// The image zero-padded by k / 2 on every side, into `padded` [C, H + 2p, W + 2p]: every
    /// column row is then whole W-float copies, with no bounds to clip and nothing to zero.
    /// A buffer of this geometry's size is reused as it is: only its interior is ever written,
    /// so its border is still zero (each buffer serves one convolution call).
    fn pad(&self, src: &[f32], padded: &mut Vec<f32>) {
        let Geometry { c, h, w, k } = *self;
        let (p, (ph, pw)) = (k / 2, self.padded_hw());
        if padded.len() != c * ph * pw {
            padded.clear();
            padded.resize(c * ph * pw, 0.0);
        }
        for ci in 0..c {
            for y in 0..h {
                let dst = (ci * ph + y + p) * pw + p;
                padded[dst..dst + w].copy_from_slice(&src[(ci * h + y) * w..(ci * h + y + 1) * w]);
            }
        }
    }

    /// Output rows `y0..y0 + rows` of one image, from its padded copy ([`Geometry::pad`]) ->
    /// transposed columns [C * k * k, rows * W]: each row is the image shifted by one kernel
    /// offset (the forward pass's layout).
    fn im2col_t_rows(&self, padded: &[f32], y0: usize, rows: usize, cols: &mut [f32]) {
        match self.w {
            // The network's widths: fixed-size copies compile to a few vector moves, where a
            // copy of a runtime length is a call to memmove for 32 floats.
            32 => self.im2col_t_rows_w::<32>(padded, y0, rows, cols),
            16 => self.im2col_t_rows_w::<16>(padded, y0, rows, cols),
            8 => self.im2col_t_rows_w::<8>(padded, y0, rows, cols),
            _ => self.im2col_t_rows_w::<0>(padded, y0, rows, cols),
        }
    }

    /// [`Geometry::im2col_t_rows`] for images W floats wide (W = self.w), or of any width
    /// when W is 0.
    fn im2col_t_rows_w<const W: usize>(&self, padded: &[f32], y0: usize, rows: usize, cols: &mut [f32]) {
        let Geometry { c, w, k, .. } = *self;
        let (ph, pw) = self.padded_hw();
        let span = rows * w;
        for ci in 0..c {
            for ky in 0..k {
                for kx in 0..k {
                    let dst = &mut cols[((ci * k + ky) * k + kx) * span..((ci * k + ky) * k + kx + 1) * span];
                    for (r, d) in dst.chunks_exact_mut(w).enumerate() {
                        let src = &padded[(ci * ph + y0 + r + ky) * pw + kx..][..w];
                        if W == 0 {
                            d.copy_from_slice(src);
                        } else {
                            let d: &mut [f32; W] = d.try_into().expect("rows of W floats");
                            *d = *<&[f32; W]>::try_from(src).expect("rows of W floats");
                        }
                    }
                }
            }
        }
    }
}

/// dst (m x n) := [dst +] a (m x k) * b (k x n); strides in elements (row, column).
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    (d_rs, d_cs): (usize, usize),
    accumulate: bool,
    a: &[f32],
    (a_rs, a_cs): (usize, usize),
    b: &[f32],
    (b_rs, b_cs): (usize, usize),
) {
    assert!(m > 0 && n > 0 && k > 0);
    assert!((m - 1) * d_rs + (n - 1) * d_cs < dst.len());
    assert!((m - 1) * a_rs + (k - 1) * a_cs < a.len());
    assert!((k - 1) * b_rs + (n - 1) * b_cs < b.len());
    // SAFETY: the asserts above keep every index gemm touches inside the three slices.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            d_cs as isize,
            d_rs as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

/// The forward pass over a batch: y [N, O, H, W] = x (*) weight [O, C, k, k] (+ bias [O])
/// (then ReLU). Columns are built for a band of output rows at a time: a whole image's
/// (1.6 MB for conv1_2) spills out of L2, a band's stays in it. y [O, band] = W [O, row] *
/// cols [row, band]; the bias starts each band and the ReLU runs on it while it is in cache.
fn conv_forward(
    x: &[f32],
    (n, c, h, w): (usize, usize, usize, usize),
    wt: &[f32],
    o: usize,
    k: usize,
    bias: Option<&[f32]>,
    relu: bool,
) -> Vec<f32> {
    let g = Geometry { c, h, w, k };
    let (hw, row) = (g.hw(), g.row());
    let mut out = vec![0f32; n * o * hw];
    if out.is_empty() {
        return out;
    }
    let band = (FORWARD_BAND_FLOATS / (w * row)).clamp(1, h);
    out.par_chunks_mut(o * hw).enumerate().for_each_init(
        || (vec![0f32; band * w * row], Vec::new()),
        |(cols, padded), (b, y)| {
            g.pad(&x[b * c * hw..(b + 1) * c * hw], padded);
            let mut y0 = 0;
            while y0 < h {
                let rows = band.min(h - y0);
                let span = rows * w;
                let cols = &mut cols[..row * span];
                g.im2col_t_rows(padded, y0, rows, cols);
                if let Some(bias) = bias {
                    for (oc, &bv) in bias.iter().enumerate() {
                        y[oc * hw + y0 * w..oc * hw + y0 * w + span].fill(bv);
                    }
                }
                matmul((o, span, row), &mut y[y0 * w..], (hw, 1), bias.is_some(), wt, (row, 1), cols, (span, 1));
                if relu {
                    for oc in 0..o {
                        for v in &mut y[oc * hw + y0 * w..oc * hw + y0 * w + span] {
                            *v = v.max(0.0);
                        }
                    }
                }
                y0 += rows;
            }
        },
    );
    out
}

/// The kernels a convolution of the f32 trunk (training, and the reference trunk's scores)
/// runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ConvKernels {
    /// im2col and gemm, f32, on any CPU: the reference.
    #[default]
    Reference,
    /// f32, the forward pass and the input gradient on the AVX2 kernels where the CPU has
    /// them and the widths fit (`crate::avx2_trunk::conv_nchw`), the rest the reference's.
    Avx2,
    /// Mixed precision on AMX tiles where the CPU has them (see [`ConvRelu`]).
    AmxBf16,
    /// candle's own `conv2d` and autograd ([`conv2d_same_relu_from_ops`]), with the LRN from
    /// candle's ops: what every layer runs on a GPU, whatever is set; on the CPU, the check
    /// of that path against the fused kernels.
    CandleOps,
}

impl ConvKernels {
    pub fn name(self) -> &'static str {
        match self {
            ConvKernels::Reference => "f32 im2col + gemm",
            ConvKernels::Avx2 => "f32, forward and input gradients on the AVX2 kernels (F(4x4, 5x5) for 5x5), weight gradients on gemm",
            ConvKernels::AmxBf16 => "mixed precision, bf16 AMX tiles",
            ConvKernels::CandleOps => "f32, candle's conv2d and autograd, LRN from candle ops",
        }
    }

    /// Whether this CPU has the instructions.
    pub fn available(self) -> bool {
        match self {
            ConvKernels::Reference => true,
            ConvKernels::Avx2 => crate::avx2_trunk::available(),
            ConvKernels::AmxBf16 => crate::amx::available(),
            ConvKernels::CandleOps => true,
        }
    }

    /// The forward kernel (and the input gradient's): `None` where it does not take.
    #[allow(clippy::too_many_arguments)]
    fn forward(
        self,
        x: &[f32],
        dims: (usize, usize, usize, usize),
        weight: &[f32],
        o: usize,
        k: usize,
        bias: Option<&[f32]>,
        relu: bool,
    ) -> Vec<f32> {
        let fast = match self {
            ConvKernels::Reference | ConvKernels::CandleOps => None,
            ConvKernels::Avx2 => crate::avx2_trunk::conv_nchw(x, dims, weight, o, k, bias, relu),
            ConvKernels::AmxBf16 => crate::amx_trunk::conv_nchw(x, dims, weight, o, k, bias, relu),
        };
        fast.unwrap_or_else(|| conv_forward(x, dims, weight, o, k, bias, relu))
    }
}

/// relu(x [N, C, H, W] (*) weight [O, C, k, k] + bias [O]) -> [N, O, H, W], fused. With
/// `ConvKernels::AmxBf16`, the forward pass and the input gradient run on AMX tiles where the CPU has them
/// (`crate::amx_trunk::conv_nchw`), and the weight gradient too where its shape fits
/// (`conv_grad_weight_nchw`: conv1_2); the rest stays f32. With `ConvKernels::Avx2` the
/// forward pass and the input gradient run on the AVX2 kernels where the widths fit
/// (F(4x4, 5x5) for conv1_2). Elsewhere im2col and gemm.
struct ConvRelu {
    k: usize,
    kernels: ConvKernels,
}

impl CustomOp3 for ConvRelu {
    fn name(&self) -> &'static str {
        "condex-conv2d-same-relu"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = l1.shape().dims4()?;
        let o = l2.shape().dims4()?.0;
        let x = contiguous_f32(s1, l1, self.name())?;
        let wt = contiguous_f32(s2, l2, self.name())?;
        let bias = contiguous_f32(s3, l3, self.name())?;
        let out = self.kernels.forward(x, dims, wt, o, self.k, Some(bias), true);
        Ok((CpuStorage::F32(out), Shape::from((dims.0, o, dims.2, dims.3))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Through the ReLU: the gradient flows where the output is positive.
        let grad = (grad * res.gt(0f32)?.to_dtype(DType::F32)?)?.contiguous()?;
        let dx = grad.apply_op2_no_bwd(&weight.contiguous()?, &ConvGradInput { k: self.k, kernels: self.kernels })?;
        let bf16 = self.kernels == ConvKernels::AmxBf16;
        let dw = x.contiguous()?.apply_op2_no_bwd(&grad, &ConvGradWeight { k: self.k, bf16 })?;
        let db = grad.sum(3)?.sum(2)?.sum(0)?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

/// grad [N, O, H, W], weight [O, C, k, k] -> dx [N, C, H, W]. For a SAME, stride-1
/// convolution with odd k this is itself a SAME convolution of the gradient, with the kernel
/// transposed (O <-> C) and flipped in both axes, so it runs on the forward kernel.
struct ConvGradInput {
    k: usize,
    kernels: ConvKernels,
}

impl CustomOp2 for ConvGradInput {
    fn name(&self) -> &'static str {
        "condex-conv2d-same-grad-input"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, o, h, w) = l1.shape().dims4()?;
        let c = l2.shape().dims4()?.1;
        let k = self.k;
        let grad = contiguous_f32(s1, l1, self.name())?;
        let wt = contiguous_f32(s2, l2, self.name())?;
        // flipped [C, O, k, k][ci, oc, ky, kx] = weight [O, C, k, k][oc, ci, k-1-ky, k-1-kx]
        let mut flipped = vec![0f32; wt.len()];
        for oc in 0..o {
            for ci in 0..c {
                for ky in 0..k {
                    for kx in 0..k {
                        flipped[((ci * o + oc) * k + ky) * k + kx] = wt[((oc * c + ci) * k + (k - 1 - ky)) * k + (k - 1 - kx)];
                    }
                }
            }
        }
        let out = self.kernels.forward(grad, (n, o, h, w), &flipped, c, k, None, false);
        Ok((CpuStorage::F32(out), Shape::from((n, c, h, w))))
    }
}

/// Column floats per band of the weight gradient (1 MB): long enough GEMMs, within L2.
const GRAD_WEIGHT_BAND_FLOATS: usize = 256 * 1024;

/// x [N, C, H, W], grad [N, O, H, W] -> dW [O, C, k, k], band by band: dW [O, row] +=
/// grad_band [O, band] * cols_band^T, with the transposed columns of the forward pass.
struct ConvGradWeight {
    k: usize,
    /// On AMX tiles where the shape fits (`crate::amx_trunk::conv_grad_weight_nchw`).
    bf16: bool,
}

impl CustomOp2 for ConvGradWeight {
    fn name(&self) -> &'static str {
        "condex-conv2d-same-grad-weight"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l1.shape().dims4()?;
        let o = l2.shape().dims4()?.1;
        let x = contiguous_f32(s1, l1, self.name())?;
        let grad = contiguous_f32(s2, l2, self.name())?;
        if self.bf16
            && let Some(dw) = crate::amx_trunk::conv_grad_weight_nchw(x, (n, c, h, w), grad, o, self.k)
        {
            return Ok((CpuStorage::F32(dw), Shape::from((o, c, self.k, self.k))));
        }
        let g = Geometry { c, h, w, k: self.k };
        let (hw, row) = (g.hw(), g.row());
        let band = (GRAD_WEIGHT_BAND_FLOATS / (w * row)).clamp(1, h);
        let threads = rayon::current_num_threads().max(1);
        let per = n.div_ceil(threads);
        let partials: Vec<Vec<f32>> = (0..threads)
            .into_par_iter()
            .map(|t| {
                let mut dw = vec![0f32; o * row];
                let mut cols = vec![0f32; band * w * row];
                let mut padded = Vec::new();
                for b in t * per..((t + 1) * per).min(n) {
                    g.pad(&x[b * c * hw..(b + 1) * c * hw], &mut padded);
                    let gb = &grad[b * o * hw..(b + 1) * o * hw];
                    let mut y0 = 0;
                    while y0 < h {
                        let rows = band.min(h - y0);
                        let span = rows * w;
                        let cols = &mut cols[..row * span];
                        g.im2col_t_rows(&padded, y0, rows, cols);
                        // dW [O, row] += grad [O, span] (row stride HW) * cols^T [span, row]
                        matmul((o, row, span), &mut dw, (row, 1), true, &gb[y0 * w..], (hw, 1), cols, (1, span));
                        y0 += rows;
                    }
                }
                dw
            })
            .collect();
        let mut dw = vec![0f32; o * row];
        for p in partials {
            for (a, b) in dw.iter_mut().zip(p) {
                *a += b;
            }
        }
        Ok((CpuStorage::F32(dw), Shape::from((o, c, self.k, self.k))))
    }
}

/// A SAME-padded, stride-1 convolution followed by a ReLU: x [N, C, H, W], weight
/// [O, C, k, k] (odd k), bias [O] -> relu(conv + bias) [N, O, H, W], on `kernels` (see
/// [`ConvRelu`]).
pub fn conv2d_same_relu(x: &Tensor, weight: &Tensor, bias: &Tensor, kernels: ConvKernels) -> Result<Tensor> {
    let (_, c, _, _) = x.dims4()?;
    let (o, wc, k, k2) = weight.dims4()?;
    if wc != c || k != k2 || k % 2 == 0 || bias.dims() != [o] {
        candle_core::bail!("conv2d_same_relu: input has {c} channels, kernel is {:?}, bias {:?}", weight.dims(), bias.dims());
    }
    if kernels == ConvKernels::CandleOps || !x.device().is_cpu() {
        // The fused kernels are CPU code; on a GPU candle's own convolution and autograd.
        return conv2d_same_relu_from_ops(x, weight, bias);
    }
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, ConvRelu { k, kernels })
}

/// [`conv2d_same_relu`] from candle's ops (`conv2d`, a broadcast add, `relu`; their
/// gradients by candle's autograd), on any device: what the trunk runs on a GPU
/// (`--features cuda`). Checked against the fused kernels on the CPU.
pub fn conv2d_same_relu_from_ops(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let k = weight.dim(2)?;
    x.conv2d(weight, k / 2, 1, 1, 1)?.broadcast_add(&bias.reshape((1, (), 1, 1))?)?.relu()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn data(len: usize, salt: usize) -> Vec<f32> {
        (0..len).map(|i| (((i * 7919 + salt * 104729) % 1000) as f32 / 500.0) - 1.0).collect()
    }

    #[test]
    fn matches_candles_conv2d_and_its_gradients() {
        let dev = Device::Cpu;
        // The last case has several forward bands per image, the final one short (32 rows in 5s).
        // (1, 2, 40, 3, 6): many output channels on a small image of a width with no
        // fixed-width copy (6).
        // With `Avx2`, the last three run on the AVX2 kernels where the CPU has them: conv1_1's shape
        // (its input gradient, one channel, on gemm), conv1_2's (F(4x4, 5x5) both ways) and
        // a 3x3 one direct both ways.
        for (n, c, o, k, hw) in [
            (2, 1, 3, 7, 8),
            (3, 3, 4, 5, 6),
            (5, 4, 2, 3, 5),
            (2, 16, 8, 5, 32),
            (1, 2, 40, 3, 6),
            (2, 1, 16, 7, 16),
            (2, 16, 16, 5, 32),
            (3, 16, 32, 3, 8),
        ] {
            for kernels in [ConvKernels::Reference, ConvKernels::Avx2] {
                let x = Var::from_vec(data(n * c * hw * hw, 1), (n, c, hw, hw), &dev).unwrap();
                let wt = Var::from_vec(data(o * c * k * k, 2), (o, c, k, k), &dev).unwrap();
                let b = Var::from_vec(data(o, 3), o, &dev).unwrap();
                let ours = conv2d_same_relu(&x, &wt, &b, kernels).unwrap();
                let theirs = conv2d_same_relu_from_ops(&x, &wt, &b).unwrap();
                let diff = (&ours - &theirs).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4, "{kernels:?}: forward differs by {diff}");
                let g1 = ours.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                let g2 = theirs.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                for (name, v) in [("x", x.as_tensor()), ("weight", wt.as_tensor()), ("bias", b.as_tensor())] {
                    let (a, bb) = (g1.get(v).unwrap(), g2.get(v).unwrap());
                    let d = (a - bb).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                    let scale = bb.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0);
                    assert!(d / scale < 1e-4, "{kernels:?}: {name} gradient differs by {d} (scale {scale}) for c={c} o={o} k={k}");
                }
            }
        }
    }

    /// Mixed precision: the forward pass and input gradient on AMX tiles, to bf16's precision
    /// (8 significant bits in, f32 sums), for the network's shapes (the tiles take 16, 32 or
    /// 64k output channels on rows of 16k pixels; conv1_1's input gradient, 1 channel, stays
    /// f32).
    #[test]
    fn bf16_tiles_match_the_f32_kernels_to_bf16_precision() {
        if !crate::amx::available() {
            eprintln!("AMX not available on this machine: the bf16 convolution is not tested here");
            return;
        }
        let dev = Device::Cpu;
        for (n, c, o, k, hw) in [(3, 1, 16, 7, 32), (2, 16, 16, 5, 32), (2, 32, 32, 3, 16), (2, 64, 64, 3, 16), (3, 64, 64, 5, 32)] {
            let x = Var::from_vec(data(n * c * hw * hw, 1), (n, c, hw, hw), &dev).unwrap();
            let wt = Var::from_vec(data(o * c * k * k, 2).iter().map(|v| v * 0.1).collect(), (o, c, k, k), &dev).unwrap();
            let b = Var::from_vec(data(o, 3), o, &dev).unwrap();
            let exact = conv2d_same_relu(&x, &wt, &b, ConvKernels::Reference).unwrap();
            let mixed = conv2d_same_relu(&x, &wt, &b, ConvKernels::AmxBf16).unwrap();
            let rel = |a: &Tensor, e: &Tensor| {
                let d = (a - e).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                d / e.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1e-6)
            };
            let r = rel(&mixed, &exact);
            assert!(r < 1e-2 && r > 0.0, "forward: relative difference {r} for c={c} o={o} k={k} (0 would mean f32 ran)");
            let g1 = exact.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = mixed.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("x", x.as_tensor()), ("weight", wt.as_tensor()), ("bias", b.as_tensor())] {
                let r = rel(g2.get(v).unwrap(), g1.get(v).unwrap());
                assert!(r < 2e-2, "{name} gradient: relative difference {r} for c={c} o={o} k={k}");
                // Where the tiles take the weight gradient (channels in sixteens, rows of 32
                // pixels), it must not be the f32 kernel's.
                if name == "weight" && c % 16 == 0 && hw % 32 == 0 {
                    assert!(r > 0.0, "the weight gradient for c={c} o={o} k={k} came from the f32 kernel");
                }
            }
        }
    }
}
