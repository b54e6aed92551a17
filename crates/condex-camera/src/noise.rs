//! DexNet-2.0's depth noise model: one multiplicative gamma factor per image plus a smooth
//! Gaussian-process-like field (Gaussian values on a coarse grid, bilinearly upsampled).

use crate::DepthImage;
use rand::Rng;
use rand_distr::{Distribution, Gamma, Normal};
use serde::{Deserialize, Serialize};

/// Parameters of the depth noise; `DepthNoise::none()` leaves images untouched.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthNoise {
    /// Shape k of the multiplicative gamma factor (mean 1, variance 1/k); 0 disables it.
    /// DexNet 2.0 trains with k = 1000.
    pub gamma_shape: f64,
    /// Standard deviation of the additive smooth noise field, in meters; 0 disables it.
    pub field_sigma_m: f64,
    /// Spacing of the noise field's coarse grid, in pixels (DexNet: image size / 4).
    pub field_cell_px: u32,
}

impl DepthNoise {
    pub fn none() -> Self {
        Self { gamma_shape: 0.0, field_sigma_m: 0.0, field_cell_px: 8 }
    }

    /// Checks every field; the error names the first bad field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        // The multiplicative noise's relative spread is 1/sqrt(shape): 1e8 is 0.01 %.
        if !(self.gamma_shape.is_finite() && (0.0..=1e8).contains(&self.gamma_shape)) {
            return Err(("gamma_shape", format!("{} must be in [0, 1e8] (0 disables)", self.gamma_shape)));
        }
        if !(self.field_sigma_m.is_finite() && (0.0..0.1).contains(&self.field_sigma_m)) {
            return Err(("field_sigma_m", format!("{} must be in [0, 0.1) m", self.field_sigma_m)));
        }
        if self.field_cell_px == 0 {
            return Err(("field_cell_px", "must be at least 1 pixel".into()));
        }
        Ok(())
    }

    /// Applies the noise in place to every valid (non-zero) pixel.
    pub fn apply<R: Rng + ?Sized>(&self, image: &mut DepthImage, rng: &mut R) {
        if self.gamma_shape > 0.0 {
            let gamma = Gamma::new(self.gamma_shape, 1.0 / self.gamma_shape).expect("validated gamma shape");
            let factor = gamma.sample(rng) as f32;
            for d in &mut image.depth_m {
                *d = if *d > 0.0 { *d * factor } else { *d };
            }
        }
        if self.field_sigma_m > 0.0 {
            let cell = self.field_cell_px as usize;
            let (w, h) = (image.width as usize, image.height as usize);
            if w == 0 {
                return;
            }
            let (gw, gh) = (w / cell + 2, h / cell + 2);
            let normal = Normal::new(0.0, self.field_sigma_m).expect("validated sigma");
            let grid: Vec<f32> = (0..gw * gh).map(|_| normal.sample(rng) as f32).collect();
            // gx, gy >= 0: the truncation is the floor, and gx - floor(gx) is `fract` exactly
            // (without the libm calls). Each column's cell and fraction once per frame, each
            // row's two grid rows once per row; the pixel loop only blends (the same
            // arithmetic, in the same order, as blending per pixel).
            let columns: Vec<(usize, f32)> = (0..w)
                .map(|u| {
                    let gx = u as f32 / cell as f32;
                    let x0 = gx as usize;
                    (x0, gx - x0 as f32)
                })
                .collect();
            for (v, row) in image.depth_m.chunks_exact_mut(w).take(h).enumerate() {
                let gy = v as f32 / cell as f32;
                let y0 = gy as usize;
                let fy = gy - y0 as f32;
                let (above, below) = (&grid[y0 * gw..(y0 + 1) * gw], &grid[(y0 + 1) * gw..(y0 + 2) * gw]);
                for (d, &(x0, fx)) in row.iter_mut().zip(&columns) {
                    let top = above[x0] + (above[x0 + 1] - above[x0]) * fx;
                    let bottom = below[x0] + (below[x0 + 1] - below[x0]) * fx;
                    let field = top + (bottom - top) * fy;
                    // Missing (zero) pixels stay missing.
                    *d = if *d <= 0.0 { *d } else { *d + field };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn none_leaves_the_image_untouched() {
        let mut img = DepthImage::filled(64, 48, 0.6);
        DepthNoise::none().apply(&mut img, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(img.depth_m.iter().all(|&d| d == 0.6));
    }

    /// The field blended per pixel, as defined (bilinear in the cell's four grid values).
    fn field_per_pixel(noise: &DepthNoise, image: &mut DepthImage, rng: &mut ChaCha8Rng) {
        let cell = noise.field_cell_px as usize;
        let (w, h) = (image.width as usize, image.height as usize);
        let gw = w / cell + 2;
        let normal = Normal::new(0.0, noise.field_sigma_m).unwrap();
        let grid: Vec<f32> = (0..gw * (h / cell + 2)).map(|_| normal.sample(rng) as f32).collect();
        for v in 0..h {
            let gy = v as f32 / cell as f32;
            let (y0, fy) = (gy.floor() as usize, gy.fract());
            for u in 0..w {
                let d = &mut image.depth_m[v * w + u];
                if *d <= 0.0 {
                    continue;
                }
                let gx = u as f32 / cell as f32;
                let (x0, fx) = (gx.floor() as usize, gx.fract());
                let at = |x: usize, y: usize| grid[y * gw + x];
                let top = at(x0, y0) + (at(x0 + 1, y0) - at(x0, y0)) * fx;
                let bottom = at(x0, y0 + 1) + (at(x0 + 1, y0 + 1) - at(x0, y0 + 1)) * fx;
                *d += top + (bottom - top) * fy;
            }
        }
    }

    #[test]
    fn the_field_is_the_per_pixel_blend_bit_for_bit() {
        for (w, h, cell) in [(640, 480, 160), (64, 48, 8), (37, 23, 5), (10, 7, 1)] {
            let noise = DepthNoise { gamma_shape: 0.0, field_sigma_m: 0.003, field_cell_px: cell };
            let mut img = DepthImage::filled(w, h, 0.6);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            for (i, d) in img.depth_m.iter_mut().enumerate() {
                *d = match i % 7 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => f32::NAN,
                    _ => rng.random_range(0.2..1.5),
                };
            }
            let mut expected = img.clone();
            noise.apply(&mut img, &mut ChaCha8Rng::seed_from_u64(11));
            field_per_pixel(&noise, &mut expected, &mut ChaCha8Rng::seed_from_u64(11));
            let bits = |i: &DepthImage| i.depth_m.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&img), bits(&expected), "{w}x{h}, cell {cell}");
        }
    }

    #[test]
    fn noise_is_small_seeded_and_skips_missing_pixels() {
        let noise = DepthNoise { gamma_shape: 1000.0, field_sigma_m: 0.002, field_cell_px: 8 };
        let mut a = DepthImage::filled(64, 48, 0.6);
        a.depth_m[0] = 0.0;
        let mut b = a.clone();
        noise.apply(&mut a, &mut ChaCha8Rng::seed_from_u64(7));
        noise.apply(&mut b, &mut ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a, b, "same seed, same noise");
        assert_eq!(a.depth_m[0], 0.0, "missing pixels stay missing");
        let max_dev = a.depth_m[1..].iter().map(|d| (d - 0.6).abs()).fold(0.0, f32::max);
        assert!(max_dev > 0.0 && max_dev < 0.08, "deviation {max_dev}");
    }
}
