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
    let mut out = [0.0f32; CROP_SIZE * CROP_SIZE];
    for r in 0..CROP_SIZE {
        for col in 0..CROP_SIZE {
            let mut acc = 0.0f32;
            for dy in 0..3 {
                for dx in 0..3 {
                    // Source offset in the grasp frame, then rotated into the image.
                    let gx = col as f64 * scale + dx as f64 + 0.5 - half;
                    let gy = r as f64 * scale + dy as f64 + 0.5 - half;
                    let x = cx + c * gx - s * gy;
                    let y = cy + s * gx + c * gy;
                    acc += image.sample_bilinear(x, y);
                }
            }
            out[r * CROP_SIZE + col] = acc / 9.0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
