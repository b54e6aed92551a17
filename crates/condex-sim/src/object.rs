//! The in-memory object: rigid parts, each with its own shape, pose, density and friction.
//!
//! Objects are single rigid bodies made of several parts; the object frame has z up with
//! z = 0 at the object's lowest point, so an object placed at the world origin rests on the
//! table. Lengths in meters, densities in kg/m^3.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Which of the paper's two datasets an object belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetKind {
    Letters,
    Bottles,
}

impl DatasetKind {
    pub fn name(self) -> &'static str {
        match self {
            DatasetKind::Letters => "letters",
            DatasetKind::Bottles => "bottles",
        }
    }
    /// The file format each dataset is written in: URDF for Letters, MJCF for Bottles.
    pub fn file_extension(self) -> &'static str {
        match self {
            DatasetKind::Letters => "urdf",
            DatasetKind::Bottles => "xml",
        }
    }
}

impl std::str::FromStr for DatasetKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "letters" => Ok(Self::Letters),
            "bottles" => Ok(Self::Bottles),
            other => Err(format!("unknown dataset `{other}`: use `letters` or `bottles`")),
        }
    }
}

/// A part's geometry, in the part's own frame. Cylinders and capsules have their axis
/// along the part's local z (as in URDF and MJCF).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum PartShape {
    Box { half_extents_m: [f64; 3] },
    Cylinder { radius_m: f64, half_length_m: f64 },
    Capsule { radius_m: f64, half_length_m: f64 },
}

impl PartShape {
    pub fn volume_m3(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            PartShape::Box { half_extents_m: [x, y, z] } => 8.0 * x * y * z,
            PartShape::Cylinder { radius_m: r, half_length_m: h } => PI * r * r * 2.0 * h,
            PartShape::Capsule { radius_m: r, half_length_m: h } => PI * r * r * 2.0 * h + 4.0 / 3.0 * PI * r * r * r,
        }
    }

    /// Inertia tensor about the part's center, in the part frame, for unit mass.
    pub fn unit_inertia(&self) -> Matrix3<f64> {
        match *self {
            PartShape::Box { half_extents_m: [x, y, z] } => {
                let (a, b, c) = ((2.0 * x).powi(2), (2.0 * y).powi(2), (2.0 * z).powi(2));
                Matrix3::from_diagonal(&(Vector3::new(b + c, a + c, a + b) / 12.0))
            }
            PartShape::Cylinder { radius_m: r, half_length_m: h } => {
                let l = 2.0 * h;
                let side = (3.0 * r * r + l * l) / 12.0;
                Matrix3::from_diagonal(&Vector3::new(side, side, r * r / 2.0))
            }
            PartShape::Capsule { radius_m: r, half_length_m: h } => {
                // Cylinder plus two hemispheres, mass split by volume.
                use std::f64::consts::PI;
                let vc = PI * r * r * 2.0 * h;
                let vs = 4.0 / 3.0 * PI * r * r * r;
                let (mc, ms) = (vc / (vc + vs), vs / (vc + vs));
                let l = 2.0 * h;
                let axial = mc * r * r / 2.0 + ms * 2.0 * r * r / 5.0;
                // Hemisphere about its own center of mass, shifted to the capsule center.
                let hemi_com = h + 3.0 * r / 8.0;
                let side = mc * (3.0 * r * r + l * l) / 12.0 + ms * (83.0 / 320.0 * r * r + hemi_com * hemi_com);
                Matrix3::from_diagonal(&Vector3::new(side, side, axial))
            }
        }
    }

    /// Checks sizes; the error names the bad field.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0 && v < 10.0;
        let bad = match *self {
            PartShape::Box { half_extents_m } => !half_extents_m.iter().all(|&v| ok(v)),
            PartShape::Cylinder { radius_m, half_length_m } | PartShape::Capsule { radius_m, half_length_m } => {
                !(ok(radius_m) && ok(half_length_m))
            }
        };
        if bad { Err(format!("sizes must be finite, positive and below 10 m: {self:?}")) } else { Ok(()) }
    }
}

/// Inertia of `shape` about its center, part frame, unit mass.
pub(crate) fn unit_inertia_of(shape: &PartShape) -> Matrix3<f64> {
    shape.unit_inertia()
}

/// One rigid part of an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Part {
    pub name: String,
    pub shape: PartShape,
    pub object_from_part: Isometry3<f64>,
    pub density_kg_m3: f64,
    /// Coulomb friction coefficient of the part's surface.
    pub friction: f64,
}

impl Part {
    pub fn mass_kg(&self) -> f64 {
        self.density_kg_m3 * self.shape.volume_m3()
    }
}

/// The farthest a part may sit from its object's origin, m: tabletop objects are smaller.
pub const MAX_PART_OFFSET_M: f64 = 1.0;

/// An object instance of a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectModel {
    /// Unique within its dataset, e.g. `letters-L-0042`.
    pub name: String,
    pub dataset: DatasetKind,
    pub category: String,
    pub instance: u32,
    /// The seed this instance was generated from.
    pub seed: u64,
    pub parts: Vec<Part>,
}

/// Total mass, center of mass and inertia (about the center of mass, object frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MassProperties {
    pub mass_kg: f64,
    pub center_of_mass_m: Point3<f64>,
    pub inertia_kg_m2: Matrix3<f64>,
}

