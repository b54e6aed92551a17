//! The object against the table: a plane fit to the table pixels the calibration predicts,
//! the pixels standing above it, and the region of the image the grasp sampler needs.
//!
//! The calibration gives the table plane in the camera frame; a least-squares refit over
//! the pixels near it absorbs small calibration and depth-scale errors (a plane a few
//! millimeters off would otherwise mark the whole table as object or the object as table).

use crate::{AntipodalConfig, FingerFootprint, ImageGrasp, sample_antipodal};
use condex_camera::{CameraIntrinsics, DepthImage};
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Unit, Vector3};
use rand::Rng;

/// A plane `normal . p = offset_m` in the camera frame, normal pointing to the camera side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Unit<Vector3<f64>>,
    pub offset_m: f64,
}

impl Plane {
    /// The table top (world z = `table_z_m`, normal +z) seen from the camera.
    pub fn table_in_camera(world_from_camera: &Isometry3<f64>, table_z_m: f64) -> Self {
        let camera_from_world = world_from_camera.inverse();
        let normal = Unit::new_normalize(camera_from_world.rotation * Vector3::z());
        let on_table = camera_from_world * Point3::new(0.0, 0.0, table_z_m);
        Self { normal, offset_m: normal.dot(&on_table.coords) }
    }

    /// Signed height of a point above the plane, meters.
    pub fn height_m(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_m
    }
}

/// A pixel rectangle `[u0, u1) x [v0, v1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub u0: u32,
    pub v0: u32,
    pub u1: u32,
    pub v1: u32,
}

impl Roi {
    pub fn width(&self) -> u32 {
        self.u1 - self.u0
    }
    pub fn height(&self) -> u32 {
        self.v1 - self.v0
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    /// The refit table plane.
    pub table: Plane,
    /// RMS distance of the table pixels from the refit plane, meters.
    pub table_rms_m: f64,
    /// Pixels standing more than `min_height_m` above the table.
    pub object_pixels: usize,
    /// Their bounding box.
    pub object_box: Roi,
}

#[derive(Clone, Copy, Debug)]
pub struct SegmentConfig {
    /// Pixels within this distance of the calibrated plane seed the refit.
    pub table_band_m: f64,
    /// A pixel this far above the refit plane is object.
    pub min_height_m: f64,
    /// Every `stride`-th pixel in each direction takes part in the fit.
    pub stride: u32,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self { table_band_m: 0.01, min_height_m: 0.004, stride: 2 }
    }
}

/// Least-squares plane through points (the smallest-eigenvalue direction of their scatter),
/// its normal on the side of `toward`.
pub fn fit_plane(points: &[Point3<f64>], toward: &Vector3<f64>) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let scatter = points.iter().fold(Matrix3::zeros(), |a, p| {
        let d = p.coords - mean;
        a + d * d.transpose()
    });
    let eig = scatter.symmetric_eigen();
    let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut normal = eig.eigenvectors.column(i).into_owned();
    if !normal.iter().all(|v| v.is_finite()) || normal.norm() < 1e-9 {
        return None;
    }
    if normal.dot(toward) < 0.0 {
        normal = -normal;
    }
    let normal = Unit::new_normalize(normal);
    Some(Plane { normal, offset_m: normal.dot(&mean) })
}

/// Fits the table near `predicted` and finds the object standing on it. None when too few
/// pixels are table-like (a camera not looking at the table, a wrong calibration) or no
/// pixel stands above it (an empty table).
pub fn segment_object(
    image: &DepthImage,
    intrinsics: &CameraIntrinsics,
    predicted: &Plane,
    config: &SegmentConfig,
) -> Option<Segmentation> {
    let stride = config.stride.max(1) as usize;
    let (w, h) = (image.width as usize, image.height as usize);
    let point = |u: usize, v: usize| {
        let d = image.depth_m[v * w + u];
        (d > 0.0 && d.is_finite()).then(|| intrinsics.deproject(&Point2::new(u as f64, v as f64), d as f64))
    };
    let mut near = Vec::new();
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            if let Some(p) = point(u, v)
                && predicted.height_m(&p).abs() < config.table_band_m
            {
                near.push(p);
            }
        }
    }
    // At least a tenth of the sampled pixels: the table fills most of a grasping view.
    if near.len() < (w / stride) * (h / stride) / 10 {
        return None;
    }
    let table = fit_plane(&near, &predicted.normal)?;
    let table_rms_m = (near.iter().map(|p| table.height_m(p).powi(2)).sum::<f64>() / near.len() as f64).sqrt();
    let (mut u0, mut v0, mut u1, mut v1, mut count) = (usize::MAX, usize::MAX, 0, 0, 0);
    for v in 0..h {
        for u in 0..w {
            if let Some(p) = point(u, v)
                && table.height_m(&p) > config.min_height_m
            {
                count += 1;
                (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u + 1), v1.max(v + 1));
            }
        }
    }
    if count == 0 {
        return None;
    }
    let object_box = Roi { u0: u0 as u32, v0: v0 as u32, u1: u1 as u32, v1: v1 as u32 };
    Some(Segmentation { table, table_rms_m, object_pixels: count, object_box })
}

