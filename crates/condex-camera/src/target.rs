//! Hand-eye calibration with a target the depth camera itself sees: a sphere of known
//! diameter held by the arm (eye-to-hand) or fixed in the cell (eye-in-hand).
//!
//! - [`find_sphere`]: the sphere's center in the camera frame from one depth image: each pixel
//!   votes for the center its surface normal points to, the known radius behind it; the
//!   densest votes give the candidate, refined by least squares (Gauss-Newton, radius fixed)
//!   over the points on its surface; a candidate the camera sees through, whose surface points
//!   do not reach its rim (a plane that touches a sphere), with too few points, or whose
//!   free-radius fit disagrees with the known radius, is refused.
//! - [`solve_points`]: the camera's pose from pairs of (TCP pose, sphere center seen), with the
//!   target's position on the TCP (eye-to-hand) or in the base (eye-in-hand) as a second
//!   unknown: a linear solve of the relaxed problem (15 unknowns), its rotation projected onto
//!   SO(3), then Gauss-Newton on all nine unknowns; per-pose residuals in meters.

use crate::CameraIntrinsics;
use crate::hand_eye::Mount;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Why no sphere came out of an image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SphereError {
    #[error("the depth image has {valid} valid pixels in the search window: is the target in view and within range?")]
    TooFewPoints { valid: usize },
    #[error(
        "no sphere of diameter {diameter_m:.3} m in the image (the best candidate had {inliers} points on its surface, {needed} needed): check the target is in view and its diameter"
    )]
    NotFound { diameter_m: f64, inliers: usize, needed: usize },
    #[error(
        "the sphere found has a diameter of {fitted_m:.4} m, not the {expected_m:.4} m given: check --diameter-m, or the depth unit of the camera"
    )]
    WrongRadius { fitted_m: f64, expected_m: f64 },
}

/// A sphere found in a depth image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereFound {
    /// The center, in the camera frame, m.
    pub center_in_camera: Point3<f64>,
    /// The points on its surface.
    pub inliers: usize,
    /// RMS distance of the inliers from the sphere, m.
    pub rms_m: f64,
    /// The radius a free fit gives, m.
    pub fitted_radius_m: f64,
}

/// How the search runs.
#[derive(Clone, Copy, Debug)]
pub struct SphereSearch {
    pub radius_m: f64,
    /// Pixels `(x0, y0, x1, y1)` to search (exclusive ends); `None`: the whole image.
    pub window: Option<(u32, u32, u32, u32)>,
    /// A point is on the surface within this distance, m.
    pub inlier_tolerance_m: f64,
    /// Points on the surface a sphere needs.
    pub min_inliers: usize,
    /// The free-fit radius must be within this share of `radius_m`.
    pub radius_tolerance: f64,
    /// The most of the pixels inside the sphere's silhouette that may see through it (a
    /// reading behind its front surface): none can on a real sphere, but holes and noise do.
    pub max_see_through: f64,
}

impl SphereSearch {
    /// The defaults for a sphere of `diameter_m`: 3 mm (or 5% of the radius) inlier tolerance,
    /// 40 points, the radius within 15%, at most 10% of its silhouette seen through.
    pub fn new(diameter_m: f64) -> Self {
        let radius_m = diameter_m / 2.0;
        SphereSearch {
            radius_m,
            window: None,
            // 3 mm (noise), but under a third of the radius: a plane must not fit a small sphere.
            inlier_tolerance_m: (0.05 * radius_m).max(0.003).min(0.3 * radius_m),
            min_inliers: 40,
            radius_tolerance: 0.15,
            max_see_through: 0.1,
        }
    }
}

/// Gauss-Newton on the center with the radius fixed, over `points`.
fn refine_center(points: &[Vector3<f64>], mut c: Vector3<f64>, r: f64) -> Vector3<f64> {
    for _ in 0..10 {
        let (mut jtj, mut jtr) = (Matrix3::zeros(), Vector3::zeros());
        for p in points {
            let d = c - p;
            let n = d.norm();
            if n < 1e-9 {
                continue;
            }
            let j = d / n; // d(|c - p| - r)/dc
            jtj += j * j.transpose();
            jtr += j * (n - r);
        }
        let Some(inv) = jtj.try_inverse() else { break };
        let step = inv * jtr;
        c -= step;
        if step.norm() < 1e-9 {
            break;
        }
    }
    c
}

