//! Antipodal grasp candidates from a depth image, after gqcnn's
//! `AntipodalDepthImageGraspSampler`: edge pixels from depth gradients, surface normals
//! from the gradient direction, pairs of edge pixels whose normals lie in each other's
//! friction cone and whose distance fits the gripper, then a sampled gripper depth.

use crate::ImageGrasp;
use condex_camera::{CameraIntrinsics, DepthImage, round_i64};
use rand::seq::SliceRandom;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Sampler parameters (`[sampler]` in `config/sim.toml`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AntipodalConfig {
    /// Friction coefficient defining the friction cone, half-angle atan(mu).
    pub friction_coef: f64,
    /// Depth gradient (central difference, m per pixel) above which a pixel is an edge.
    pub depth_grad_thresh_m: f64,
    pub min_width_m: f64,
    pub max_width_m: f64,
    /// The gripper depth is sampled at this fraction [low, high] of the local object height
    /// (from the nearest surface between the contacts down to the background beside them),
    /// and at least `min_depth_offset_m` below that surface.
    pub depth_fraction: [f64; 2],
    pub min_depth_offset_m: f64,
    /// Fingertips stay this far above the local background (deepest nearby pixel).
    pub tip_clearance_m: f64,
    pub max_candidates: usize,
    /// Edge pixels kept (a random subset) before pairing.
    pub max_edge_pixels: usize,
    /// Two candidates closer than this (pixels, center distance) are duplicates.
    pub min_grasp_distance_px: f64,
}

impl AntipodalConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err((name, format!("{v} must be positive"))) }
        };
        pos("friction_coef", self.friction_coef)?;
        pos("depth_grad_thresh_m", self.depth_grad_thresh_m)?;
        // Friction cones wider than 84 degrees (mu 10) and depth steps over a metre are no
        // contact a gripper makes nor an edge an object has.
        if self.friction_coef > 10.0 {
            return Err(("friction_coef", format!("{} must be at most 10", self.friction_coef)));
        }
        if self.depth_grad_thresh_m > 1.0 {
            return Err(("depth_grad_thresh_m", format!("{} m must be at most 1 m", self.depth_grad_thresh_m)));
        }
        pos("min_width_m", self.min_width_m)?;
        pos("max_width_m", self.max_width_m)?;
        if self.min_width_m >= self.max_width_m {
            return Err(("max_width_m", "must exceed min_width_m".into()));
        }
        if !(self.min_depth_offset_m.is_finite() && (0.0..=0.5).contains(&self.min_depth_offset_m)) {
            return Err(("min_depth_offset_m", format!("{} m must be in [0, 0.5]", self.min_depth_offset_m)));
        }
        let [lo, hi] = self.depth_fraction;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi && hi <= 1.0) {
            return Err(("depth_fraction", format!("[{lo}, {hi}] must satisfy 0 <= low < high <= 1")));
        }
        if !(self.tip_clearance_m.is_finite() && (0.0..=0.1).contains(&self.tip_clearance_m)) {
            return Err(("tip_clearance_m", format!("{} m must be in [0, 0.1]", self.tip_clearance_m)));
        }
        if !(1..=100_000).contains(&self.max_candidates) {
            return Err(("max_candidates", format!("{} must be in 1..=100000", self.max_candidates)));
        }
        if !(2..=10_000_000).contains(&self.max_edge_pixels) {
            return Err(("max_edge_pixels", format!("{} must be in 2..=10000000", self.max_edge_pixels)));
        }
        if !(self.min_grasp_distance_px.is_finite() && (0.0..=10_000.0).contains(&self.min_grasp_distance_px)) {
            return Err(("min_grasp_distance_px", format!("{} must be in [0, 10000] pixels", self.min_grasp_distance_px)));
        }
        Ok(())
    }
}

/// The open fingers' footprint, for the image-space collision check: each finger is a
/// `thickness_m` x `width_m` rectangle whose inner face sits `clearance_m` outside a contact.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerFootprint {
    pub thickness_m: f64,
    pub width_m: f64,
    pub clearance_m: f64,
    /// Finger length below the palm: no grasp reaches deeper than this below the top.
    pub length_m: f64,
    /// The widest opening of the gripper.
    pub max_opening_m: f64,
}

