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
    #[cfg(target_arch = "x86_64")]
    if interior
        && s.is_finite()
        && c.is_finite()
        && image.depth_m.len() == image.width as usize * image.height as usize
        && image.depth_m.len() < i32::MAX as usize
        && std::arch::is_x86_feature_detected!("avx2")
    {
        // SAFETY: AVX2 was detected; the window lies inside the image (`interior`, and a
        // finite angle: a NaN one would put every tap at NaN), whose buffer holds all its
        // pixels and whose indices fit an i32 (checked).
        return unsafe { offsets.crop_interior_avx2(image) };
    }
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

impl Offsets {
    /// [`Offsets::crop`] with [`bilinear_interior`] taps, eight crop columns at a time on
    /// AVX2: the same operations in the same order on each lane (f64 positions, truncation
    /// as the floor of a positive value, f32 interpolation as a multiply then an add, the 3x3
    /// taps summed row by row, a division by 9), the four pixels gathered. Bit for bit the
    /// scalar crop, at a fraction of its time (its taps were a tenth of a microsecond each,
    /// most of a 400-candidate frame's crop time).
    ///
    /// # Safety
    /// AVX2 available; every tap's four pixels inside the image (the window is interior), and
    /// the image's indices below `i32::MAX`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn crop_interior_avx2(&self, image: &DepthImage) -> DepthCrop {
        use std::arch::x86_64::*;
        // The source offsets of crop columns col * 3 + dx, contiguous for each dx.
        let mut x_cols = [[0.0f64; CROP_SIZE]; 3];
        let mut y_cols = [[0.0f64; CROP_SIZE]; 3];
        for col in 0..CROP_SIZE {
            for dx in 0..3 {
                x_cols[dx][col] = self.x_of_gx[col * 3 + dx];
                y_cols[dx][col] = self.y_of_gx[col * 3 + dx];
            }
        }
        let mut out = [0.0f32; CROP_SIZE * CROP_SIZE];
        let w = image.width as i32;
        let base = image.depth_m.as_ptr();
        // SAFETY: AVX2 (this function's contract); the loads read the arrays above within
        // their 32 columns; the gathers read pixels (x0, y0) .. (x0 + 1, y0 + 1) of taps inside
        // the image (this function's contract); the stores write the crop's rows.
        unsafe {
            let (width, one) = (_mm256_set1_epi32(w), _mm256_set1_epi32(1));
            let nine = _mm256_set1_ps(9.0);
            // Taps at (x, y) for four lanes of f64 -> (row index of (x0, y0), fx, fy).
            let positions = |x: __m256d, y: __m256d| {
                let (x0, y0) = (_mm256_cvttpd_epi32(x), _mm256_cvttpd_epi32(y));
                let fx = _mm256_cvtpd_ps(_mm256_sub_pd(x, _mm256_cvtepi32_pd(x0)));
                let fy = _mm256_cvtpd_ps(_mm256_sub_pd(y, _mm256_cvtepi32_pd(y0)));
                (x0, y0, fx, fy)
            };
            for r in 0..CROP_SIZE {
                for col in (0..CROP_SIZE).step_by(8) {
                    let mut acc = _mm256_setzero_ps();
                    for dy in 0..3 {
                        let j = r * 3 + dy;
                        let (s_gy, c_gy) = (_mm256_set1_pd(self.s_gy[j]), _mm256_set1_pd(self.c_gy[j]));
                        for dx in 0..3 {
                            let xs = x_cols[dx][col..].as_ptr();
                            let ys = y_cols[dx][col..].as_ptr();
                            let (xa, ya, fxa, fya) =
                                positions(_mm256_sub_pd(_mm256_loadu_pd(xs), s_gy), _mm256_add_pd(_mm256_loadu_pd(ys), c_gy));
                            let (xb, yb, fxb, fyb) =
                                positions(_mm256_sub_pd(_mm256_loadu_pd(xs.add(4)), s_gy), _mm256_add_pd(_mm256_loadu_pd(ys.add(4)), c_gy));
                            let x0 = _mm256_set_m128i(xb, xa);
                            let y0 = _mm256_set_m128i(yb, ya);
                            let (fx, fy) = (_mm256_set_m128(fxb, fxa), _mm256_set_m128(fyb, fya));
                            let i = _mm256_add_epi32(_mm256_mullo_epi32(y0, width), x0);
                            let d00 = _mm256_i32gather_ps::<4>(base, i);
                            let d10 = _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(i, one));
                            let d01 = _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(i, width));
                            let d11 = _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(_mm256_add_epi32(i, width), one));
                            let top = _mm256_add_ps(d00, _mm256_mul_ps(_mm256_sub_ps(d10, d00), fx));
                            let bottom = _mm256_add_ps(d01, _mm256_mul_ps(_mm256_sub_ps(d11, d01), fx));
                            acc = _mm256_add_ps(acc, _mm256_add_ps(top, _mm256_mul_ps(_mm256_sub_ps(bottom, top), fy)));
                        }
                    }
                    _mm256_storeu_ps(out[r * CROP_SIZE + col..].as_mut_ptr(), _mm256_div_ps(acc, nine));
                }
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
        // An angle that is no number: every tap NaN, as the reference has it, inside the
        // image too (the vector path must not gather from NaN positions).
        for angle_rad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let g = ImageGrasp { center_px: [240.0, 180.0], angle_rad, width_m: 0.02, depth_m: 0.58 };
            let (fast, reference) = (grasp_crop(&img, &g), reference_crop(&img, &g));
            assert!(fast.iter().zip(&reference).all(|(a, b)| a.is_nan() && b.is_nan()), "angle {angle_rad}");
        }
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