/// The free least-squares sphere (algebraic fit) of `points`: its center and radius.
fn free_fit(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, f64)> {
    // |x|^2 = 2 c.x + k, linear in (c, k).
    let n = points.len();
    let mut a = DMatrix::zeros(n, 4);
    let mut b = DVector::zeros(n);
    for (i, p) in points.iter().enumerate() {
        a[(i, 0)] = 2.0 * p.x;
        a[(i, 1)] = 2.0 * p.y;
        a[(i, 2)] = 2.0 * p.z;
        a[(i, 3)] = 1.0;
        b[i] = p.norm_squared();
    }
    let x = a.svd(true, true).solve(&b, 1e-12).ok()?;
    let c = Vector3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.norm_squared();
    (r2 > 0.0).then(|| (c, r2.sqrt()))
}

/// The depth image as camera-frame points.
struct Cloud<'a> {
    depth_m: &'a [f32],
    k: &'a CameraIntrinsics,
    window: (usize, usize, usize, usize),
}

impl Cloud<'_> {
    fn point(&self, x: usize, y: usize) -> Option<Vector3<f64>> {
        let (k, w) = (self.k, self.k.width as usize);
        let z = f64::from(*self.depth_m.get(y * w + x)?);
        (z.is_finite() && z > 0.0).then(|| Vector3::new((x as f64 - k.cx) * z / k.fx, (y as f64 - k.cy) * z / k.fy, z))
    }

    /// The surface normal at a pixel from its neighbours `s` pixels away, pointing away from
    /// the camera (into a convex object).
    fn normal(&self, x: usize, y: usize, s: usize) -> Option<Vector3<f64>> {
        let (x0, y0, x1, y1) = self.window;
        if x < x0 + s || y < y0 + s || x + s >= x1 || y + s >= y1 {
            return None;
        }
        let dx = self.point(x + s, y)? - self.point(x - s, y)?;
        let dy = self.point(x, y + s)? - self.point(x, y - s)?;
        let n = dx.cross(&dy);
        let len = n.norm();
        if len < 1e-12 {
            return None;
        }
        let n = n / len;
        let p = self.point(x, y)?;
        Some(if n.dot(&p) > 0.0 { n } else { -n })
    }

    /// The pixel box around the image of a sphere at `c` of radius `r`, `margin` times its
    /// silhouette's radius.
    fn around(&self, c: &Vector3<f64>, r: f64, margin: f64) -> Option<(usize, usize, usize, usize)> {
        let (k, (x0, y0, x1, y1)) = (self.k, self.window);
        if c.z <= r {
            return None;
        }
        let (u, v) = (c.x * k.fx / c.z + k.cx, c.y * k.fy / c.z + k.cy);
        let (hx, hy) = (margin * r * k.fx / (c.z - r), margin * r * k.fy / (c.z - r));
        let clamp = |a: f64, lo: usize, hi: usize| (a.max(lo as f64) as usize).clamp(lo, hi);
        Some((clamp(u - hx, x0, x1), clamp(v - hy, y0, y1), clamp(u + hx + 1.0, x0, x1), clamp(v + hy + 1.0, y0, y1)))
    }

    /// The points on the surface of the sphere (`c`, `r`) within `tol`, on its visible side.
    fn inliers(&self, c: &Vector3<f64>, r: f64, tol: f64) -> Vec<Vector3<f64>> {
        let Some((bx0, by0, bx1, by1)) = self.around(c, r, 1.5) else { return Vec::new() };
        let mut out = Vec::new();
        for y in by0..by1 {
            for x in bx0..bx1 {
                if let Some(p) = self.point(x, y)
                    && ((p - c).norm() - r).abs() <= tol
                    && p.z < c.z
                {
                    out.push(p);
                }
            }
        }
        out
    }

    /// The share of the valid pixels inside the core of the sphere's silhouette (0.8 of its
    /// radius) whose reading lies behind the sphere's front surface by more than `tol`.
    fn see_through(&self, c: &Vector3<f64>, r: f64, tol: f64) -> f64 {
        let Some((bx0, by0, bx1, by1)) = self.around(c, r, 1.0) else { return 1.0 };
        let k = self.k;
        let (mut inside, mut through) = (0usize, 0usize);
        for y in by0..by1 {
            for x in bx0..bx1 {
                let d = Vector3::new((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0);
                // The ray s d meets the sphere where |s d - c| = r; within 0.8 r of its axis.
                let (a, b) = (d.norm_squared(), d.dot(c));
                let off_axis2 = c.norm_squared() - b * b / a;
                if off_axis2 > (0.8 * r).powi(2) {
                    continue;
                }
                let Some(p) = self.point(x, y) else { continue };
                let front = (b - (b * b - a * (c.norm_squared() - r * r)).max(0.0).sqrt()) / a;
                inside += 1;
                if p.z > front + tol {
                    through += 1;
                }
            }
        }
        if inside == 0 { 1.0 } else { through as f64 / inside as f64 }
    }
}

