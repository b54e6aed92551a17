//! The depth camera renderer: the table plane plus triangle meshes of the object's parts,
//! rasterized into a z-buffer of metric depth (camera-frame z, meters). Perspective-correct
//! depth: 1/z is interpolated linearly in screen space. Pixels that see neither the table nor
//! an object read 0 (missing), as a real sensor reports them.

use crate::object::{ObjectModel, PartShape};
use condex_camera::{CameraIntrinsics, DepthImage};
use nalgebra::{Isometry3, Point3};

/// Half side of the square table, meters (the physics table is the same size).
pub const TABLE_HALF_M: f64 = 0.5;

/// A triangle mesh in some frame.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub vertices: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// A sphere of `radius` about the origin (a capsule of no length: 48 sides, 12 rings a
    /// half; its facets lie within 0.2% of the radius of the true sphere).
    pub fn sphere(radius: f64) -> Mesh {
        Self::round_mesh(radius, 0.0, 48, 12)
    }

    /// `other`, placed at `pose`, added to this mesh.
    pub fn append(&mut self, other: &Mesh, pose: &Isometry3<f64>) {
        self.push(other.clone(), pose);
    }

    fn push(&mut self, other: Mesh, pose: &Isometry3<f64>) {
        let base = self.vertices.len() as u32;
        self.vertices.extend(other.vertices.iter().map(|v| pose * v));
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    fn box_mesh(h: [f64; 3]) -> Mesh {
        let mut vertices = Vec::with_capacity(8);
        for i in 0..8 {
            let s = |bit: u32| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
            vertices.push(Point3::new(s(0) * h[0], s(1) * h[1], s(2) * h[2]));
        }
        // Faces as quads of corner indices (bit 0 = x, 1 = y, 2 = z).
        let quads = [[0, 2, 6, 4], [1, 5, 7, 3], [0, 4, 5, 1], [2, 3, 7, 6], [0, 1, 3, 2], [4, 6, 7, 5]];
        let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        Mesh { vertices, triangles }
    }

    /// A cylinder along z, `n` sides; `cap_radius` > 0 adds hemispherical caps (capsule).
    fn round_mesh(radius: f64, half_length: f64, n: u32, cap_rings: u32) -> Mesh {
        let mut m = Mesh::default();
        // Rings from the bottom pole to the top pole.
        let mut rings: Vec<(f64, f64)> = Vec::new(); // (z, ring radius)
        for k in 0..=cap_rings {
            let a = std::f64::consts::FRAC_PI_2 * (1.0 - k as f64 / cap_rings.max(1) as f64);
            if cap_rings > 0 {
                rings.push((-half_length - radius * a.sin(), radius * a.cos()));
            }
        }
        if cap_rings == 0 {
            rings.push((-half_length, radius));
        }
        for k in 0..=cap_rings {
            let a = std::f64::consts::FRAC_PI_2 * k as f64 / cap_rings.max(1) as f64;
            if cap_rings > 0 {
                rings.push((half_length + radius * a.sin(), radius * a.cos()));
            }
        }
        if cap_rings == 0 {
            rings.push((half_length, radius));
        }
        for &(z, r) in &rings {
            for i in 0..n {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                m.vertices.push(Point3::new(r * t.cos(), r * t.sin(), z));
            }
        }
        for ring in 0..rings.len() as u32 - 1 {
            for i in 0..n {
                let (a, b) = (ring * n + i, ring * n + (i + 1) % n);
                let (c, d) = (a + n, b + n);
                m.triangles.push([a, b, d]);
                m.triangles.push([a, d, c]);
            }
        }
        // End caps (fans); degenerate for capsules, harmless.
        let last = (rings.len() as u32 - 1) * n;
        for i in 1..n - 1 {
            m.triangles.push([0, i + 1, i]);
            m.triangles.push([last, last + i, last + i + 1]);
        }
        m
    }

    /// The mesh of a part shape in the part frame.
    pub fn of_shape(shape: &PartShape) -> Mesh {
        match *shape {
            PartShape::Box { half_extents_m } => Self::box_mesh(half_extents_m),
            PartShape::Cylinder { radius_m, half_length_m } => Self::round_mesh(radius_m, half_length_m, 32, 0),
            PartShape::Capsule { radius_m, half_length_m } => Self::round_mesh(radius_m, half_length_m, 24, 4),
        }
    }

    /// The mesh of a whole object in the object frame.
    pub fn of_object(object: &ObjectModel) -> Mesh {
        let mut m = Mesh::default();
        for p in &object.parts {
            m.push(Self::of_shape(&p.shape), &p.object_from_part);
        }
        m
    }

    /// This mesh moved by `pose`.
    pub fn transformed(&self, pose: &Isometry3<f64>) -> Mesh {
        let mut m = Mesh::default();
        m.push(self.clone(), pose);
        m
    }
}