impl ObjectModel {
    pub fn mass_properties(&self) -> MassProperties {
        let mass_kg: f64 = self.parts.iter().map(Part::mass_kg).sum();
        let com = self.parts.iter().fold(Vector3::zeros(), |acc, p| acc + p.object_from_part.translation.vector * p.mass_kg()) / mass_kg;
        let mut inertia = Matrix3::zeros();
        for p in &self.parts {
            let m = p.mass_kg();
            let r = p.object_from_part.rotation.to_rotation_matrix();
            let local = r.matrix() * p.shape.unit_inertia() * r.matrix().transpose() * m;
            let d = p.object_from_part.translation.vector - com;
            inertia += local + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * m;
        }
        MassProperties { mass_kg, center_of_mass_m: Point3::from(com), inertia_kg_m2: inertia }
    }

    /// The same shape with uniform density (same total mass) and one friction coefficient
    /// (the volume-weighted mean): the "homogeneous" variant of an object.
    pub fn homogenized(&self) -> ObjectModel {
        let volume: f64 = self.parts.iter().map(|p| p.shape.volume_m3()).sum();
        let mass: f64 = self.parts.iter().map(Part::mass_kg).sum();
        let friction = self.parts.iter().map(|p| p.friction * p.shape.volume_m3()).sum::<f64>() / volume;
        let mut out = self.clone();
        for p in &mut out.parts {
            p.density_kg_m3 = mass / volume;
            p.friction = friction;
        }
        out
    }

    /// Checks every part; the error names the part and field.
    pub fn validate(&self) -> Result<(), String> {
        if self.parts.is_empty() {
            return Err(format!("object `{}` has no parts", self.name));
        }
        for p in &self.parts {
            p.shape.validate().map_err(|m| format!("part `{}` shape: {m}", p.name))?;
            if !(p.density_kg_m3.is_finite() && p.density_kg_m3 > 0.0 && p.density_kg_m3 < 50_000.0) {
                return Err(format!("part `{}` density {} kg/m^3 is not in (0, 50000)", p.name, p.density_kg_m3));
            }
            if !(p.friction.is_finite() && (0.0..=5.0).contains(&p.friction)) {
                return Err(format!("part `{}` friction {} is not in [0, 5]", p.name, p.friction));
            }
            let t = p.object_from_part.translation.vector;
            if !(t.iter().all(|v| v.is_finite()) && t.norm() <= MAX_PART_OFFSET_M) {
                return Err(format!(
                    "part `{}` position {:?} m is not within {MAX_PART_OFFSET_M} m of the object's origin (meters, not millimeters?)",
                    p.name,
                    t.as_slice()
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(name: &str, x: f64, density: f64, friction: f64) -> Part {
        Part {
            name: name.into(),
            shape: PartShape::Box { half_extents_m: [0.01; 3] },
            object_from_part: Isometry3::translation(x, 0.0, 0.01),
            density_kg_m3: density,
            friction,
        }
    }

    fn two_cubes() -> ObjectModel {
        ObjectModel {
            name: "t".into(),
            dataset: DatasetKind::Letters,
            category: "I".into(),
            instance: 0,
            seed: 0,
            parts: vec![cube("a", -0.01, 1000.0, 0.2), cube("b", 0.01, 3000.0, 0.6)],
        }
    }

    #[test]
    fn center_of_mass_moves_toward_the_dense_part() {
        let m = two_cubes().mass_properties();
        assert!((m.mass_kg - 8e-6 * 4000.0).abs() < 1e-12);
        assert!((m.center_of_mass_m.x - 0.005).abs() < 1e-12);
    }

    #[test]
    fn inertia_uses_the_parallel_axis_theorem() {
        let mut o = two_cubes();
        o.parts[1].density_kg_m3 = 1000.0;
        let m = o.mass_properties();
        // Two 8 g cubes: own inertia 2 * m * (a^2 + a^2) / 12 plus 2 * m * d^2 about y.
        let (mc, a, d) = (0.008, 0.02, 0.01);
        let iyy = 2.0 * mc * (a * a + a * a) / 12.0 + 2.0 * mc * d * d;
        assert!((m.inertia_kg_m2[(1, 1)] - iyy).abs() < 1e-12);
    }

    #[test]
    fn homogenized_keeps_mass_and_centers_the_com() {
        let o = two_cubes();
        let h = o.homogenized();
        let (mo, mh) = (o.mass_properties(), h.mass_properties());
        assert!((mo.mass_kg - mh.mass_kg).abs() < 1e-15);
        assert!(mh.center_of_mass_m.x.abs() < 1e-15);
        assert!(h.parts.iter().all(|p| (p.friction - 0.4).abs() < 1e-12));
    }

    #[test]
    fn capsule_inertia_is_between_cylinder_bounds() {
        let cap = PartShape::Capsule { radius_m: 0.02, half_length_m: 0.05 }.unit_inertia();
        let cyl = PartShape::Cylinder { radius_m: 0.02, half_length_m: 0.05 }.unit_inertia();
        let long = PartShape::Cylinder { radius_m: 0.02, half_length_m: 0.07 }.unit_inertia();
        assert!(cap[(0, 0)] > cyl[(0, 0)] && cap[(0, 0)] < long[(0, 0)]);
    }
}
