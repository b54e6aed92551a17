//! DexNet-2.0's grasp image: the depth image translated so the grasp center is in the
//! middle and rotated so the grasp axis is horizontal, a 96x96 window of it scaled to 32x32.

use crate::ImageGrasp;
use condex_camera::DepthImage;

/// Side of the network's input crop, pixels.
pub const CROP_SIZE: usize = 32;
/// Side of the window of the source image the crop covers, pixels.
pub const CROP_SOURCE_SIZE: usize = 96;

/// A 32x32 grasp-aligned depth crop, row-major, meters.
pub type DepthCrop = [f32; CROP_SIZE * CROP_SIZE];

/// The crop of `image` for `grasp`: row r, column c of the crop shows the source point at
/// offset `((c + 0.5) * 3 - 48, (r + 0.5) * 3 - 48)` pixels from the grasp center, in the grasp
/// frame (x along the closing axis). Each crop pixel averages the 3x3 source block it covers
/// (bilinear taps), like an area resize. The grasp axis is the crop's horizontal center line,
/// the contacts at columns `16 +- width_px / 6`.
pub fn grasp_crop(image: &DepthImage, grasp: &ImageGrasp) -> DepthCrop {
    let scale = (CROP_SOURCE_SIZE / CROP_SIZE) as f64; // 3 source pixels per crop pixel
    let half = CROP_SOURCE_SIZE as f64 / 2.0;
    let (s, c) = grasp.angle_rad.sin_cos();
    let [cx, cy] = grasp.center_px;
    // Source point of grasp-frame offset (gx, gy): x = cx + c gx - s gy, y = cy + s gx + c gy.
    // The products depend on one offset each, so they are computed once per offset (the same
    // operations in the same order as per tap: the crop is bit for bit the tap-by-tap one).
    let offset = |i: usize| (i / 3) as f64 * scale + (i % 3) as f64 + 0.5 - half;
    let mut x_of_gx = [0.0f64; CROP_SOURCE_SIZE]; // cx + c gx
    let mut y_of_gx = [0.0f64; CROP_SOURCE_SIZE]; // cy + s gx
    let mut s_gy = [0.0f64; CROP_SOURCE_SIZE];
    let mut c_gy = [0.0f64; CROP_SOURCE_SIZE];
    for i in 0..CROP_SOURCE_SIZE {
        let g = offset(i);
        x_of_gx[i] = cx + c * g;
        y_of_gx[i] = cy + s * g;
        s_gy[i] = s * g;
        c_gy[i] = c * g;
    }
    // Every tap lies within half the window's diagonal (68 px) of the center: away from the
    // borders, no tap needs clamping.
    let reach = half * std::f64::consts::SQRT_2 + 2.0;
    let interior =
        cx - reach >= 0.0 && cy - reach >= 0.0 && cx + reach + 1.0 < image.width as f64 && cy + reach + 1.0 < image.height as f64;
    let offsets = Offsets { x_of_gx, y_of_gx, s_gy, c_gy };
    if interior { offsets.crop(|x, y| bilinear_interior(image, x, y)) } else { offsets.crop(|x, y| bilinear(image, x, y)) }
}

/// The per-offset terms of the source positions (see `grasp_crop`).
struct Offsets {
    x_of_gx: [f64; CROP_SOURCE_SIZE],
    y_of_gx: [f64; CROP_SOURCE_SIZE],
    s_gy: [f64; CROP_SOURCE_SIZE],
    c_gy: [f64; CROP_SOURCE_SIZE],
}

impl Offsets {
    /// Each crop pixel: the mean of the 3x3 taps over the source block it covers.
    #[inline(always)]
    fn crop(&self, tap: impl Fn(f64, f64) -> f32) -> DepthCrop {
        let mut out = [0.0f32; CROP_SIZE * CROP_SIZE];
        for r in 0..CROP_SIZE {
            for col in 0..CROP_SIZE {
                let mut acc = 0.0f32;
                for dy in 0..3 {
                    let j = r * 3 + dy;
                    for dx in 0..3 {
                        let i = col * 3 + dx;
                        acc += tap(self.x_of_gx[i] - self.s_gy[j], self.y_of_gx[i] + self.c_gy[j]);
                    }
                }
                out[r * CROP_SIZE + col] = acc / 9.0;
            }
        }
        out
    }
}

