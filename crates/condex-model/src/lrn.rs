//! Local response normalization across channels, TensorFlow's formula (candle has no LRN):
//! `out = x / (bias + alpha * sum_{c' in [c - r, c + r]} x[c']^2)^beta`, NCHW.

use candle_core::{Result, Tensor};

/// LRN over dimension 1 (channels) of an NCHW tensor.
pub fn lrn(x: &Tensor, radius: usize, alpha: f64, beta: f64, bias: f64) -> Result<Tensor> {
    let channels = x.dim(1)?;
    let padded = x.sqr()?.pad_with_zeros(1, radius, radius)?;
    let mut sum = padded.narrow(1, 0, channels)?;
    for k in 1..=2 * radius {
        sum = (sum + padded.narrow(1, k, channels)?)?;
    }
    let s = sum.affine(alpha, bias)?;
    // DexNet's beta = 0.75: s^0.75 = sqrt(s) * sqrt(sqrt(s)), vectorized square roots in
    // place of an element-by-element powf (a fifth of the network's inference time).
    let denominator = if beta == 0.75 {
        let r = s.sqrt()?;
        (&r * r.sqrt()?)?
    } else {
        s.powf(beta)?
    };
    x / denominator
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_formula_element_by_element() {
        let (n, c, h, w) = (2, 7, 3, 2);
        let data: Vec<f32> = (0..n * c * h * w).map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.3).collect();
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
}
