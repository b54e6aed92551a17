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
    pub fn sample_bilinear(&self, x: f64, y: f64) -> f32 {
        let x0 = x.floor();
        let y0 = y.floor();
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

#[cfg(test)]
mod tests {
    use super::*;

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