/// `bilinear` where the four pixels are known to be inside the image (`grasp_crop` checks the
/// whole window): no clamping, one row offset.
#[inline(always)]
fn bilinear_interior(image: &DepthImage, x: f64, y: f64) -> f32 {
    // Both positive and far below 2^31: truncation is the floor.
    let (x0, y0) = (x as usize, y as usize);
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let w = image.width as usize;
    let i = y0 * w + x0;
    let (d00, d10) = (image.depth_m[i], image.depth_m[i + 1]);
    let (d01, d11) = (image.depth_m[i + w], image.depth_m[i + w + 1]);
    let top = d00 + (d10 - d00) * fx;
    let bottom = d01 + (d11 - d01) * fx;
    top + (bottom - top) * fy
}

/// `image.sample_bilinear(x, y)`, with the floor taken without a branch on the fraction (a
/// mispredicted one per tap was most of the crop's time). Positions of 2^52 pixels or more, and
/// NaN, take the general path.
#[inline(always)]
fn bilinear(image: &DepthImage, x: f64, y: f64) -> f32 {
    const LIMIT: f64 = 4_503_599_627_370_496.0;
    if !(x.abs() < LIMIT && y.abs() < LIMIT) {
        return image.sample_bilinear(x, y);
    }
    // SAFETY: |x|, |y| < 2^52 (checked above), so both are finite and in i64's range.
    let (tx, ty): (i64, i64) = unsafe { (x.to_int_unchecked(), y.to_int_unchecked()) }; // toward zero
    let (x0, y0) = (tx - (tx as f64 > x) as i64, ty - (ty as f64 > y) as i64);
    // x - floor(x); a zero fraction may differ from sample_bilinear's in sign only, which
    // leaves every sum below unchanged.
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let d00 = image.get_clamped(x0, y0);
    let d10 = image.get_clamped(x0 + 1, y0);
    let d01 = image.get_clamped(x0, y0 + 1);
    let d11 = image.get_clamped(x0 + 1, y0 + 1);
    let top = d00 + (d10 - d00) * fx;
    let bottom = d01 + (d11 - d01) * fx;
    top + (bottom - top) * fy
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The crop as it was before the per-offset products and the branch-free floor: a
    /// bilinear tap of `DepthImage::sample_bilinear` (std's floor) at each point.
    fn reference_crop(image: &DepthImage, grasp: &ImageGrasp) -> DepthCrop {
        let scale = (CROP_SOURCE_SIZE / CROP_SIZE) as f64;
        let half = CROP_SOURCE_SIZE as f64 / 2.0;
        let (s, c) = grasp.angle_rad.sin_cos();
        let [cx, cy] = grasp.center_px;
        let mut out = [0.0f32; CROP_SIZE * CROP_SIZE];
        for r in 0..CROP_SIZE {
            for col in 0..CROP_SIZE {
                let mut acc = 0.0f32;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let gx = col as f64 * scale + dx as f64 + 0.5 - half;
                        let gy = r as f64 * scale + dy as f64 + 0.5 - half;
                        let (x, y) = (cx + c * gx - s * gy, cy + s * gx + c * gy);
                        let (x0, y0) = (x.floor(), y.floor());
                        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
                        let (x0, y0) = (x0 as i64, y0 as i64);
                        let (d00, d10) = (image.get_clamped(x0, y0), image.get_clamped(x0 + 1, y0));
                        let (d01, d11) = (image.get_clamped(x0, y0 + 1), image.get_clamped(x0 + 1, y0 + 1));
                        let top = d00 + (d10 - d00) * fx;
                        let bottom = d01 + (d11 - d01) * fx;
                        acc += top + (bottom - top) * fy;
                    }
                }
                out[r * CROP_SIZE + col] = acc / 9.0;
            }
        }
        out
    }

    #[test]
    fn fast_crop_is_the_reference_crop_bit_for_bit() {
        // A ramp with steps and holes, grasps anywhere (border clamping included), any angle.
        let mut img = DepthImage::filled(480, 360, 0.6);
        for (k, d) in img.depth_m.iter_mut().enumerate() {
            let (u, v) = (k % 480, k / 480);
            *d = if (u * 7 + v * 3) % 41 == 0 { 0.0 } else { 0.5 + ((u / 9 + v / 13) % 5) as f32 * 0.011 + u as f32 * 1e-4 };
        }
        let mut state = 0x2545f4914f6cdd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut interior = 0;
        for _ in 0..300 {
            let g = ImageGrasp {
                center_px: [next() * 580.0 - 50.0, next() * 460.0 - 50.0],
                angle_rad: (next() - 0.5) * 20.0,
                width_m: 0.02,
                depth_m: 0.58,
            };
            let [cx, cy] = g.center_px;
            interior += usize::from((70.0..409.0).contains(&cx) && (70.0..289.0).contains(&cy));
            let (fast, reference) = (grasp_crop(&img, &g), reference_crop(&img, &g));
            for k in 0..fast.len() {
                assert_eq!(fast[k].to_bits(), reference[k].to_bits(), "pixel {k} of {g:?}");
            }
        }
        assert!(interior > 50 && interior < 250, "both paths are compared ({interior} of 300 inside)");
        // Integral and half-integral centers, axis-aligned: fractions of exactly zero.
        for g in
            [[240.0, 180.0], [240.5, 180.5], [0.0, 0.0]].map(|c| ImageGrasp { center_px: c, angle_rad: 0.0, width_m: 0.02, depth_m: 0.58 })
        {
            assert_eq!(grasp_crop(&img, &g).map(f32::to_bits), reference_crop(&img, &g).map(f32::to_bits));
        }
    }

    /// A bar (closer to the camera) crossing the image vertically at columns 300..=339.
    fn bar_image() -> DepthImage {
        let mut img = DepthImage::filled(640, 480, 0.6);
        for v in 0..480 {
            for u in 300..340 {
                img.depth_m[v * 640 + u] = 0.57;
            }
        }
        img
    }

    #[test]
    fn crop_is_grasp_aligned() {
        let img = bar_image();
        // Grasp across the bar, centered on it: axis along image x.
        let g = ImageGrasp { center_px: [319.5, 240.0], angle_rad: 0.0, width_m: 0.02, depth_m: 0.58 };
        let crop = grasp_crop(&img, &g);
        // Bar is 40 px wide = 13.3 crop px centered at column 16: columns 10..=22 are bar.
        let row = &crop[16 * CROP_SIZE..17 * CROP_SIZE];
        assert!((row[16] - 0.57).abs() < 1e-6 && (row[11] - 0.57).abs() < 1e-6);
        assert!((row[2] - 0.6).abs() < 1e-6 && (row[29] - 0.6).abs() < 1e-6);
        // Rotating the grasp by 90 degrees turns the bar horizontal in the crop.
        let g90 = ImageGrasp { angle_rad: std::f64::consts::FRAC_PI_2, ..g };
        let crop90 = grasp_crop(&img, &g90);
        let column: Vec<f32> = (0..CROP_SIZE).map(|r| crop90[r * CROP_SIZE + 2]).collect();
        assert!((column[16] - 0.57).abs() < 1e-6 && (column[2] - 0.6).abs() < 1e-6);
        let row90 = &crop90[16 * CROP_SIZE..17 * CROP_SIZE];
        assert!(row90.iter().all(|d| (d - 0.57).abs() < 1e-6), "the axis runs along the bar");
    }

    #[test]
    fn crop_is_symmetric_under_a_half_turn() {
        let img = bar_image();
        let g = ImageGrasp { center_px: [319.5, 240.0], angle_rad: 0.3, width_m: 0.02, depth_m: 0.58 };
        let a = grasp_crop(&img, &g);
        let b = grasp_crop(&img, &ImageGrasp { angle_rad: 0.3 + std::f64::consts::PI, ..g });
        for r in 0..CROP_SIZE {
            for c in 0..CROP_SIZE {
                let flipped = b[(CROP_SIZE - 1 - r) * CROP_SIZE + (CROP_SIZE - 1 - c)];
                assert!((a[r * CROP_SIZE + c] - flipped).abs() < 1e-5);
            }
        }
    }
}