impl FingerFootprint {
    /// Whether both open fingers can come straight down to `depth_m` without touching a
    /// surface seen in the image (every pixel under their footprints lies deeper).
    pub fn is_free(&self, image: &DepthImage, intrinsics: &CameraIntrinsics, grasp: &ImageGrasp) -> bool {
        let m_per_px = grasp.depth_m / intrinsics.fx;
        let opening = (grasp.width_m + 2.0 * self.clearance_m).min(self.max_opening_m);
        let (s, c) = grasp.angle_rad.sin_cos();
        let half_w = self.width_m / 2.0 / m_per_px;
        let inner = opening / 2.0 / m_per_px;
        let outer = inner + self.thickness_m / m_per_px;
        // Pixel (a, b) of a finger (a along the closing axis, b across it) is at
        // center + sign a (c, s) + b (-s, c). The b terms are the same for every row of both
        // fingers: computed once, the positions are the same floats as term by term.
        #[cfg(target_arch = "x86_64")]
        {
            // Every position within 2^30 pixels of the origin: rounding fits an i32 lane; a
            // finger at most 60 pixels wide: its terms fit the stack.
            let reach = grasp.center_px[0].abs().max(grasp.center_px[1].abs()) + outer.abs().max(inner.abs()) + half_w.abs() + 2.0;
            if reach < (1u64 << 30) as f64
                && half_w < 30.0
                && !image.depth_m.is_empty()
                && image.depth_m.len() == image.width as usize * image.height as usize
                && s.is_finite()
                && c.is_finite()
                && image.depth_m.len() < i32::MAX as usize
                && std::arch::is_x86_feature_detected!("avx2")
            {
                let (mut b_s, mut b_c, mut n) = ([0f64; 64], [0f64; 64], 0);
                let mut b = -half_w;
                while b <= half_w + 1e-9 {
                    (b_s[n], b_c[n]) = (b * s, b * c);
                    n += 1;
                    b += 1.0;
                }
                // SAFETY: AVX2 was detected; every position fits an i32 (checked), and the
                // gathered pixels are clamped into the image, whose buffer holds them all
                // (checked).
                return unsafe { footprint_free_avx2(image, grasp, (&b_s, &b_c, n), (inner, outer), (s, c)) };
            }
        }
        let mut across = Vec::with_capacity(half_w.clamp(0.0, 1e4) as usize * 2 + 2);
        let mut b = -half_w;
        while b <= half_w + 1e-9 {
            across.push((b * s, b * c));
            b += 1.0;
        }
        for sign in [-1.0, 1.0] {
            let mut a = inner;
            while a <= outer + 1e-9 {
                let (x_row, y_row) = (grasp.center_px[0] + sign * a * c, grasp.center_px[1] + sign * a * s);
                for &(b_s, b_c) in &across {
                    let d = image.get_clamped(round_i64(x_row - b_s), round_i64(y_row + b_c)) as f64;
                    if d > 0.0 && d < grasp.depth_m {
                        return false;
                    }
                }
                a += 1.0;
            }
        }
        true
    }
}

/// [`FingerFootprint::is_free`]'s scan of the two fingers' pixels, four pixels of a row at a
/// time (the across terms `b_s`, `b_c`, the first `n` of 64 given): the same positions (`x_row - b s`, `y_row + b c`, rounded half away from zero and
/// clamped), gathered; a row's answer is whether any of its pixels is a surface above the
/// fingertips, which does not depend on the order. The finger check ran for most of a
/// 400-candidate frame's pairs, a fifth of its sampling time.
///
/// # Safety
/// AVX2 available; every position within 2^30 pixels of the origin; the image's indices
/// below `i32::MAX`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn footprint_free_avx2(
    image: &DepthImage,
    grasp: &ImageGrasp,
    (b_s, b_c, n): (&[f64; 64], &[f64; 64], usize),
    (inner, outer): (f64, f64),
    (s, c): (f64, f64),
) -> bool {
    use std::arch::x86_64::*;
    assert!(n <= 64);
    let (w, h) = (image.width as i32, image.height as i32);
    // SAFETY: AVX2 (this function's contract); the loads read `b_s` and `b_c` within their 64
    // values (k + 4 <= 64 for k < n <= 64 in steps of 4); every gathered index is a pixel
    // clamped into the image.
    unsafe {
        let (half, minus_half, one) = (_mm256_set1_pd(0.5), _mm256_set1_pd(-0.5), _mm256_set1_pd(1.0));
        let (zero, wmax, hmax, width) = (_mm_setzero_si128(), _mm_set1_epi32(w - 1), _mm_set1_epi32(h - 1), _mm_set1_epi32(w));
        let (zero_pd, depth) = (_mm256_setzero_pd(), _mm256_set1_pd(grasp.depth_m));
        let round = |p: __m256d| {
            let t = _mm256_cvttpd_epi32(p); // toward zero
            let fraction = _mm256_sub_pd(p, _mm256_cvtepi32_pd(t));
            let up = _mm256_cvtpd_epi32(_mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(fraction, half), one));
            let down = _mm256_cvtpd_epi32(_mm256_and_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(fraction, minus_half), one));
            _mm_sub_epi32(_mm_add_epi32(t, up), down)
        };
        for sign in [-1.0, 1.0] {
            let mut a = inner;
            while a <= outer + 1e-9 {
                let (x_row, y_row) = (grasp.center_px[0] + sign * a * c, grasp.center_px[1] + sign * a * s);
                let (xr, yr) = (_mm256_set1_pd(x_row), _mm256_set1_pd(y_row));
                for k in (0..n).step_by(4) {
                    let u = round(_mm256_sub_pd(xr, _mm256_loadu_pd(b_s.as_ptr().add(k))));
                    let v = round(_mm256_add_pd(yr, _mm256_loadu_pd(b_c.as_ptr().add(k))));
                    let u = _mm_min_epi32(_mm_max_epi32(u, zero), wmax);
                    let v = _mm_min_epi32(_mm_max_epi32(v, zero), hmax);
                    let i = _mm_add_epi32(_mm_mullo_epi32(v, width), u);
                    let valid = _mm_cmplt_epi32(_mm_setr_epi32(0, 1, 2, 3), _mm_set1_epi32((n - k) as i32));
                    let d =
                        _mm256_cvtps_pd(_mm_mask_i32gather_ps::<4>(_mm_setzero_ps(), image.depth_m.as_ptr(), i, _mm_castsi128_ps(valid)));
                    let hit = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(d, zero_pd), _mm256_cmp_pd::<_CMP_LT_OQ>(d, depth));
                    if _mm256_movemask_pd(hit) != 0 {
                        return false;
                    }
                }
                a += 1.0;
            }
        }
    }
    true
}

