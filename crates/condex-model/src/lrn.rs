//! Local response normalization across channels, TensorFlow's formula (candle has no LRN):
//! `out = x / (bias + alpha * sum_{c' in [c - r, c + r]} x[c']^2)^beta`, NCHW.
//!
//! A fused CPU kernel (candle CustomOp) with its own backward pass, one image per task. Built
//! from candle ops the same layer took about ten passes over the tensor (square, pad, four
//! strided adds, affine, two square roots, the division), each allocating its result; here
//! forward and backward each read the input once per window and write their result once.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

#[derive(Clone, Copy)]
struct Lrn {
    radius: usize,
    alpha: f32,
    beta: f32,
    bias: f32,
}

impl Lrn {
    /// `s^-beta`, with DexNet's beta = 0.75 as two square roots (vectorized, unlike powf).
    #[inline(always)]
    fn inv_pow(&self, s: f32) -> f32 {
        if self.beta == 0.75 {
            let r = s.sqrt();
            1.0 / (r * r.sqrt())
        } else {
            s.powf(-self.beta)
        }
    }

    /// s [C, HW] := bias + alpha * (sum of x^2 over each channel's window), one image.
    fn window_sums(&self, x: &[f32], c: usize, hw: usize, s: &mut [f32]) {
        s.fill(0.0);
        for ch in 0..c {
            let lo = ch.saturating_sub(self.radius);
            let hi = (ch + self.radius).min(c - 1);
            let dst = &mut s[ch * hw..(ch + 1) * hw];
            for src_ch in lo..=hi {
                for (d, v) in dst.iter_mut().zip(&x[src_ch * hw..(src_ch + 1) * hw]) {
                    *d += v * v;
                }
            }
            for d in dst.iter_mut() {
                *d = self.bias + self.alpha * *d;
            }
        }
    }
}

fn contiguous<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: the input must be contiguous"),
    }
}

impl CustomOp1 for Lrn {
    fn name(&self) -> &'static str {
        "condex-lrn"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = layout.shape().dims4()?;
        let x = contiguous(storage, layout, self.name())?;
        let (hw, image) = (h * w, c * h * w);
        let mut out = vec![0f32; n * image];
        if image > 0 {
            out.par_chunks_mut(image).enumerate().for_each_init(
                || vec![0f32; image],
                |s, (b, y)| {
                    let xb = &x[b * image..(b + 1) * image];
                    self.window_sums(xb, c, hw, s);
                    for ((o, v), s) in y.iter_mut().zip(xb).zip(s.iter()) {
                        *o = v * self.inv_pow(*s);
                    }
                },
            );
        }
        Ok((CpuStorage::F32(out), Shape::from((n, c, h, w))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(x.contiguous()?.apply_op2_no_bwd(&grad.contiguous()?, &LrnGrad(*self))?))
    }
}

/// x, grad of the output -> grad of x:
/// `dx_j = g_j s_j^-beta - 2 alpha beta x_j sum_{c: j in window(c)} g_c x_c s_c^(-beta-1)`.
struct LrnGrad(Lrn);

impl CustomOp2 for LrnGrad {
    fn name(&self) -> &'static str {
        "condex-lrn-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let lrn = self.0;
        let (n, c, h, w) = l1.shape().dims4()?;
        let x = contiguous(s1, l1, self.name())?;
        let g = contiguous(s2, l2, self.name())?;
        let (hw, image) = (h * w, c * h * w);
        let mut out = vec![0f32; n * image];
        let k = 2.0 * lrn.alpha * lrn.beta;
        if image > 0 {
            out.par_chunks_mut(image).enumerate().for_each_init(
                || (vec![0f32; image], vec![0f32; image]),
                |(s, t), (b, dx)| {
                    let (xb, gb) = (&x[b * image..(b + 1) * image], &g[b * image..(b + 1) * image]);
                    lrn.window_sums(xb, c, hw, s);
                    // t_c = g_c x_c s_c^(-beta-1); dx_j starts as g_j s_j^-beta.
                    for i in 0..image {
                        let p = lrn.inv_pow(s[i]);
                        t[i] = gb[i] * xb[i] * p / s[i];
                        dx[i] = gb[i] * p;
                    }
                    for ch in 0..c {
                        let lo = ch.saturating_sub(lrn.radius);
                        let hi = (ch + lrn.radius).min(c - 1);
                        let (xs, d) = (&xb[ch * hw..(ch + 1) * hw], &mut dx[ch * hw..(ch + 1) * hw]);
                        for src in lo..=hi {
                            for ((d, xv), tv) in d.iter_mut().zip(xs).zip(&t[src * hw..(src + 1) * hw]) {
                                *d -= k * xv * tv;
                            }
                        }
                    }
                },
            );
        }
        Ok((CpuStorage::F32(out), Shape::from((n, c, h, w))))
    }
}