/// Whether the points on a candidate's surface reach its rim: seen from the camera, a real
/// sphere shows points whose normals turn 50 degrees or more from their mean, while a
/// plane that merely touches a sphere fits it only within acos(1 - tol / r) of the tangent
/// point (32 degrees for 3 mm on a 20 mm radius).
fn covers_the_cap(inliers: &[Vector3<f64>], c: &Vector3<f64>, r: f64) -> bool {
    // Around the points' own mean normal (the line of sight on a sphere; the plane's normal on
    // a plane, however the plane is turned to the camera).
    let mean: Vector3<f64> = inliers.iter().map(|p| (*c - *p) / r).sum();
    let Some(axis) = mean.try_normalize(1e-12) else { return false };
    let cos_50 = 50f64.to_radians().cos();
    // A few points at the rim, not one noisy reading.
    inliers.iter().filter(|p| ((*c - *p) / r).dot(&axis) < cos_50).count() >= 5
}

/// Finds the sphere of `search.radius_m` in a depth image (meters, the camera's z; 0 or NaN:
/// no reading): every pixel votes for the center its surface normal points to, `r` behind
/// it; the densest cell of votes (3 mm cells) is the candidate, refined by least squares over
/// the points on its surface; a candidate seen through, with too few points, or whose free fit
/// has another radius, is refused.
pub fn find_sphere(depth_m: &[f32], k: &CameraIntrinsics, search: &SphereSearch) -> Result<SphereFound, SphereError> {
    let (w, h) = (k.width as usize, k.height as usize);
    let window = search
        .window
        .map_or((0, 0, w, h), |(a, b, c, d)| ((a as usize).min(w), (b as usize).min(h), (c as usize).min(w), (d as usize).min(h)));
    let cloud = Cloud { depth_m, k, window };
    let (r, tol) = (search.radius_m, search.inlier_tolerance_m);
    let cell = 0.003;
    let mut votes: std::collections::HashMap<(i64, i64, i64), (u32, Vector3<f64>)> = std::collections::HashMap::new();
    let mut valid = 0;
    let (x0, y0, x1, y1) = window;
    for y in y0..y1 {
        for x in x0..x1 {
            let Some(p) = cloud.point(x, y) else { continue };
            valid += 1;
            // Normals over a baseline of about a quarter of the sphere's image radius.
            let s = ((0.25 * r * k.fx / p.z) as usize).clamp(1, 6);
            let Some(n) = cloud.normal(x, y, s) else { continue };
            let c = p + r * n;
            let key = ((c.x / cell).floor() as i64, (c.y / cell).floor() as i64, (c.z / cell).floor() as i64);
            let e = votes.entry(key).or_insert((0, Vector3::zeros()));
            e.0 += 1;
            e.1 += c;
        }
    }
    if valid < search.min_inliers.max(4) {
        return Err(SphereError::TooFewPoints { valid });
    }
    // Candidates: the cells with the most votes in their 3x3x3 neighbourhood, best first.
    let mut scored: Vec<((i64, i64, i64), u32)> = votes
        .keys()
        .map(|&(a, b, c)| {
            let mut sum = 0;
            for da in -1..=1 {
                for db in -1..=1 {
                    for dc in -1..=1 {
                        sum += votes.get(&(a + da, b + db, c + dc)).map_or(0, |v| v.0);
                    }
                }
            }
            ((a, b, c), sum)
        })
        .collect();
    scored.sort_by(|x, y| y.1.cmp(&x.1).then(x.0.cmp(&y.0)));
    let needed = search.min_inliers;
    let mut best_inliers = 0;
    let mut best: Option<SphereFound> = None;
    let mut other_size: Option<f64> = None;
    let mut tried = std::collections::HashSet::new();
    for &((a, b, cz), _) in scored.iter().take(200) {
        if !tried.insert((a.div_euclid(3), b.div_euclid(3), cz.div_euclid(3))) {
            continue;
        }
        // The mean vote of the neighbourhood.
        let (mut n, mut sum) = (0u32, Vector3::zeros());
        for da in -1..=1 {
            for db in -1..=1 {
                for dc in -1..=1 {
                    if let Some(v) = votes.get(&(a + da, b + db, cz + dc)) {
                        n += v.0;
                        sum += v.1;
                    }
                }
            }
        }
        let mut c = sum / f64::from(n.max(1));
        let mut inliers = cloud.inliers(&c, r, tol);
        for _ in 0..3 {
            if inliers.len() < 4 {
                break;
            }
            c = refine_center(&inliers, c, r);
            inliers = cloud.inliers(&c, r, tol);
        }
        best_inliers = best_inliers.max(inliers.len());
        if inliers.len() < needed || cloud.see_through(&c, r, tol) > search.max_see_through || !covers_the_cap(&inliers, &c, r) {
            continue;
        }
        let fitted_radius_m = free_fit(&inliers).map_or(f64::NAN, |(_, rf)| rf);
        let radius_agrees = (fitted_radius_m - r).abs() <= search.radius_tolerance * r;
        if !radius_agrees {
            // A sphere of another size (said if no sphere of the right one is found); a surface
            // that is no sphere at all fits a radius far off.
            if (0.5 * r..=2.0 * r).contains(&fitted_radius_m) {
                other_size.get_or_insert(fitted_radius_m);
            }
            continue;
        }
        let rms_m = (inliers.iter().map(|p| ((p - c).norm() - r).powi(2)).sum::<f64>() / inliers.len() as f64).sqrt();
        // Of several spheres near the right size in view, the one nearest it.
        if best.is_none_or(|b| (fitted_radius_m - r).abs() < (b.fitted_radius_m - r).abs()) {
            best = Some(SphereFound { center_in_camera: Point3::from(c), inliers: inliers.len(), rms_m, fitted_radius_m });
        }
    }
    if let Some(found) = best {
        return Ok(found);
    }
    if let Some(fitted) = other_size {
        return Err(SphereError::WrongRadius { fitted_m: 2.0 * fitted, expected_m: 2.0 * r });
    }
    Err(SphereError::NotFound { diameter_m: 2.0 * r, inliers: best_inliers, needed })
}