struct Edge {
    u: f64,
    v: f64,
    nx: f64,
    ny: f64,
}

/// Antipodal candidates on `image`, at most `config.max_candidates`, in random order.
/// Missing pixels (0) are treated as background and never become contacts. With `fingers`,
/// candidates whose open fingers would land on a surface are dropped.
pub fn sample_antipodal<R: Rng + ?Sized>(
    image: &DepthImage,
    intrinsics: &CameraIntrinsics,
    config: &AntipodalConfig,
    fingers: Option<&FingerFootprint>,
    rng: &mut R,
) -> Vec<ImageGrasp> {
    let (w, h) = (image.width as i64, image.height as i64);
    let mut edges = Vec::new();
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let d = image.get_clamped(u, v);
            if d <= 0.0 {
                continue;
            }
            let gx = (image.get_clamped(u + 1, v) - image.get_clamped(u - 1, v)) as f64 / 2.0;
            let gy = (image.get_clamped(u, v + 1) - image.get_clamped(u, v - 1)) as f64 / 2.0;
            let g = (gx * gx + gy * gy).sqrt();
            if g <= config.depth_grad_thresh_m {
                continue;
            }
            let (nx, ny) = (gx / g, gy / g); // outward: toward the deeper side
            // Keep only the near side of the step: the contact lies on the object.
            let outside = image.get_clamped(round_i64(u as f64 + 1.5 * nx), round_i64(v as f64 + 1.5 * ny));
            if outside > 0.0 && outside <= d {
                continue;
            }
            edges.push(Edge { u: u as f64, v: v as f64, nx, ny });
        }
    }
    if edges.len() < 2 {
        return Vec::new();
    }
    edges.shuffle(rng);
    edges.truncate(config.max_edge_pixels);

    let cos_cone = config.friction_coef.atan().cos();
    let mut pairs = antipodal_pairs(image, intrinsics, config, &edges, cos_cone);
    pairs.shuffle(rng);

    // sqrt(e2) < d implies e2 < d * d (rounded) * (1 + 2^-52); the margin keeps every duplicate.
    let duplicate_within_sq = config.min_grasp_distance_px * config.min_grasp_distance_px * (1.0 + 1e-9);
    let mut out: Vec<ImageGrasp> = Vec::new();
    let mut kept = CenterGrid::new(image.width, image.height, config.min_grasp_distance_px);
    for (ua, va, ub, vb) in pairs {
        if out.len() >= config.max_candidates {
            break;
        }
        let center = [(ua + ub) / 2.0, (va + vb) / 2.0];
        if kept.near(center).any(|i| {
            let g = &out[i];
            let (ex, ey) = (g.center_px[0] - center[0], g.center_px[1] - center[1]);
            let e2 = ex * ex + ey * ey;
            // The square root only where the squares cannot rule a duplicate out.
            e2 <= duplicate_within_sq && e2.sqrt() < config.min_grasp_distance_px
        }) {
            continue;
        }
        let (dx, dy) = (ub - ua, vb - va);
        let dist_px = (dx * dx + dy * dy).sqrt();
        let (vx, vy) = (dx / dist_px, dy / dist_px);
        // Nearest surface between the contacts, and the background just outside them.
        let steps = dist_px.ceil().max(1.0) as usize;
        let top = nearest_surface(image, (ua, va), (dx, dy), steps) as f64;
        let background = [(ua - 4.0 * vx, va - 4.0 * vy), (ub + 4.0 * vx, vb + 4.0 * vy)]
            .iter()
            .map(|&(x, y)| image.get_clamped(round_i64(x), round_i64(y)))
            .filter(|d| *d > 0.0)
            .fold(f32::NEG_INFINITY, f32::max) as f64;
        if !top.is_finite() || !background.is_finite() {
            continue;
        }
        let height = background - top;
        let lo = top + (config.depth_fraction[0] * height).max(config.min_depth_offset_m);
        let mut hi = (top + config.depth_fraction[1] * height).min(background - config.tip_clearance_m);
        if let Some(f) = fingers {
            hi = hi.min(top + f.length_m - config.tip_clearance_m); // the palm stays above the top
        }
        if hi <= lo {
            continue;
        }
        let depth_m = rng.random_range(lo..hi);
        // The contacts are the object's silhouette, seen at its top: measure the width there.
        let width_m = dist_px * top / intrinsics.fx;
        let grasp = ImageGrasp { center_px: center, angle_rad: vy.atan2(vx), width_m, depth_m };
        if fingers.is_some_and(|f| !f.is_free(image, intrinsics, &grasp)) {
            continue;
        }
        kept.insert(center, out.len());
        out.push(grasp);
    }
    out
}

