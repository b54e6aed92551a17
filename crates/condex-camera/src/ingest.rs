//! From a raw depth frame to the metric depth the planner uses: scale to meters, treat
//! readings outside the working range as holes, and fill every hole (depth cameras leave
//! zeros at edges and dark or shiny spots; gqcnn inpaints them, and a grasp crop with a zero
//! in it scores nonsense).
//!
//! Hole filling is push-pull: average the valid pixels into ever coarser levels until a level
//! has no holes, then fill each finer level's holes from the level above. It is O(pixels),
//! fills holes of any size smoothly from their borders, and never changes a valid pixel.

/// What happened to a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IngestStats {
    /// Pixels that were zero or out of range before filling.
    pub holes: usize,
    pub pixels: usize,
}

impl IngestStats {
    pub fn hole_fraction(&self) -> f64 {
        self.holes as f64 / self.pixels.max(1) as f64
    }
}

/// Raw units -> meters, with out-of-range readings (and non-finite ones) set to 0 (a hole).
pub fn to_metric(raw: &[u16], unit_m: f32, min_m: f32, max_m: f32, out: &mut [f32]) -> usize {
    let mut holes = 0;
    for (o, &r) in out.iter_mut().zip(raw) {
        let d = r as f32 * unit_m;
        *o = if r != 0 && d.is_finite() && d >= min_m && d <= max_m {
            d
        } else {
            holes += 1;
            0.0
        };
    }
    holes
}

/// Fills every zero of `depth` (row-major `width` x `height`) in place. Returns false (and
/// leaves the image as it was) when there is not a single valid pixel.
pub fn inpaint(depth: &mut [f32], width: usize, height: usize) -> bool {
    assert_eq!(depth.len(), width * height, "depth buffer size");
    if !depth.iter().any(|&d| d > 0.0) {
        return false;
    }
    if !depth.contains(&0.0) {
        return true;
    }
    // Pull: valid-weighted averages over 2x2 blocks.
    let (w2, h2) = (width.div_ceil(2), height.div_ceil(2));
    let mut coarse = vec![0.0f32; w2 * h2];
    for y in 0..h2 {
        for x in 0..w2 {
            let (mut sum, mut n) = (0.0f32, 0u32);
            for dy in 0..2 {
                for dx in 0..2 {
                    let (sx, sy) = (2 * x + dx, 2 * y + dy);
                    if sx < width && sy < height {
                        let v = depth[sy * width + sx];
                        if v > 0.0 {
                            sum += v;
                            n += 1;
                        }
                    }
                }
            }
            coarse[y * w2 + x] = if n > 0 { sum / n as f32 } else { 0.0 };
        }
    }
    inpaint(&mut coarse, w2, h2);
    // Push: holes take the bilinear interpolation of the (now hole-free) coarse level.
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if depth[i] > 0.0 {
                continue;
            }
            let fx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (w2 - 1) as f32);
            let fy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (h2 - 1) as f32);
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w2 - 1), (y0 + 1).min(h2 - 1));
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let c = |xx: usize, yy: usize| coarse[yy * w2 + xx];
            depth[i] = (1.0 - ty) * ((1.0 - tx) * c(x0, y0) + tx * c(x1, y0)) + ty * ((1.0 - tx) * c(x0, y1) + tx * c(x1, y1));
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn metric_conversion_clips_the_range() {
        let raw = [0u16, 150, 600, 2000];
        let mut out = [9.0f32; 4];
        assert_eq!(to_metric(&raw, 0.001, 0.2, 1.5, &mut out), 3);
        assert_eq!(out, [0.0, 0.0, 0.6, 0.0]);
    }

    #[test]
    fn a_hole_in_a_plane_gets_the_plane() {
        let (w, h) = (64, 48);
        let mut d = vec![0.6f32; w * h];
        for y in 10..30 {
            for x in 20..50 {
                d[y * w + x] = 0.0;
            }
        }
        assert!(inpaint(&mut d, w, h));
        assert!(d.iter().all(|&v| (v - 0.6).abs() < 1e-6));
    }

    #[test]
    fn an_empty_frame_cannot_be_filled() {
        let mut d = vec![0.0f32; 12];
        assert!(!inpaint(&mut d, 4, 3));
    }

    proptest! {
        #[test]
        fn fills_every_hole_and_keeps_valid_pixels(w in 1usize..40, h in 1usize..40, seed in any::<u64>()) {
            let mut d: Vec<f32> = (0..w * h).map(|i| {
                let r = (i as u64).wrapping_mul(6364136223846793005).wrapping_add(seed) >> 33;
                if r % 3 == 0 { 0.0 } else { 0.4 + (r % 100) as f32 * 0.001 }
            }).collect();
            if !d.iter().any(|&v| v > 0.0) { d[0] = 0.5; }
            let before = d.clone();
            prop_assert!(inpaint(&mut d, w, h));
            for (a, b) in before.iter().zip(&d) {
                prop_assert!(*b > 0.0 && b.is_finite());
                if *a > 0.0 { prop_assert_eq!(a, b); }
                prop_assert!(*b >= 0.4 - 1e-6 && *b <= 0.5 + 1e-6, "within the valid range: {}", b);
            }
        }
    }
}