/// One sample: where the TCP was, and where the camera saw the target's center.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointPair {
    pub base_from_tcp: Isometry3<f64>,
    pub target_in_camera: Point3<f64>,
}

/// The solve's result.
#[derive(Clone, Debug, PartialEq)]
pub struct PointsResult {
    /// `base_from_camera` (eye-to-hand) or `tcp_from_camera` (eye-in-hand).
    pub transform: Isometry3<f64>,
    /// The target's center on the TCP (eye-to-hand: `target_in_tcp`) or in the base
    /// (eye-in-hand: `target_in_base`), m.
    pub target: Point3<f64>,
    /// Per pose, the distance between the target where the camera saw it and where the arm
    /// put it, m.
    pub residuals_m: Vec<f64>,
    /// The standard deviation the poses leave on the transform's translation (m) and rotation
    /// (rad), from the residuals' spread: what the data does not pin down shows here, not in
    /// the residuals.
    pub translation_sigma_m: f64,
    pub rotation_sigma_rad: f64,
}

impl PointsResult {
    pub fn rms_m(&self) -> f64 {
        (self.residuals_m.iter().map(|r| r * r).sum::<f64>() / self.residuals_m.len().max(1) as f64).sqrt()
    }
    /// Whether the result may be written: the worst residual within `max_residual_m` (an
    /// error naming the pose), then the uncertainty within [`MAX_TRANSLATION_SIGMA_M`] and
    /// [`MAX_ROTATION_SIGMA_DEG`] (the residuals cannot show what the poses leave undetermined).
    pub fn check(&self, max_residual_m: f64) -> Result<(), PointsError> {
        let worst = self.max_m();
        // max_m is infinite for a NaN residual, so this also refuses those.
        if worst > max_residual_m {
            let pose = self.residuals_m.iter().position(|r| r.is_nan() || *r >= worst).unwrap_or(0);
            return Err(PointsError::Outlier { pose, residual_m: worst, max_m: max_residual_m });
        }
        if !(self.translation_sigma_m <= MAX_TRANSLATION_SIGMA_M && self.rotation_sigma_rad.to_degrees() <= MAX_ROTATION_SIGMA_DEG) {
            return Err(PointsError::Uncertain {
                translation_sigma_m: self.translation_sigma_m,
                rotation_sigma_deg: self.rotation_sigma_rad.to_degrees(),
            });
        }
        Ok(())
    }

    /// The worst residual (infinite if any is not finite).
    pub fn max_m(&self) -> f64 {
        self.residuals_m.iter().map(|r| if r.is_finite() { *r } else { f64::INFINITY }).fold(0.0, f64::max)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointsError {
    #[error("{0} poses: the sphere calibration needs at least 6 (15 or more recommended)")]
    TooFewPoses(usize),
    #[error("pose {0} is not finite")]
    NonFinite(usize),
    #[error("the poses do not determine the calibration: vary the TCP's orientation (about two axes or more) and position between poses")]
    Degenerate,
    #[error(
        "the poses leave the calibration uncertain by {translation_sigma_m:.4} m and {rotation_sigma_deg:.2} deg (1 sigma; at most {MAX_TRANSLATION_SIGMA_M} m and {MAX_ROTATION_SIGMA_DEG} deg): vary the TCP's orientation more, about two axes or more"
    )]
    Uncertain { translation_sigma_m: f64, rotation_sigma_deg: f64 },
    #[error("the solve did not converge to finite values: check the pairs")]
    NotFinite,
    #[error(
        "pose {pose} is {:.2} mm off (at most {:.2} mm): check that pose's sphere detection, or whether the sphere moved on the TCP",
        residual_m * 1e3,
        max_m * 1e3
    )]
    Outlier { pose: usize, residual_m: f64, max_m: f64 },
}