/// The nearest surface (smallest positive depth) at the `steps + 1` points `a + k / steps d`
/// of a segment, each rounded to its pixel; infinity where every point is missing (0).
fn nearest_surface(image: &DepthImage, a: (f64, f64), d: (f64, f64), steps: usize) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        // Both ends inside the image: so is every point between them, and its index fits.
        let inside = |x: f64, y: f64| x >= 0.0 && y >= 0.0 && x < image.width as f64 && y < image.height as f64;
        if inside(a.0, a.1)
            && inside(a.0 + d.0, a.1 + d.1)
            && image.depth_m.len() == image.width as usize * image.height as usize
            && image.depth_m.len() < i32::MAX as usize
            && steps < i32::MAX as usize
            && std::arch::is_x86_feature_detected!("avx2")
        {
            // SAFETY: AVX2 was detected; the segment lies inside the image, whose buffer
            // holds all its pixels (checked).
            return unsafe { nearest_surface_avx2(image, a, d, steps) };
        }
    }
    nearest_surface_scalar(image, a, d, steps)
}

fn nearest_surface_scalar(image: &DepthImage, (ua, va): (f64, f64), (dx, dy): (f64, f64), steps: usize) -> f32 {
    (0..=steps)
        .map(|k| {
            let t = k as f64 / steps as f64;
            image.get_clamped(round_i64(ua + t * dx), round_i64(va + t * dy))
        })
        .filter(|d| *d > 0.0)
        .fold(f32::INFINITY, f32::min)
}

/// [`nearest_surface_scalar`] four points at a time: the same f64 operations on each lane
/// (a division, a multiply, an add, rounding half away from zero), the pixels gathered; the
/// minimum of positive values does not depend on their order, so the result is the same.
/// Computed for every pair that is not a duplicate, this loop was a third of the sampler's
/// time at 400 candidates.
///
/// # Safety
/// AVX2 available; both ends of the segment inside the image, whose indices fit an i32.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn nearest_surface_avx2(image: &DepthImage, (ua, va): (f64, f64), (dx, dy): (f64, f64), steps: usize) -> f32 {
    use std::arch::x86_64::*;
    let (w, h) = (image.width as i32, image.height as i32);
    // SAFETY: AVX2 (this function's contract); every gathered index is a clamped pixel of the
    // image, below its length.
    unsafe {
        let n = _mm256_set1_pd(steps as f64);
        let (ua, va, dx, dy) = (_mm256_set1_pd(ua), _mm256_set1_pd(va), _mm256_set1_pd(dx), _mm256_set1_pd(dy));
        let (half, minus_half) = (_mm256_set1_pd(0.5), _mm256_set1_pd(-0.5));
        let (zero, wmax, hmax, width) = (_mm_setzero_si128(), _mm_set1_epi32(w - 1), _mm_set1_epi32(h - 1), _mm_set1_epi32(w));
        let inf = _mm_set1_ps(f32::INFINITY);
        let round = |p: __m256d| {
            let t = _mm256_cvttpd_epi32(p); // toward zero
            let fraction = _mm256_sub_pd(p, _mm256_cvtepi32_pd(t));
            // One where the fraction reaches a half up (or down), as `round_i64` adds it.
            let up = _mm256_cvtpd_epi32(_mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(fraction, half), _mm256_set1_pd(1.0)));
            let down = _mm256_cvtpd_epi32(_mm256_and_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(fraction, minus_half), _mm256_set1_pd(1.0)));
            _mm_sub_epi32(_mm_add_epi32(t, up), down)
        };
        let mut best = inf;
        let mut k = 0usize;
        while k <= steps {
            let lanes = (steps + 1 - k).min(4) as i32;
            let ks = _mm256_set_pd((k + 3) as f64, (k + 2) as f64, (k + 1) as f64, k as f64);
            let t = _mm256_div_pd(ks, n);
            let u = round(_mm256_add_pd(ua, _mm256_mul_pd(t, dx)));
            let v = round(_mm256_add_pd(va, _mm256_mul_pd(t, dy)));
            let u = _mm_min_epi32(_mm_max_epi32(u, zero), wmax);
            let v = _mm_min_epi32(_mm_max_epi32(v, zero), hmax);
            let i = _mm_add_epi32(_mm_mullo_epi32(v, width), u);
            let valid = _mm_cmplt_epi32(_mm_setr_epi32(0, 1, 2, 3), _mm_set1_epi32(lanes));
            let d = _mm_mask_i32gather_ps::<4>(inf, image.depth_m.as_ptr(), i, _mm_castsi128_ps(valid));
            let positive = _mm_cmpgt_ps(d, _mm_setzero_ps());
            best = _mm_min_ps(best, _mm_blendv_ps(inf, d, positive));
            k += 4;
        }
        let mut lanes = [0f32; 4];
        _mm_storeu_ps(lanes.as_mut_ptr(), best);
        lanes.into_iter().fold(f32::INFINITY, f32::min)
    }
}

/// The kept candidates' centers in square cells of the duplicate distance d: every center
/// closer than d to a point lies in the cells that the point +- d falls in, so the duplicate
/// test reads those few cells instead of every kept candidate (it was quadratic, and most
/// of the sampling time when a frame's pairs run out before `max_candidates`). The cells
/// are found with the same rounded arithmetic for the point and its neighbours, so no
/// center closer than d is ever missed: the candidates are the same as the full scan's.
struct CenterGrid {
    cell_px: f64,
    cols: usize,
    rows: usize,
    /// Candidate indices by cell, row-major; empty where d is 0 (nothing is a duplicate).
    cells: Vec<Vec<usize>>,
}