/// LRN over dimension 1 (channels) of an NCHW tensor.
pub fn lrn(x: &Tensor, radius: usize, alpha: f64, beta: f64, bias: f64) -> Result<Tensor> {
    if !x.device().is_cpu() {
        // The fused kernel is CPU code; on a GPU the layer from candle's ops.
        return lrn_from_ops(x, radius, alpha, beta, bias);
    }
    x.contiguous()?.apply_op1(Lrn { radius, alpha: alpha as f32, beta: beta as f32, bias: bias as f32 })
}

/// [`lrn`] from candle's ops (square, zero padding over the channels, the window's shifted
/// sums, `powf`, the division; the gradient by candle's autograd), on any device: what the
/// trunk runs on a GPU (`--features cuda`), and the reference the fused kernel's forward
/// pass and gradient are tested against.
pub fn lrn_from_ops(x: &Tensor, radius: usize, alpha: f64, beta: f64, bias: f64) -> Result<Tensor> {
    let channels = x.dim(1)?;
    let padded = x.sqr()?.pad_with_zeros(1, radius, radius)?;
    let mut sum = padded.narrow(1, 0, channels)?;
    for k in 1..=2 * radius {
        sum = (sum + padded.narrow(1, k, channels)?)?;
    }
    x / sum.affine(alpha, bias)?.powf(beta)?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn data(len: usize) -> Vec<f32> {
        (0..len).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.3).collect()
    }

    #[test]
    fn matches_the_formula_element_by_element() {
        let (n, c, h, w) = (2, 7, 3, 2);
        let data = data(n * c * h * w);
        let x = Tensor::from_slice(&data, (n, c, h, w), &Device::Cpu).unwrap();
        let (r, alpha, beta, bias) = (2usize, 2e-5 * 1e4, 0.75, 1.0); // a large alpha shows the effect
        let out: Vec<f32> = lrn(&x, r, alpha, beta, bias).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let at = |b: usize, ch: usize, y: usize, xx: usize| data[((b * c + ch) * h + y) * w + xx] as f64;
        for b in 0..n {
            for ch in 0..c {
                for y in 0..h {
                    for xx in 0..w {
                        let lo = ch.saturating_sub(r);
                        let hi = (ch + r).min(c - 1);
                        let s: f64 = (lo..=hi).map(|k| at(b, k, y, xx).powi(2)).sum();
                        let expected = at(b, ch, y, xx) / (bias + alpha * s).powf(beta);
                        let got = out[((b * c + ch) * h + y) * w + xx] as f64;
                        assert!((got - expected).abs() < 1e-5 * (1.0 + expected.abs()), "{got} vs {expected}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_fused_gradient_matches_autograd_through_candle_ops() {
        for (n, c, h, w, beta) in [(2, 7, 3, 2, 0.75), (1, 3, 4, 4, 0.5), (3, 16, 2, 3, 0.75)] {
            let x = Var::from_vec(data(n * c * h * w), (n, c, h, w), &Device::Cpu).unwrap();
            let weights =
                Tensor::from_vec(data(n * c * h * w).iter().map(|v| v * 0.7 + 0.1).collect::<Vec<f32>>(), (n, c, h, w), &Device::Cpu)
                    .unwrap();
            let (r, alpha, bias) = (2usize, 0.2, 1.0);
            let ours = lrn(&x, r, alpha, beta, bias).unwrap();
            let theirs = lrn_from_ops(&x, r, alpha, beta, bias).unwrap();
            let d = (&ours - &theirs).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(d < 1e-5, "forward differs by {d}");
            let g1 = (&ours * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (&theirs * &weights).unwrap().sum_all().unwrap().backward().unwrap();
            let (a, b) = (g1.get(x.as_tensor()).unwrap(), g2.get(x.as_tensor()).unwrap());
            let d = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(d < 1e-4, "gradient differs by {d} (c={c}, beta={beta})");
        }
    }
}
