//! Metric depth images.

use serde::{Deserialize, Serialize};

/// A metric depth image, row-major, `depth_m[v * width + u]`; 0.0 marks a missing reading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    /// An image filled with one depth.
    pub fn filled(width: u32, height: u32, depth_m: f32) -> Self {
        Self { width, height, depth_m: vec![depth_m; width as usize * height as usize] }
    }

    /// The depth at integer pixel `(u, v)`; `None` outside the image.
    #[inline]
    pub fn get(&self, u: i64, v: i64) -> Option<f32> {
        if u < 0 || v < 0 || u >= self.width as i64 || v >= self.height as i64 {
            return None;
        }
        Some(self.depth_m[v as usize * self.width as usize + u as usize])
    }

    /// The depth at integer pixel `(u, v)`, clamped to the image border.
    #[inline]
    pub fn get_clamped(&self, u: i64, v: i64) -> f32 {
        let u = u.clamp(0, self.width as i64 - 1) as usize;
        let v = v.clamp(0, self.height as i64 - 1) as usize;
        self.depth_m[v * self.width as usize + u]
    }

    /// Bilinear interpolation at a sub-pixel position (pixel centers at integers), clamped at
    /// the border.
    #[inline]
    pub fn sample_bilinear(&self, x: f64, y: f64) -> f32 {
        let x0 = floor_f64(x);
        let y0 = floor_f64(y);
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let d00 = self.get_clamped(x0, y0);
        let d10 = self.get_clamped(x0 + 1, y0);
        let d01 = self.get_clamped(x0, y0 + 1);
        let d11 = self.get_clamped(x0 + 1, y0 + 1);
        let top = d00 + (d10 - d00) * fx;
        let bottom = d01 + (d11 - d01) * fx;
        top + (bottom - top) * fy
    }

    /// Smallest and largest valid (non-zero, finite) depth; `None` if there is none.
    pub fn valid_range(&self) -> Option<(f32, f32)> {
        let mut range: Option<(f32, f32)> = None;
        for &d in &self.depth_m {
            if d > 0.0 && d.is_finite() {
                range = Some(match range {
                    None => (d, d),
                    Some((lo, hi)) => (lo.min(d), hi.max(d)),
                });
            }
        }
        range
    }
}

/// 2^52: every f64 of at least this magnitude is an integer.
const INTEGRAL_ABOVE: f64 = 4_503_599_627_370_496.0;

/// `x.floor()`, bit for bit (signed zeros and NaN included), without a libm call: the baseline
/// x86-64 target has no rounding instruction, and std's call was a fifth of the grasp crop's
/// time (9 bilinear taps per crop pixel).
#[inline]
pub fn floor_f64(x: f64) -> f64 {
    if x.abs() < INTEGRAL_ABOVE {
        let t = x as i64 as f64; // toward zero
        if t > x { t - 1.0 } else { t.copysign(x) }
    } else {
        x.floor()
    }
}

/// `x.round() as i64` (half away from zero, saturating, NaN to 0), without a libm call and
/// without a branch on the fraction (sub-pixel positions make such a branch a coin toss:
/// mispredicted, it was most of the finger check's and the sampler's time); for pixel lookups.
#[inline]
pub fn round_i64(x: f64) -> i64 {
    let t = x as i64; // toward zero, saturating
    let fraction = x - t as f64;
    t.saturating_add((fraction >= 0.5) as i64).saturating_sub((fraction <= -0.5) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inline_floor_and_round_match_std_bit_for_bit() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            1e-300,
            -1e-300,
            4503599627370495.5,
            -4503599627370495.5,
            INTEGRAL_ABOVE,
            -INTEGRAL_ABOVE,
            9.3e18,
            -9.3e18,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
        ];
        let mut state = 0x9e3779b97f4a7c15u64;
        for _ in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let unit = (state >> 11) as f64 / (1u64 << 53) as f64;
            values.push((unit - 0.5) * 2000.0); // pixel coordinates, in and around an image
            values.push(f64::from_bits(state)); // any bit pattern
        }
        for x in values {
            assert!(floor_f64(x).to_bits() == x.floor().to_bits(), "floor({x:e}): {} vs {}", floor_f64(x), x.floor());
            assert_eq!(round_i64(x), x.round() as i64, "round({x:e})");
        }
    }

    #[test]
    fn bilinear_hits_pixels_and_interpolates_between() {
        let mut img = DepthImage::filled(2, 1, 1.0);
        img.depth_m[1] = 2.0;
        assert_eq!(img.sample_bilinear(0.0, 0.0), 1.0);
        assert_eq!(img.sample_bilinear(1.0, 0.0), 2.0);
        assert!((img.sample_bilinear(0.5, 0.0) - 1.5).abs() < 1e-6);
        assert_eq!(img.sample_bilinear(5.0, 3.0), 2.0, "clamped at the border");
    }
}