impl CenterGrid {
    fn new(width: u32, height: u32, min_distance_px: f64) -> Self {
        if min_distance_px.is_nan() || min_distance_px <= 0.0 {
            return Self { cell_px: 1.0, cols: 0, rows: 0, cells: Vec::new() };
        }
        // Any cell of at least d finds every neighbour; cells of at least 4 px keep the
        // grid small (a few thousand cells on a frame's region of interest).
        let cell_px = min_distance_px.max(4.0);
        let cols = (width as f64 / cell_px).ceil() as usize + 1;
        let rows = (height as f64 / cell_px).ceil() as usize + 1;
        Self { cell_px, cols, rows, cells: vec![Vec::new(); cols * rows] }
    }

    /// The cell index range [lo, hi] along one axis for coordinates in (p - d, p + d).
    fn span(&self, p: f64, d: f64, n: usize) -> (usize, usize) {
        let index = |q: f64| ((q / self.cell_px).floor().max(0.0) as usize).min(n - 1);
        (index(p - d), index(p + d))
    }

    fn cell(&self, p: [f64; 2]) -> usize {
        let (x, _) = self.span(p[0], 0.0, self.cols);
        let (y, _) = self.span(p[1], 0.0, self.rows);
        y * self.cols + x
    }

    fn insert(&mut self, center: [f64; 2], index: usize) {
        if !self.cells.is_empty() {
            let c = self.cell(center);
            self.cells[c].push(index);
        }
    }

    /// The candidates that may lie within d of `p` (a superset of those that do).
    fn near(&self, p: [f64; 2]) -> impl Iterator<Item = usize> + '_ {
        let (d, empty) = (self.cell_px, self.cells.is_empty());
        let ((x0, x1), (y0, y1)) = if empty { ((1, 0), (1, 0)) } else { (self.span(p[0], d, self.cols), self.span(p[1], d, self.rows)) };
        (y0..=y1).flat_map(move |y| (x0..=x1).flat_map(move |x| self.cells[y * self.cols + x].iter().copied()))
    }
}