/// The most uncertainty [`solve_points`] accepts (1 sigma).
pub const MAX_TRANSLATION_SIGMA_M: f64 = 0.005;
pub const MAX_ROTATION_SIGMA_DEG: f64 = 0.5;

/// The residual of pose `i` for `(R, c)` = the transform and `t` the target.
fn residual(mount: Mount, pair: &PointPair, rot: &Matrix3<f64>, c: &Vector3<f64>, t: &Vector3<f64>) -> Vector3<f64> {
    let (ri, fi) = (pair.base_from_tcp.rotation.to_rotation_matrix().into_inner(), pair.base_from_tcp.translation.vector);
    let p = pair.target_in_camera.coords;
    match mount {
        // base_from_camera * p = base_from_tcp * t
        Mount::EyeToHand => rot * p + c - (ri * t + fi),
        // base_from_tcp * tcp_from_camera * p = t (in the base)
        Mount::EyeInHand => ri * (rot * p + c) + fi - t,
    }
}

/// The residual's Jacobian in (rotation perturbation w, c, t): d(exp(w) R p)/dw = -[R p]x.
fn jacobian(mount: Mount, pair: &PointPair, rot: &Matrix3<f64>) -> nalgebra::SMatrix<f64, 3, 9> {
    let ri = pair.base_from_tcp.rotation.to_rotation_matrix().into_inner();
    let skew = -(rot * pair.target_in_camera.coords).cross_matrix();
    let mut j = nalgebra::SMatrix::<f64, 3, 9>::zeros();
    match mount {
        Mount::EyeToHand => {
            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew);
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
            j.fixed_view_mut::<3, 3>(0, 6).copy_from(&(-ri));
        }
        Mount::EyeInHand => {
            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(ri * skew));
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&ri);
            j.fixed_view_mut::<3, 3>(0, 6).copy_from(&(-Matrix3::identity()));
        }
    }
    j
}