/// Renders the table (z = 0 plane, |x|, |y| <= TABLE_HALF_M) and `meshes` (world frame).
pub fn render_depth(intrinsics: &CameraIntrinsics, world_from_camera: &Isometry3<f64>, meshes: &[&Mesh]) -> DepthImage {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut img = DepthImage::filled(w as u32, h as u32, 0.0);
    // The table plane, per pixel: ray d = ((u-cx)/fx, (v-cy)/fy, 1) in the camera frame.
    let r = world_from_camera.rotation.to_rotation_matrix();
    let origin = world_from_camera.translation.vector;
    let (ra, rb, rc) = (r.matrix().row(2)[0], r.matrix().row(2)[1], r.matrix().row(2)[2]);
    let (rxa, rxb, rxc) = (r.matrix().row(0)[0], r.matrix().row(0)[1], r.matrix().row(0)[2]);
    let (rya, ryb, ryc) = (r.matrix().row(1)[0], r.matrix().row(1)[1], r.matrix().row(1)[2]);
    // Each column's ray once; the pixel loop has no branch (it vectorizes) and does the
    // arithmetic of a pixel-by-pixel ray cast, in the same order.
    let dx_of: Vec<f64> = (0..w).map(|u| (u as f64 - intrinsics.cx) / intrinsics.fx).collect();
    for (v, row) in img.depth_m.chunks_exact_mut(w.max(1)).enumerate() {
        let dy = (v as f64 - intrinsics.cy) / intrinsics.fy;
        let (rb_dy, rxb_dy, ryb_dy) = (rb * dy, rxb * dy, ryb * dy);
        for (d, &dx) in row.iter_mut().zip(&dx_of) {
            let dz_world = ra * dx + rb_dy + rc;
            let t = -origin.z / dz_world; // camera-frame depth of the hit
            let x = origin.x + t * (rxa * dx + rxb_dy + rxc);
            let y = origin.y + t * (rya * dx + ryb_dy + ryc);
            let hit = (dz_world < -1e-9) & (t > 0.0) & (x.abs() <= TABLE_HALF_M) & (y.abs() <= TABLE_HALF_M);
            *d = if hit { t as f32 } else { *d };
        }
    }
    let camera_from_world = world_from_camera.inverse();
    for mesh in meshes {
        rasterize(&mut img, intrinsics, &camera_from_world, mesh);
    }
    img
}

const NEAR_M: f64 = 0.05;