/// The size of the object standing on the table, independent of where on the table it stands
/// and how it is turned about the table's normal: the extents of its pixels along their two
/// principal axes in the table plane, and its height above the table (each the 2nd to 98th
/// percentile, so a few noisy pixels do not move it), and the area of its footprint (2 mm
/// cells of the table plane its pixels fall in: an "I" and an "O" of one bounding box differ). A real cell's planner tells "the same
/// object put back" from "another object" by it ([`ObjectShape::differs`]); two objects of
/// one shape (the same letter with other hidden physics) look the same to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectShape {
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
    pub area_m2: f64,
}

/// The footprint's cell size, m.
const FOOTPRINT_CELL_M: f64 = 0.002;

impl ObjectShape {
    /// The shape of the object `seg` found on `image`; `None` with fewer than 20 object pixels.
    pub fn of(image: &DepthImage, intrinsics: &CameraIntrinsics, seg: &Segmentation, config: &SegmentConfig) -> Option<Self> {
        let w = image.width as usize;
        let table = &seg.table;
        // Two orthonormal axes in the table plane.
        let n = table.normal.into_inner();
        let a = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = (a - n * n.dot(&a)).normalize();
        let e2 = n.cross(&e1);
        let mut points = Vec::with_capacity(seg.object_pixels);
        let mut heights = Vec::with_capacity(seg.object_pixels);
        for v in seg.object_box.v0 as usize..seg.object_box.v1 as usize {
            for u in seg.object_box.u0 as usize..seg.object_box.u1 as usize {
                let d = image.depth_m[v * w + u];
                if !(d > 0.0 && d.is_finite()) {
                    continue;
                }
                let p = intrinsics.deproject(&Point2::new(u as f64, v as f64), d as f64);
                let h = table.height_m(&p);
                if h > config.min_height_m {
                    points.push((e1.dot(&p.coords), e2.dot(&p.coords)));
                    heights.push(h);
                }
            }
        }
        if points.len() < 20 {
            return None;
        }
        // Principal axes of the footprint (the 2x2 scatter's eigenvectors).
        let count = points.len() as f64;
        let (mx, my) = points.iter().fold((0.0, 0.0), |(x, y), p| (x + p.0 / count, y + p.1 / count));
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for &(x, y) in &points {
            let (dx, dy) = (x - mx, y - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let (c, s) = (angle.cos(), angle.sin());
        let mut along: Vec<f64> = points.iter().map(|&(x, y)| c * (x - mx) + s * (y - my)).collect();
        let mut across: Vec<f64> = points.iter().map(|&(x, y)| -s * (x - mx) + c * (y - my)).collect();
        let spread = |values: &mut Vec<f64>| percentile(values, 0.98) - percentile(values, 0.02);
        let (l, wd) = (spread(&mut along), spread(&mut across));
        let cell = |x: f64| (x / FOOTPRINT_CELL_M).floor() as i64;
        let cells: std::collections::HashSet<(i64, i64)> = points.iter().map(|&(x, y)| (cell(x), cell(y))).collect();
        Some(Self {
            length_m: l.max(wd),
            width_m: l.min(wd),
            height_m: percentile(&mut heights, 0.98),
            area_m2: cells.len() as f64 * FOOTPRINT_CELL_M * FOOTPRINT_CELL_M,
        })
    }

    /// Whether `other` is another object: its length, width or height differs from this one's
    /// by more than `tolerance_m`, or its footprint's area by more than a band of that width
    /// around this one's outline (half its bounding box's perimeter times `tolerance_m`).
    pub fn differs(&self, other: &ObjectShape, tolerance_m: f64) -> bool {
        (self.length_m - other.length_m).abs() > tolerance_m
            || (self.width_m - other.width_m).abs() > tolerance_m
            || (self.height_m - other.height_m).abs() > tolerance_m
            || (self.area_m2 - other.area_m2).abs() > (self.length_m + self.width_m) * tolerance_m
    }
}

/// The `q` quantile of `values` (reordered in place; not empty).
fn percentile(values: &mut [f64], q: f64) -> f64 {
    let k = ((values.len() - 1) as f64 * q).round() as usize;
    *values.select_nth_unstable_by(k, f64::total_cmp).1
}

/// `roi` grown by `margin_px` on every side, clipped to the image.
pub fn grow(roi: &Roi, margin_px: u32, width: u32, height: u32) -> Roi {
    Roi {
        u0: roi.u0.saturating_sub(margin_px),
        v0: roi.v0.saturating_sub(margin_px),
        u1: (roi.u1 + margin_px).min(width),
        v1: (roi.v1 + margin_px).min(height),
    }
}

/// The antipodal sampler on the image region `roi` only (the object and enough table around
/// it for the fingers and the background checks), grasps in full-image pixels. The same
/// candidates as on the whole image when nothing outside `roi` has depth edges, at a
/// fraction of the cost.
pub fn sample_antipodal_in_roi<R: Rng + ?Sized>(
    image: &DepthImage,
    intrinsics: &CameraIntrinsics,
    roi: &Roi,
    config: &AntipodalConfig,
    fingers: Option<&FingerFootprint>,
    rng: &mut R,
) -> Vec<ImageGrasp> {
    let (rw, rh) = (roi.width(), roi.height());
    if rw < 3 || rh < 3 {
        return Vec::new();
    }
    let mut sub = DepthImage::filled(rw, rh, 0.0);
    for v in 0..rh {
        let src = ((roi.v0 + v) * image.width + roi.u0) as usize;
        sub.depth_m[(v * rw) as usize..((v + 1) * rw) as usize].copy_from_slice(&image.depth_m[src..src + rw as usize]);
    }
    let shifted =
        CameraIntrinsics { width: rw, height: rh, cx: intrinsics.cx - roi.u0 as f64, cy: intrinsics.cy - roi.v0 as f64, ..*intrinsics };
    let mut grasps = sample_antipodal(&sub, &shifted, config, fingers, rng);
    for g in &mut grasps {
        g.center_px[0] += roi.u0 as f64;
        g.center_px[1] += roi.v0 as f64;
    }
    grasps
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_camera::CameraCalibration;

    /// A flat table 0.6 m below a downward camera, with a 4 cm box 3 cm tall.
    fn scene() -> (DepthImage, CameraIntrinsics, Isometry3<f64>) {
        let k = CameraIntrinsics::realsense_640x480();
        let world_from_camera = CameraCalibration::looking_down(0.6);
        let mut img = DepthImage::filled(640, 480, 0.6);
        for v in 220..260 {
            for u in 300..341 {
                img.depth_m[v * 640 + u] = 0.57;
            }
        }
        (img, k, world_from_camera)
    }

    #[test]
    fn the_box_stands_out_of_the_table() {
        let (img, k, wfc) = scene();
        let predicted = Plane::table_in_camera(&wfc, 0.0);
        let s = segment_object(&img, &k, &predicted, &SegmentConfig::default()).unwrap();
        assert_eq!(s.object_box, Roi { u0: 300, v0: 220, u1: 341, v1: 260 });
        assert_eq!(s.object_pixels, 40 * 41);
        assert!(s.table_rms_m < 1e-6);
    }

    /// A `length` x `width` x `height` box on the table of [`scene`]'s camera, centered at
    /// (`x`, `y`) on the table and turned `yaw` about its normal (a ray cast per pixel).
    fn box_scene(length: f64, width: f64, height: f64, x: f64, y: f64, yaw: f64) -> DepthImage {
        footprint_scene(height, x, y, yaw, |a, b| a.abs() <= length / 2.0 && b.abs() <= width / 2.0)
    }

    /// An object of `height` whose footprint (in its own axes) is where `inside` holds.
    fn footprint_scene(height: f64, x: f64, y: f64, yaw: f64, inside: impl Fn(f64, f64) -> bool) -> DepthImage {
        let k = CameraIntrinsics::realsense_640x480();
        let mut img = DepthImage::filled(640, 480, 0.6);
        for v in 0..480 {
            for u in 0..640 {
                // The point of the box top this pixel sees (camera looking down, z = depth).
                let d = 0.6 - height;
                let p = k.deproject(&Point2::new(u as f64, v as f64), d);
                let (dx, dy) = (p.x - x, p.y - y);
                let (a, b) = (yaw.cos() * dx + yaw.sin() * dy, -yaw.sin() * dx + yaw.cos() * dy);
                if inside(a, b) {
                    img.depth_m[v * 640 + u] = d as f32;
                }
            }
        }
        img
    }

    fn shape(img: &DepthImage) -> ObjectShape {
        let (k, wfc) = (CameraIntrinsics::realsense_640x480(), CameraCalibration::looking_down(0.6));
        let config = SegmentConfig::default();
        let seg = segment_object(img, &k, &Plane::table_in_camera(&wfc, 0.0), &config).unwrap();
        ObjectShape::of(img, &k, &seg, &config).unwrap()
    }

    #[test]
    fn an_objects_shape_does_not_depend_on_where_it_stands_or_how_it_is_turned() {
        let here = shape(&box_scene(0.12, 0.05, 0.03, 0.0, 0.0, 0.0));
        // Within a few mm of the box (a 98 % spread of pixels 1 mm apart).
        assert!((here.length_m - 0.12).abs() < 0.005 && (here.width_m - 0.05).abs() < 0.005, "{here:?}");
        assert!((here.height_m - 0.03).abs() < 1e-3, "{here:?}");
        assert!((here.area_m2 - 0.12 * 0.05).abs() < 0.0006, "{here:?}");
        for (x, y, yaw) in [(0.06, -0.04, 0.0), (-0.05, 0.03, 0.7), (0.02, 0.05, 2.0)] {
            let there = shape(&box_scene(0.12, 0.05, 0.03, x, y, yaw));
            assert!(!here.differs(&there, 0.01), "moved to ({x}, {y}) and turned {yaw} rad: {here:?} vs {there:?}");
        }
        for other in [
            box_scene(0.09, 0.05, 0.03, 0.0, 0.0, 0.3),
            box_scene(0.12, 0.05, 0.05, 0.0, 0.0, 0.0),
            box_scene(0.12, 0.08, 0.03, 0.0, 0.0, 0.0),
        ] {
            let other = shape(&other);
            assert!(here.differs(&other, 0.01), "another box: {here:?} vs {other:?}");
        }
    }

    #[test]
    fn a_frame_and_a_plate_of_one_size_are_told_apart_by_their_footprint() {
        let plate = shape(&box_scene(0.10, 0.10, 0.02, 0.0, 0.0, 0.0));
        let frame =
            shape(&footprint_scene(0.02, 0.0, 0.0, 0.0, |a, b| a.abs() <= 0.05 && b.abs() <= 0.05 && (a.abs() > 0.03 || b.abs() > 0.03)));
        assert!((plate.length_m - frame.length_m).abs() < 0.005 && (plate.width_m - frame.width_m).abs() < 0.005);
        assert!(plate.differs(&frame, 0.01), "{plate:?} vs {frame:?}");
    }

    #[test]
    fn the_refit_absorbs_a_calibration_off_by_half_a_centimeter() {
        let (img, k, wfc) = scene();
        // The calibration puts the table 6 mm higher than it is: without the refit every
        // table pixel would sit 6 mm "below" and the box 24 mm above.
        let predicted = Plane::table_in_camera(&wfc, 0.006);
        let s = segment_object(&img, &k, &predicted, &SegmentConfig::default()).unwrap();
        assert!(s.table.height_m(&Point3::new(0.0, 0.0, 0.6)).abs() < 1e-6);
        assert_eq!(s.object_pixels, 40 * 41);
    }

    #[test]
    fn an_empty_table_or_a_wrong_calibration_finds_nothing() {
        let k = CameraIntrinsics::realsense_640x480();
        let wfc = CameraCalibration::looking_down(0.6);
        let empty = DepthImage::filled(640, 480, 0.6);
        assert!(segment_object(&empty, &k, &Plane::table_in_camera(&wfc, 0.0), &SegmentConfig::default()).is_none());
        let (img, _, _) = scene();
        let wrong = CameraCalibration::looking_down(1.2);
        assert!(segment_object(&img, &k, &Plane::table_in_camera(&wrong, 0.0), &SegmentConfig::default()).is_none());
    }

    #[test]
    fn sampling_the_region_gives_the_whole_image_candidates() {
        use rand::SeedableRng;
        let (img, k, wfc) = scene();
        let s = segment_object(&img, &k, &Plane::table_in_camera(&wfc, 0.0), &SegmentConfig::default()).unwrap();
        let config = crate::sampler::tests::config();
        let roi = grow(&s.object_box, 60, 640, 480);
        let whole = sample_antipodal(&img, &k, &config, None, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let part = sample_antipodal_in_roi(&img, &k, &roi, &config, None, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        assert!(!whole.is_empty());
        assert_eq!(whole.len(), part.len());
        for (a, b) in whole.iter().zip(&part) {
            assert!((a.center_px[0] - b.center_px[0]).abs() < 1e-9 && (a.center_px[1] - b.center_px[1]).abs() < 1e-9);
            assert_eq!((a.angle_rad, a.width_m, a.depth_m), (b.angle_rad, b.width_m, b.depth_m));
        }
    }

    #[test]
    fn fit_plane_recovers_a_tilted_plane() {
        let n = Vector3::new(0.1, -0.2, 1.0).normalize();
        let pts: Vec<Point3<f64>> = (0..50)
            .map(|i| {
                let (x, y) = ((i % 7) as f64 * 0.03, (i / 7) as f64 * 0.02);
                Point3::new(x, y, (0.5 - n.x * x - n.y * y) / n.z)
            })
            .collect();
        let p = fit_plane(&pts, &Vector3::z()).unwrap();
        assert!((p.normal.into_inner() - n).norm() < 1e-9, "{:?}", p.normal);
        assert!(pts.iter().all(|q| p.height_m(q).abs() < 1e-9));
    }
}