/// Solves for the camera's pose and the target's position; see the module doc.
pub fn solve_points(mount: Mount, pairs: &[PointPair]) -> Result<PointsResult, PointsError> {
    if pairs.len() < 6 {
        return Err(PointsError::TooFewPoses(pairs.len()));
    }
    for (i, p) in pairs.iter().enumerate() {
        let iso = &p.base_from_tcp;
        if !iso.translation.vector.iter().chain(iso.rotation.coords.iter()).chain(p.target_in_camera.coords.iter()).all(|v| v.is_finite()) {
            return Err(PointsError::NonFinite(i));
        }
    }
    // The relaxed linear problem: unknowns vec(R) (column-major), c, t.
    let n = pairs.len();
    let mut a = DMatrix::zeros(3 * n, 15);
    let mut b = DVector::zeros(3 * n);
    for (i, pair) in pairs.iter().enumerate() {
        let (ri, fi) = (pair.base_from_tcp.rotation.to_rotation_matrix().into_inner(), pair.base_from_tcp.translation.vector);
        let p = pair.target_in_camera.coords;
        let (left, target_block, rhs) = match mount {
            Mount::EyeToHand => (Matrix3::identity(), -ri, fi),
            Mount::EyeInHand => (ri, -Matrix3::identity(), -fi),
        };
        for col in 0..3 {
            a.view_mut((3 * i, 3 * col), (3, 3)).copy_from(&(left * p[col]));
        }
        a.view_mut((3 * i, 9), (3, 3)).copy_from(&left);
        a.view_mut((3 * i, 12), (3, 3)).copy_from(&target_block);
        b.rows_mut(3 * i, 3).copy_from(&rhs);
    }
    let svd = a.clone().svd(true, true);
    let (smax, smin) = (svd.singular_values.max(), svd.singular_values.min());
    // NaN singular values count as degenerate too.
    if smin.is_nan() || smin <= 1e-9 * smax {
        return Err(PointsError::Degenerate);
    }
    let x = svd.solve(&b, 1e-12).map_err(|_| PointsError::Degenerate)?;
    let relaxed = Matrix3::from_column_slice(&x.as_slice()[0..9]);
    // The nearest rotation.
    let s = relaxed.svd(true, true);
    let (u, vt) = (s.u.ok_or(PointsError::Degenerate)?, s.v_t.ok_or(PointsError::Degenerate)?);
    let mut d = Matrix3::identity();
    d[(2, 2)] = (u * vt).determinant().signum();
    let mut rot = u * d * vt;
    let mut c = Vector3::new(x[9], x[10], x[11]);
    let mut t = Vector3::new(x[12], x[13], x[14]);
    // Gauss-Newton on (rotation perturbation, c, t).
    for _ in 0..20 {
        let mut jtj = nalgebra::SMatrix::<f64, 9, 9>::zeros();
        let mut jtr = nalgebra::SVector::<f64, 9>::zeros();
        for pair in pairs {
            let res = residual(mount, pair, &rot, &c, &t);
            let j = jacobian(mount, pair, &rot);
            jtj += j.transpose() * j;
            jtr += j.transpose() * res;
        }
        let Some(step) = jtj.try_inverse().map(|inv| inv * jtr) else { return Err(PointsError::Degenerate) };
        let w = Vector3::new(step[0], step[1], step[2]);
        rot = Rotation3::new(-w).into_inner() * rot;
        c -= Vector3::new(step[3], step[4], step[5]);
        t -= Vector3::new(step[6], step[7], step[8]);
        if step.norm() < 1e-12 {
            break;
        }
    }
    let residuals_m: Vec<f64> = pairs.iter().map(|p| residual(mount, p, &rot, &c, &t).norm()).collect();
    if !(rot.iter().chain(c.iter()).chain(t.iter()).chain(residuals_m.iter()).all(|v| v.is_finite())) {
        return Err(PointsError::NotFinite);
    }
    // The covariance sigma^2 (J^T J)^-1 at the solution, sigma from the residuals.
    let mut jtj = nalgebra::SMatrix::<f64, 9, 9>::zeros();
    for pair in pairs {
        jtj += jacobian(mount, pair, &rot).transpose() * jacobian(mount, pair, &rot);
    }
    let dof = (3 * n).saturating_sub(9).max(1) as f64;
    let sigma2 = residuals_m.iter().map(|r| r * r).sum::<f64>() / dof;
    let cov = jtj.try_inverse().ok_or(PointsError::Degenerate)? * sigma2;
    let rotation_sigma_rad = (0..3).map(|i| cov[(i, i)]).fold(0.0, f64::max).sqrt();
    let translation_sigma_m = (3..6).map(|i| cov[(i, i)]).fold(0.0, f64::max).sqrt();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
    Ok(PointsResult {
        transform: Isometry3::from_parts(Translation3::from(c), rotation),
        target: Point3::from(t),
        residuals_m,
        translation_sigma_m,
        rotation_sigma_rad,
    })
}

/// Poses more than this (the captures of a session) are refused before anything is solved.
pub const MAX_POINT_POSES: usize = 2000;