fn rasterize(img: &mut DepthImage, k: &CameraIntrinsics, camera_from_world: &Isometry3<f64>, mesh: &Mesh) {
    let (w, h) = (img.width as i64, img.height as i64);
    let projected: Vec<(f64, f64, f64)> = mesh
        .vertices
        .iter()
        .map(|p| {
            let c = camera_from_world * p;
            (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy, c.z)
        })
        .collect();
    for t in &mesh.triangles {
        let [a, b, c] = [projected[t[0] as usize], projected[t[1] as usize], projected[t[2] as usize]];
        if a.2 < NEAR_M || b.2 < NEAR_M || c.2 < NEAR_M {
            continue; // objects never come that close to the camera
        }
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-12 {
            continue;
        }
        let min_u = a.0.min(b.0).min(c.0).ceil().max(0.0) as i64;
        let max_u = (a.0.max(b.0).max(c.0).floor() as i64).min(w - 1);
        let min_v = a.1.min(b.1).min(c.1).ceil().max(0.0) as i64;
        let max_v = (a.1.max(b.1).max(c.1).floor() as i64).min(h - 1);
        let (iza, izb, izc) = (1.0 / a.2, 1.0 / b.2, 1.0 / c.2);
        for v in min_v..=max_v {
            let py = v as f64;
            for u in min_u..=max_u {
                let px = u as f64;
                let w0 = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let w1 = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < -1e-9 || w1 < -1e-9 || w2 < -1e-9 {
                    continue;
                }
                let z = (1.0 / (w0 * iza + w1 * izb + w2 * izc)) as f32;
                let d = &mut img.depth_m[v as usize * w as usize + u as usize];
                if *d == 0.0 || z < *d {
                    *d = z;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_camera::CameraCalibration;
    use nalgebra::{Point2, Vector3};

    /// The table plane cast pixel by pixel, as defined.
    fn table_per_pixel(k: &CameraIntrinsics, world_from_camera: &Isometry3<f64>) -> Vec<f32> {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut depth_m = vec![0.0f32; w * h];
        let m = *world_from_camera.rotation.to_rotation_matrix().matrix();
        let o = world_from_camera.translation.vector;
        for v in 0..h {
            let dy = (v as f64 - k.cy) / k.fy;
            for u in 0..w {
                let dx = (u as f64 - k.cx) / k.fx;
                let dz_world = m[(2, 0)] * dx + m[(2, 1)] * dy + m[(2, 2)];
                if dz_world >= -1e-9 {
                    continue;
                }
                let t = -o.z / dz_world;
                let x = o.x + t * (m[(0, 0)] * dx + m[(0, 1)] * dy + m[(0, 2)]);
                let y = o.y + t * (m[(1, 0)] * dx + m[(1, 1)] * dy + m[(1, 2)]);
                if t > 0.0 && x.abs() <= TABLE_HALF_M && y.abs() <= TABLE_HALF_M {
                    depth_m[v * w + u] = t as f32;
                }
            }
        }
        depth_m
    }

    #[test]
    fn the_table_is_the_pixel_by_pixel_cast_bit_for_bit() {
        let k = CameraIntrinsics::realsense_640x480();
        let down = CameraCalibration::looking_down(0.6);
        // Tilted far enough that part of the view misses the table or looks above the horizon.
        for tilt in [0.0, 0.3, 0.9, 1.4, 1.7] {
            for height in [0.3, 0.6, 2.0] {
                let pose =
                    Isometry3::translation(0.1, -0.05, height - 0.6) * down * Isometry3::rotation(Vector3::new(tilt, 0.2 * tilt, 0.0));
                let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&render_depth(&k, &pose, &[]).depth_m), bits(&table_per_pixel(&k, &pose)), "tilt {tilt}, height {height}");
            }
        }
    }

    #[test]
    fn table_depth_is_the_camera_height_under_a_downward_camera() {
        let k = CameraIntrinsics::realsense_640x480();
        let pose = CameraCalibration::looking_down(0.6);
        let img = render_depth(&k, &pose, &[]);
        assert!(img.depth_m.iter().all(|&d| (d - 0.6).abs() < 1e-6));
    }

    #[test]
    fn a_box_top_renders_at_its_height_and_place() {
        let k = CameraIntrinsics::realsense_640x480();
        let pose = CameraCalibration::looking_down(0.6);
        // A 4 cm cube centered at (0.05, 0.02), top at z = 0.04.
        let cube = Mesh::of_shape(&PartShape::Box { half_extents_m: [0.02; 3] }).transformed(&Isometry3::translation(0.05, 0.02, 0.02));
        let img = render_depth(&k, &pose, &[&cube]);
        let center = k.project(&(pose.inverse() * Point3::new(0.05, 0.02, 0.04))).unwrap();
        let d = img.get(center.x.round() as i64, center.y.round() as i64).unwrap();
        assert!((d - 0.56).abs() < 1e-5, "top depth {d}");
        // Beyond the cube (x = 0.08: the ray passes its top edge at x = 0.075) the table is seen.
        let off = k.project(&(pose.inverse() * Point3::new(0.08, 0.02, 0.0))).unwrap();
        let d = img.get(off.x.round() as i64 + 1, off.y.round() as i64).unwrap();
        assert!((d - 0.6).abs() < 1e-5, "table depth {d}");
        // Deprojecting the top pixel lands on the cube's top face.
        let p = pose * k.deproject(&Point2::new(center.x.round(), center.y.round()), 0.56);
        assert!((p.x - 0.05).abs() < 0.001 && (p.z - 0.04).abs() < 1e-5);
    }

    #[test]
    fn a_lying_cylinder_is_rounded_in_depth() {
        let k = CameraIntrinsics::realsense_640x480();
        let pose = CameraCalibration::looking_down(0.6);
        let r = 0.03;
        let cyl = Mesh::of_shape(&PartShape::Cylinder { radius_m: r, half_length_m: 0.05 })
            .transformed(&Isometry3::new(Vector3::new(0.0, 0.0, r), Vector3::y() * std::f64::consts::FRAC_PI_2));
        let img = render_depth(&k, &pose, &[&cyl]);
        let top = img.get(320, 240).unwrap();
        assert!((top - (0.6 - 2.0 * r) as f32).abs() < 2e-4, "top {top}");
        // 2 cm off the axis (world y), the surface is lower: z = r + sqrt(r^2 - 0.02^2).
        let side = k.project(&(pose.inverse() * Point3::new(0.0, 0.02, 0.0))).unwrap();
        let d = img.sample_bilinear(side.x, side.y);
        let expected = 0.6 - (r + (r * r - 0.02f64 * 0.02).sqrt());
        assert!((d as f64 - expected).abs() < 0.003, "side {d} vs {expected}");
    }
}