/// The pairs `(a, b)` of edge pixels, `a` before `b` in `edges`, that fit the gripper and lie in
/// each other's friction cone, in the order of the plain double loop over `edges`.
///
/// That loop is O(E^2): 2000 edge pixels are 2M pairs, of which about 3% pass, and it was most
/// of the planner's sampling time (8-28 ms a frame). Here each `a` first tests its partners in
/// blocks with a conservative f32 test, squared and free of branches so that it vectorizes; only
/// the survivors get the exact f64 test. The slack (1e-4 relative) is far above f32's rounding,
/// so no pair the exact test keeps is ruled out, and the result is the same pairs, bit for bit.
fn antipodal_pairs(
    image: &DepthImage,
    intrinsics: &CameraIntrinsics,
    config: &AntipodalConfig,
    edges: &[Edge],
    cos_cone: f64,
) -> Vec<(f64, f64, f64, f64)> {
    const BLOCK: usize = 64;
    const SLACK: f32 = 1e-4;
    let us: Vec<f32> = edges.iter().map(|e| e.u as f32).collect(); // integer pixels: exact
    let vs: Vec<f32> = edges.iter().map(|e| e.v as f32).collect();
    let nxs: Vec<f32> = edges.iter().map(|e| e.nx as f32).collect();
    let nys: Vec<f32> = edges.iter().map(|e| e.ny as f32).collect();
    // The cone test needs the f32 dot products' error (about 1e-7 |d|) small against
    // cos_cone |d|; with a friction coefficient above 100 it is left to the exact test.
    let cone_checked = cos_cone > 0.01;
    let cone_sq = (cos_cone * cos_cone) as f32 * (1.0 - SLACK);
    let mut pairs = Vec::new();
    let mut pass = [false; BLOCK];
    for (i, a) in edges.iter().enumerate() {
        let depth_a = image.get_clamped(a.u as i64, a.v as i64) as f64;
        let meters_per_px = depth_a / intrinsics.fx;
        let min_sq = ((config.min_width_m / meters_per_px).powi(2) as f32) * (1.0 - SLACK);
        let max_sq = ((config.max_width_m / meters_per_px).powi(2) as f32) * (1.0 + SLACK);
        let (ua, va, nxa, nya) = (us[i], vs[i], nxs[i], nys[i]);
        let mut start = i + 1;
        while start < edges.len() {
            let end = (start + BLOCK).min(edges.len());
            let block = &mut pass[..end - start];
            for (k, keep) in block.iter_mut().enumerate() {
                let j = start + k;
                let (dx, dy) = (us[j] - ua, vs[j] - va);
                let d2 = dx * dx + dy * dy;
                let along_a = nxa * dx + nya * dy; // a's outward normal points away from b
                let along_b = nxs[j] * dx + nys[j] * dy; // b's toward the far side
                // Written as "not ruled out", so that a NaN anywhere leaves the decision to the exact test.
                let outside_cone =
                    (along_a > 0.0) | (along_b < 0.0) | (along_a * along_a < cone_sq * d2) | (along_b * along_b < cone_sq * d2);
                let ruled_out = (d2 < min_sq) | (d2 > max_sq) | (cone_checked & outside_cone);
                *keep = !ruled_out;
            }
            for (k, _) in block.iter().enumerate().filter(|(_, keep)| **keep) {
                let b = &edges[start + k];
                let (dx, dy) = (b.u - a.u, b.v - a.v);
                let dist_px = (dx * dx + dy * dy).sqrt();
                let width_m = dist_px * meters_per_px;
                if width_m < config.min_width_m || width_m > config.max_width_m {
                    continue;
                }
                let (vx, vy) = (dx / dist_px, dy / dist_px);
                // Jaw at a pushes along +v against outward normal n_a ~ -v; at b, n_b ~ +v.
                if -(a.nx * vx + a.ny * vy) >= cos_cone && (b.nx * vx + b.ny * vy) >= cos_cone {
                    pairs.push((a.u, a.v, b.u, b.v));
                }
            }
            start = end;
        }
    }
    pairs
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The finger check as it was before the shared across-terms (before commit 3332733), with
    /// std's rounding.
    fn reference_is_free(f: &FingerFootprint, image: &DepthImage, intrinsics: &CameraIntrinsics, grasp: &ImageGrasp) -> bool {
        let m_per_px = grasp.depth_m / intrinsics.fx;
        let opening = (grasp.width_m + 2.0 * f.clearance_m).min(f.max_opening_m);
        let (s, c) = grasp.angle_rad.sin_cos();
        let half_w = f.width_m / 2.0 / m_per_px;
        for sign in [-1.0, 1.0] {
            let inner = opening / 2.0 / m_per_px;
            let outer = inner + f.thickness_m / m_per_px;
            let mut a = inner;
            while a <= outer + 1e-9 {
                let mut b = -half_w;
                while b <= half_w + 1e-9 {
                    let x = grasp.center_px[0] + sign * a * c - b * s;
                    let y = grasp.center_px[1] + sign * a * s + b * c;
                    let d = image.get_clamped(x.round() as i64, y.round() as i64) as f64;
                    if d > 0.0 && d < grasp.depth_m {
                        return false;
                    }
                    b += 1.0;
                }
                a += 1.0;
            }
        }
        true
    }

    /// The sampler as it was before `antipodal_pairs` and the inline rounding (commit 3332733), with
    /// std's rounding: the fast one must return exactly its candidates.
    fn reference_sample_antipodal<R: Rng + ?Sized>(
        image: &DepthImage,
        intrinsics: &CameraIntrinsics,
        config: &AntipodalConfig,
        fingers: Option<&FingerFootprint>,
        rng: &mut R,
    ) -> Vec<ImageGrasp> {
        let (w, h) = (image.width as i64, image.height as i64);
        let mut edges = Vec::new();
        for v in 1..h - 1 {
            for u in 1..w - 1 {
                let d = image.get_clamped(u, v);
                if d <= 0.0 {
                    continue;
                }
                let gx = (image.get_clamped(u + 1, v) - image.get_clamped(u - 1, v)) as f64 / 2.0;
                let gy = (image.get_clamped(u, v + 1) - image.get_clamped(u, v - 1)) as f64 / 2.0;
                let g = (gx * gx + gy * gy).sqrt();
                if g <= config.depth_grad_thresh_m {
                    continue;
                }
                let (nx, ny) = (gx / g, gy / g); // outward: toward the deeper side
                // Keep only the near side of the step: the contact lies on the object.
                let outside = image.get_clamped((u as f64 + 1.5 * nx).round() as i64, (v as f64 + 1.5 * ny).round() as i64);
                if outside > 0.0 && outside <= d {
                    continue;
                }
                edges.push(Edge { u: u as f64, v: v as f64, nx, ny });
            }
        }
        if edges.len() < 2 {
            return Vec::new();
        }
        edges.shuffle(rng);
        edges.truncate(config.max_edge_pixels);

        let cos_cone = config.friction_coef.atan().cos();
        let mut pairs = Vec::new();
        for i in 0..edges.len() {
            let a = &edges[i];
            let depth_a = image.get_clamped(a.u as i64, a.v as i64) as f64;
            let meters_per_px = depth_a / intrinsics.fx;
            for b in &edges[i + 1..] {
                let (dx, dy) = (b.u - a.u, b.v - a.v);
                let dist_px = (dx * dx + dy * dy).sqrt();
                let width_m = dist_px * meters_per_px;
                if width_m < config.min_width_m || width_m > config.max_width_m {
                    continue;
                }
                let (vx, vy) = (dx / dist_px, dy / dist_px);
                // Jaw at a pushes along +v against outward normal n_a ~ -v; at b, n_b ~ +v.
                if -(a.nx * vx + a.ny * vy) >= cos_cone && (b.nx * vx + b.ny * vy) >= cos_cone {
                    pairs.push((a.u, a.v, b.u, b.v));
                }
            }
        }
        pairs.shuffle(rng);

        let mut out: Vec<ImageGrasp> = Vec::new();
        for (ua, va, ub, vb) in pairs {
            if out.len() >= config.max_candidates {
                break;
            }
            let center = [(ua + ub) / 2.0, (va + vb) / 2.0];
            if out.iter().any(|g| {
                let (ex, ey) = (g.center_px[0] - center[0], g.center_px[1] - center[1]);
                (ex * ex + ey * ey).sqrt() < config.min_grasp_distance_px
            }) {
                continue;
            }
            let (dx, dy) = (ub - ua, vb - va);
            let dist_px = (dx * dx + dy * dy).sqrt();
            let (vx, vy) = (dx / dist_px, dy / dist_px);
            // Nearest surface between the contacts, and the background just outside them.
            let steps = dist_px.ceil().max(1.0) as usize;
            let top = (0..=steps)
                .map(|k| {
                    let t = k as f64 / steps as f64;
                    image.get_clamped((ua + t * dx).round() as i64, (va + t * dy).round() as i64)
                })
                .filter(|d| *d > 0.0)
                .fold(f32::INFINITY, f32::min) as f64;
            let background = [(ua - 4.0 * vx, va - 4.0 * vy), (ub + 4.0 * vx, vb + 4.0 * vy)]
                .iter()
                .map(|&(x, y)| image.get_clamped(x.round() as i64, y.round() as i64))
                .filter(|d| *d > 0.0)
                .fold(f32::NEG_INFINITY, f32::max) as f64;
            if !top.is_finite() || !background.is_finite() {
                continue;
            }
            let height = background - top;
            let lo = top + (config.depth_fraction[0] * height).max(config.min_depth_offset_m);
            let mut hi = (top + config.depth_fraction[1] * height).min(background - config.tip_clearance_m);
            if let Some(f) = fingers {
                hi = hi.min(top + f.length_m - config.tip_clearance_m); // the palm stays above the top
            }
            if hi <= lo {
                continue;
            }
            let depth_m = rng.random_range(lo..hi);
            // The contacts are the object's silhouette, seen at its top: measure the width there.
            let width_m = dist_px * top / intrinsics.fx;
            let grasp = ImageGrasp { center_px: center, angle_rad: vy.atan2(vx), width_m, depth_m };
            if fingers.is_some_and(|f| !reference_is_free(f, image, intrinsics, &grasp)) {
                continue;
            }
            out.push(grasp);
        }
        out
    }

    pub(crate) fn config() -> AntipodalConfig {
        AntipodalConfig {
            friction_coef: 0.8,
            depth_grad_thresh_m: 0.004,
            min_width_m: 0.005,
            max_width_m: 0.075,
            depth_fraction: [0.1, 1.0],
            min_depth_offset_m: 0.003,
            tip_clearance_m: 0.002,
            max_candidates: 50,
            max_edge_pixels: 1000,
            min_grasp_distance_px: 2.0,
        }
    }

    /// A 3 cm wide, 2 cm tall bar along image y at 0.6 m.
    fn bar() -> (DepthImage, CameraIntrinsics) {
        let k = CameraIntrinsics::realsense_640x480();
        let mut img = DepthImage::filled(640, 480, 0.6);
        let half_px = (0.015 * k.fx / 0.58) as i64;
        for v in 100..380 {
            for u in 320 - half_px..320 + half_px {
                img.depth_m[v * 640 + u as usize] = 0.58;
            }
        }
        (img, k)
    }

    /// A table at 0.6 m with sensor-like noise, a few missing pixels, and boxes and disks of
    /// random size and height: the fast sampler's candidates are the reference's, exactly, for
    /// any seed, friction, edge budget and duplicate distance, with and without fingers.
    #[test]
    fn fast_sampler_returns_exactly_the_reference_candidates() {
        let k = CameraIntrinsics::realsense_640x480();
        let fingers = FingerFootprint { thickness_m: 0.01, width_m: 0.02, clearance_m: 0.005, length_m: 0.045, max_opening_m: 0.085 };
        let (mut total, mut free_count) = (0, 0);
        for seed in 0..24u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (w, h) = (rng.random_range(120..260u32), rng.random_range(120..260u32));
            let mut img = DepthImage::filled(w, h, 0.6);
            for _ in 0..rng.random_range(1..5) {
                let (cu, cv) = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64));
                let (ru, rv) = (rng.random_range(5.0..50.0), rng.random_range(5.0..50.0));
                let top = 0.6 - rng.random_range(0.005..0.06f32);
                let disk = rng.random_bool(0.5);
                for v in 0..h {
                    for u in 0..w {
                        let (x, y) = ((u as f64 - cu) / ru, (v as f64 - cv) / rv);
                        let inside = if disk { x * x + y * y <= 1.0 } else { x.abs() <= 1.0 && y.abs() <= 1.0 };
                        let d = &mut img.depth_m[(v * w + u) as usize];
                        if inside && top < *d {
                            *d = top;
                        }
                    }
                }
            }
            for d in img.depth_m.iter_mut() {
                *d += rng.random_range(-0.0005..0.0005f32);
                if rng.random_bool(0.002) {
                    *d = 0.0;
                }
            }
            let mut c = config();
            c.friction_coef = if seed == 7 { 1e9 } else { rng.random_range(0.2..1.5) }; // 1e9: a cone of nearly 90 degrees
            c.max_edge_pixels = rng.random_range(50..3000);
            c.max_candidates = rng.random_range(1..300);
            c.min_grasp_distance_px = if seed % 5 == 0 { 0.0 } else { rng.random_range(0.5..6.0) };
            let with_fingers = (seed % 2 == 0).then_some(&fingers);
            let fast = sample_antipodal(&img, &k, &c, with_fingers, &mut ChaCha8Rng::seed_from_u64(seed + 100));
            let reference = reference_sample_antipodal(&img, &k, &c, with_fingers, &mut ChaCha8Rng::seed_from_u64(seed + 100));
            assert_eq!(fast, reference, "scene {seed}");
            total += fast.len();
            // Any grasp (CEM draws them off the candidates), the borders included.
            for _ in 0..200 {
                let g = ImageGrasp {
                    center_px: [rng.random_range(-20.0..w as f64 + 20.0), rng.random_range(-20.0..h as f64 + 20.0)],
                    angle_rad: rng.random_range(-7.0..7.0),
                    width_m: rng.random_range(0.0..0.09),
                    depth_m: rng.random_range(0.52..0.62),
                };
                let free = fingers.is_free(&img, &k, &g);
                assert_eq!(free, reference_is_free(&fingers, &img, &k, &g), "{g:?} in scene {seed}");
                free_count += usize::from(free);
            }
        }
        assert!(total > 500, "the scenes have candidates to compare ({total})");
        assert!(free_count > 200 && free_count < 4600, "both answers of the finger check are compared ({free_count} of 4800 free)");
    }

    #[test]
    fn the_vector_segment_minimum_is_the_scalar_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (w, h) = (97u32, 61u32);
        let mut img = DepthImage::filled(w, h, 0.6);
        for d in img.depth_m.iter_mut() {
            *d = if rng.random_bool(0.1) { 0.0 } else { rng.random_range(0.4..0.7f32) };
        }
        for case in 0..5000 {
            let a = (rng.random_range(0.0..w as f64), rng.random_range(0.0..h as f64));
            // Integral and half-integral points too: the rounding's ties.
            let a = if case % 7 == 0 { (a.0.floor() + 0.5, a.1.floor()) } else { a };
            let b = (rng.random_range(-5.0..w as f64 + 5.0), rng.random_range(-5.0..h as f64 + 5.0));
            let d = (b.0 - a.0, b.1 - a.1);
            let steps = if case % 11 == 0 { rng.random_range(1..4) } else { (d.0 * d.0 + d.1 * d.1).sqrt().ceil().max(1.0) as usize };
            let (fast, scalar) = (nearest_surface(&img, a, d, steps), nearest_surface_scalar(&img, a, d, steps));
            assert_eq!(fast.to_bits(), scalar.to_bits(), "segment {a:?} + {d:?} in {steps} steps");
        }
        let empty = DepthImage::filled(w, h, 0.0);
        assert_eq!(nearest_surface(&empty, (3.0, 3.0), (10.0, 5.0), 12), f32::INFINITY);
    }

    #[test]
    fn candidates_cross_the_bar_within_the_cone() {
        let (img, k) = bar();
        let c = config();
        let grasps = sample_antipodal(&img, &k, &c, None, &mut ChaCha8Rng::seed_from_u64(3));
        assert!(grasps.len() >= 20, "{} candidates", grasps.len());
        let cone = c.friction_coef.atan();
        for g in &grasps {
            let a = g.angle_rad.cos().abs();
            assert!(a >= cone.cos() - 1e-9, "axis {} rad is outside the friction cone", g.angle_rad);
            assert!((g.center_px[0] - 319.5).abs() < 2.0, "center {:?}", g.center_px);
            assert!(g.depth_m >= 0.58 + c.min_depth_offset_m - 1e-9);
            assert!(g.depth_m <= 0.6 - c.tip_clearance_m + 1e-9);
            assert!((0.025..0.04).contains(&g.width_m), "width {}", g.width_m);
        }
    }

    #[test]
    fn a_flat_image_has_no_candidates_and_seeds_repeat() {
        let k = CameraIntrinsics::realsense_640x480();
        let flat = DepthImage::filled(640, 480, 0.6);
        assert!(sample_antipodal(&flat, &k, &config(), None, &mut ChaCha8Rng::seed_from_u64(1)).is_empty());
        let (img, _) = bar();
        let a = sample_antipodal(&img, &k, &config(), None, &mut ChaCha8Rng::seed_from_u64(9));
        let b = sample_antipodal(&img, &k, &config(), None, &mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(a, b);
    }

    #[test]
    fn fingers_landing_on_a_neighbour_are_rejected() {
        let (mut img, k) = bar();
        let fingers = FingerFootprint { thickness_m: 0.01, width_m: 0.02, clearance_m: 0.01, length_m: 0.045, max_opening_m: 0.08 };
        let free = sample_antipodal(&img, &k, &config(), Some(&fingers), &mut ChaCha8Rng::seed_from_u64(4));
        assert!(!free.is_empty(), "a lone bar is graspable");
        // A second bar 1.4 cm to the right of the first: the right finger would land on it.
        for v in 0..480 {
            for u in 350..400 {
                img.depth_m[v * 640 + u] = 0.58;
            }
        }
        let crowded = sample_antipodal(&img, &k, &config(), Some(&fingers), &mut ChaCha8Rng::seed_from_u64(4));
        assert!(
            crowded.iter().all(|g| g.center_px[0] > 340.0 || g.center_px[0] < 300.0),
            "no grasp across the first bar survives: {crowded:?}"
        );
    }

    #[test]
    fn too_wide_objects_are_not_grasped() {
        let k = CameraIntrinsics::realsense_640x480();
        let mut img = DepthImage::filled(640, 480, 0.6);
        for v in 100..380 {
            for u in 150..490 {
                img.depth_m[v * 640 + u] = 0.55; // 30 cm wide
            }
        }
        let grasps = sample_antipodal(&img, &k, &config(), None, &mut ChaCha8Rng::seed_from_u64(2));
        assert!(grasps.is_empty(), "{grasps:?}");
    }
}