/// `condex calibrate hand-eye --points FILE`: the input (`condex calibrate capture` writes it).
///
/// ```toml
/// mount = "eye-to-hand"     # or "eye-in-hand"
/// diameter_m = 0.04         # the sphere's, for the record
/// [[pairs]]
/// base_from_tcp = { translation_m = [0.5, 0.0, 0.3], rotation_xyzw = [1.0, 0.0, 0.0, 0.0] }
/// target_in_camera_m = [0.01, -0.02, 0.55]
/// ```
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointsFile {
    pub mount: Mount,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter_m: Option<f64>,
    pub pairs: Vec<PointPairToml>,
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointPairToml {
    pub base_from_tcp: crate::PoseToml,
    pub target_in_camera_m: [f64; 3],
}

impl PointsFile {
    /// Parses and checks the pairs; errors name the file and the pair.
    pub fn parse(text: &str, path: &std::path::Path) -> Result<(Mount, Vec<PointPair>), crate::CalibrationError> {
        let raw: PointsFile =
            toml::from_str(text).map_err(|e| crate::CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        let field = |i: usize, name: &str, message: String| crate::CalibrationError::Field {
            path: path.to_owned(),
            field: format!("pairs[{i}].{name}"),
            message,
        };
        if raw.pairs.len() > MAX_POINT_POSES {
            return Err(crate::CalibrationError::Field {
                path: path.to_owned(),
                field: "pairs".into(),
                message: format!("{} pairs: at most {MAX_POINT_POSES}", raw.pairs.len()),
            });
        }
        let pairs = raw
            .pairs
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let base_from_tcp = p.base_from_tcp.to_isometry().map_err(|m| field(i, "base_from_tcp", m))?;
                let [x, y, z] = p.target_in_camera_m;
                if !(x.is_finite() && y.is_finite() && z.is_finite()) || z <= 0.0 || z > 10.0 {
                    return Err(field(
                        i,
                        "target_in_camera_m",
                        format!("{:?} is not a point in front of the camera within 10 m", p.target_in_camera_m),
                    ));
                }
                Ok(PointPair { base_from_tcp, target_in_camera: Point3::new(x, y, z) })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((raw.mount, pairs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, Normal};

    const K: CameraIntrinsics = CameraIntrinsics { width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 319.5, cy: 239.5 };

    /// A depth image of a table plane at `table_z` with a sphere (center `c`, radius `r`) in
    /// front of it, by ray casting, with Gaussian noise of `sigma_m` on each reading.
    fn render(c: Vector3<f64>, r: f64, table_z: f64, sigma_m: f64, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma_m.max(1e-12)).unwrap();
        let mut out = vec![0f32; 640 * 480];
        for y in 0..480 {
            for x in 0..640 {
                let d = Vector3::new((x as f64 - K.cx) / K.fx, (y as f64 - K.cy) / K.fy, 1.0);
                // Ray p = s d: |s d - c|^2 = r^2.
                let (a, b, cc) = (d.norm_squared(), -2.0 * d.dot(&c), c.norm_squared() - r * r);
                let disc = b * b - 4.0 * a * cc;
                let z = if disc >= 0.0 { (-b - disc.sqrt()) / (2.0 * a) } else { table_z };
                out[y * 640 + x] = (z + noise.sample(&mut rng)) as f32;
            }
        }
        out
    }

    #[test]
    fn a_sphere_in_front_of_a_table_is_found_within_a_millimeter() {
        let truth = Vector3::new(0.05, -0.03, 0.55);
        let img = render(truth, 0.02, 0.8, 0.0005, 7);
        let found = find_sphere(&img, &K, &SphereSearch::new(0.04)).unwrap();
        assert!((found.center_in_camera.coords - truth).norm() < 0.001, "{found:?}");
        assert!(found.inliers > 500, "{found:?}");
        assert!((found.fitted_radius_m - 0.02).abs() < 0.002, "{found:?}");
    }

    #[test]
    fn a_sphere_partly_hidden_behind_a_finger_is_still_found() {
        let truth = Vector3::new(-0.02, 0.04, 0.6);
        let mut img = render(truth, 0.02, 0.8, 0.0005, 9);
        // A 12 mm finger 5 cm in front of the sphere's left third.
        let (u, v) = ((truth.x * K.fx / truth.z + K.cx) as usize, (truth.y * K.fy / truth.z + K.cy) as usize);
        for y in v - 40..v + 40 {
            for x in u - 25..u - 8 {
                img[y * 640 + x] = 0.55;
            }
        }
        let found = find_sphere(&img, &K, &SphereSearch::new(0.04)).unwrap();
        assert!((found.center_in_camera.coords - truth).norm() < 0.0015, "{found:?}");
    }

    #[test]
    fn no_sphere_a_wrong_diameter_and_too_few_points_are_errors() {
        let flat = vec![0.8f32; 640 * 480];
        assert!(matches!(find_sphere(&flat, &K, &SphereSearch::new(0.04)), Err(SphereError::NotFound { .. })));
        // A 60 mm sphere searched for as a 40 mm one.
        let big = render(Vector3::new(0.0, 0.0, 0.5), 0.03, 0.8, 0.0003, 3);
        let e = find_sphere(&big, &K, &SphereSearch::new(0.04)).unwrap_err();
        assert!(matches!(e, SphereError::NotFound { .. } | SphereError::WrongRadius { .. }), "{e:?}");
        let empty = vec![0f32; 640 * 480];
        assert_eq!(find_sphere(&empty, &K, &SphereSearch::new(0.04)), Err(SphereError::TooFewPoints { valid: 0 }));
    }

    fn random_tcp(rng: &mut impl rand::Rng) -> Isometry3<f64> {
        // Around a point 0.5 m in front of the base, pointing down, tilted up to 30 deg.
        let tilt = Vector3::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), rng.random_range(-1.5..1.5));
        let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        Isometry3::from_parts(
            Translation3::new(0.5 + rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15), 0.25 + rng.random_range(-0.1..0.1)),
            UnitQuaternion::new(tilt) * down,
        )
    }

    fn check_recovers(mount: Mount) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.001).unwrap();
        let camera = Isometry3::new(Vector3::new(0.55, 0.02, 0.62), Vector3::new(3.1, 0.05, -0.03));
        let target = Vector3::new(0.003, -0.002, 0.06);
        let pairs: Vec<PointPair> = (0..20)
            .map(|_| {
                let tcp = random_tcp(&mut rng);
                let in_base = match mount {
                    Mount::EyeToHand => tcp * Point3::from(target),
                    Mount::EyeInHand => Point3::new(0.5, 0.0, 0.02),
                };
                let base_from_camera = match mount {
                    Mount::EyeToHand => camera,
                    Mount::EyeInHand => tcp * camera,
                };
                let mut seen = base_from_camera.inverse() * in_base;
                seen.coords += Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng));
                PointPair { base_from_tcp: tcp, target_in_camera: seen }
            })
            .collect();
        let r = solve_points(mount, &pairs).unwrap();
        r.check(0.005).unwrap();
        let d = camera.inverse() * r.transform;
        assert!(d.rotation.angle().to_degrees() < 0.5, "{mount:?}: {} deg off", d.rotation.angle().to_degrees());
        assert!(d.translation.vector.norm() < 0.003, "{mount:?}: {} m off", d.translation.vector.norm());
        assert!(r.rms_m() < 0.003 && r.residuals_m.len() == 20, "{:?}", r.residuals_m);
    }

    #[test]
    fn eye_to_hand_recovers_the_camera_and_the_target_offset_under_noise() {
        check_recovers(Mount::EyeToHand);
    }

    #[test]
    fn eye_in_hand_recovers_the_camera_under_noise() {
        // The camera on the TCP: camera pose relative to the TCP, looking along it.
        check_recovers(Mount::EyeInHand);
    }

    #[test]
    fn poses_turning_about_one_axis_only_are_refused_as_uncertain() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let camera = Isometry3::new(Vector3::new(0.55, 0.02, 0.62), Vector3::new(3.1, 0.05, -0.03));
        let target = Vector3::new(0.003, -0.002, 0.06);
        let noise = Normal::new(0.0, 0.0005).unwrap();
        let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let pairs: Vec<PointPair> = (0..16)
            .map(|i| {
                // Turns about the vertical alone, with a 1 mrad jitter.
                let jitter = Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), 0.0) * 2.0;
                let r = UnitQuaternion::new(jitter) * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2 * i as f64) * down;
                let tcp = Isometry3::from_parts(Translation3::new(0.45 + 0.01 * i as f64, 0.02 * (i % 4) as f64, 0.3), r);
                let mut seen = camera.inverse() * (tcp * Point3::from(target));
                seen.coords += Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng));
                PointPair { base_from_tcp: tcp, target_in_camera: seen }
            })
            .collect();
        let e = solve_points(Mount::EyeToHand, &pairs).and_then(|r| r.check(0.005)).unwrap_err();
        assert!(matches!(e, PointsError::Uncertain { .. } | PointsError::Degenerate), "{e:?}");
    }

    #[test]
    fn of_two_balls_the_one_of_the_given_size_is_found() {
        let truth = Vector3::new(0.05, 0.0, 0.55);
        let img = render(truth, 0.02, 0.8, 0.0003, 4);
        // A 22 mm-radius ball 8 cm beside it, drawn over the image.
        let other = render(Vector3::new(-0.03, 0.0, 0.55), 0.022, 0.8, 0.0003, 5);
        let both: Vec<f32> = img.iter().zip(&other).map(|(a, b)| a.min(*b)).collect();
        let found = find_sphere(&both, &K, &SphereSearch::new(0.04)).unwrap();
        assert!((found.center_in_camera.coords - truth).norm() < 0.0015, "{found:?}");
    }

    #[test]
    fn too_few_or_degenerate_poses_are_refused() {
        let tcp = Isometry3::translation(0.5, 0.0, 0.3);
        let pair = PointPair { base_from_tcp: tcp, target_in_camera: Point3::new(0.0, 0.0, 0.5) };
        assert_eq!(solve_points(Mount::EyeToHand, &[pair; 3]), Err(PointsError::TooFewPoses(3)));
        // Translations only, one orientation: the target offset and the camera cannot be told apart.
        let pairs: Vec<PointPair> = (0..10)
            .map(|i| {
                let t = Isometry3::translation(0.4 + 0.02 * i as f64, 0.01 * (i % 3) as f64, 0.3 + 0.01 * (i % 4) as f64);
                PointPair { base_from_tcp: t, target_in_camera: Point3::new(0.02 * i as f64, 0.01 * (i % 3) as f64, 0.5) }
            })
            .collect();
        assert_eq!(solve_points(Mount::EyeToHand, &pairs), Err(PointsError::Degenerate));
        let mut bad = pairs.clone();
        bad[2].target_in_camera.x = f64::NAN;
        assert_eq!(solve_points(Mount::EyeToHand, &bad), Err(PointsError::NonFinite(2)));
    }
}
