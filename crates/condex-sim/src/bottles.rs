//! The Bottles dataset: eight bottle shapes, each a stack of segments (cylinders, boxes and a
//! capsule tip) along the bottle axis, lying on its side on the table (axis along object x).
//! The main body is split into three parts so the mass distribution can vary along it. Each
//! variant is uniformly scaled and filled from one end: parts below the fill level are dense
//! with high friction (liquid, label), parts above light and slippery (empty plastic), so one
//! end is consistently denser. Which end is the dense one is drawn per variant, so the shape
//! alone does not give it away. Bodies are at most 6 cm across at scale 1 (7.2 cm at the
//! largest scale), so every body fits the Franka Hand's 8 cm stroke.

use crate::config::BottlesConfig;
use crate::object::{DatasetKind, ObjectModel, Part, PartShape};
use crate::seeds::uniform;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};

/// The shape names, in order.
pub const SHAPES: [&str; 8] = ["water", "wine", "soda", "flask", "jug", "vial", "sauce", "sports"];

/// A segment's cross-section; lengths along the axis are given beside it.
#[derive(Clone, Copy)]
enum Section {
    /// Radius.
    Cyl(f64),
    /// Half extents across the axis: horizontal, vertical.
    Box(f64, f64),
    /// Radius; the segment length includes the two caps.
    Capsule(f64),
}

impl Section {
    fn vertical_half(self) -> f64 {
        match self {
            Section::Cyl(r) | Section::Capsule(r) => r,
            Section::Box(_, hz) => hz,
        }
    }
}

/// (section, length along the axis, name) from the base to the mouth, at scale 1, meters.
fn segments(shape: &str) -> Option<Vec<(Section, f64, &'static str)>> {
    use Section::*;
    let body3 = |s: Section, len: f64| vec![(s, len / 3.0, "body0"), (s, len / 3.0, "body1"), (s, len / 3.0, "body2")];
    let mut v = match shape {
        "water" => body3(Cyl(0.03), 0.135),
        "wine" => body3(Cyl(0.03), 0.165),
        "soda" => {
            let mut v = body3(Cyl(0.029), 0.10);
            v.insert(2, (Cyl(0.025), 0.03, "waist"));
            v
        }
        "flask" => body3(Box(0.03, 0.018), 0.11),
        "jug" => body3(Box(0.029, 0.032), 0.12),
        "vial" => body3(Cyl(0.02), 0.105),
        "sauce" => body3(Cyl(0.028), 0.09),
        "sports" => {
            let mut v = body3(Cyl(0.03), 0.11);
            v.insert(2, (Cyl(0.025), 0.04, "waist"));
            v
        }
        _ => return None,
    };
    let tail: &[(Section, f64, &'static str)] = match shape {
        "water" => &[(Cyl(0.024), 0.02, "shoulder"), (Cyl(0.014), 0.025, "neck"), (Cyl(0.017), 0.015, "cap")],
        "wine" => &[(Cyl(0.026), 0.03, "shoulder"), (Cyl(0.0135), 0.085, "neck")],
        "soda" => &[(Cyl(0.02), 0.02, "shoulder"), (Cyl(0.012), 0.04, "neck")],
        "flask" => &[(Cyl(0.012), 0.03, "neck"), (Cyl(0.014), 0.012, "cap")],
        "jug" => &[(Cyl(0.02), 0.02, "neck"), (Cyl(0.022), 0.015, "cap")],
        "vial" => &[(Cyl(0.022), 0.02, "cap")],
        "sauce" => &[(Cyl(0.024), 0.02, "shoulder"), (Cyl(0.017), 0.02, "cone"), (Capsule(0.007), 0.024, "tip")],
        "sports" => &[(Cyl(0.022), 0.03, "cap")],
        _ => &[],
    };
    v.extend_from_slice(tail);
    Some(v)
}

/// One Bottles variant of `shape`, drawn from `rng` (seeded by the caller from `seed`).
pub fn generate<R: Rng + ?Sized>(shape: &str, instance: u32, seed: u64, config: &BottlesConfig, rng: &mut R) -> Option<ObjectModel> {
    let segs = segments(shape)?;
    let scale = uniform(rng, config.scale);
    let fill = uniform(rng, config.fill_fraction);
    let dense_at_base = rng.random_bool(0.5);
    let dense_density = uniform(rng, config.dense_density_kg_m3);
    let light_density = uniform(rng, config.light_density_kg_m3);
    let dense_friction = uniform(rng, config.dense_friction);
    let light_friction = uniform(rng, config.light_friction);

    let total: f64 = segs.iter().map(|s| s.1).sum::<f64>() * scale;
    let axis_height = segs.iter().map(|s| s.0.vertical_half()).fold(0.0, f64::max) * scale;
    // Cylinder and capsule axes are local z: turn them onto object x.
    let z_to_x = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
    let mut start = -total / 2.0;
    let mut parts = Vec::with_capacity(segs.len());
    for (section, len, name) in segs {
        let len = len * scale;
        let (a, b) = (start + total / 2.0, start + len + total / 2.0); // from the base
        // Fraction of this segment lying below the fill level, measured from the dense end.
        let (a, b) = if dense_at_base { (a, b) } else { (total - b, total - a) };
        let level = fill * total;
        let filled = ((level - a) / (b - a)).clamp(0.0, 1.0);
        let center = Translation3::new(start + len / 2.0, 0.0, axis_height);
        let (shape, rotation) = match section {
            Section::Cyl(r) => (PartShape::Cylinder { radius_m: r * scale, half_length_m: len / 2.0 }, z_to_x),
            Section::Capsule(r) => (PartShape::Capsule { radius_m: r * scale, half_length_m: (len / 2.0 - r * scale).max(1e-4) }, z_to_x),
            Section::Box(hy, hz) => (PartShape::Box { half_extents_m: [len / 2.0, hy * scale, hz * scale] }, UnitQuaternion::identity()),
        };
        parts.push(Part {
            name: name.to_owned(),
            shape,
            object_from_part: Isometry3::from_parts(center, rotation),
            density_kg_m3: light_density + (dense_density - light_density) * filled,
            friction: light_friction + (dense_friction - light_friction) * filled,
        });
        start += len;
    }
    Some(ObjectModel {
        name: format!("bottles-{shape}-{instance:04}"),
        dataset: DatasetKind::Bottles,
        category: shape.to_owned(),
        instance,
        seed,
        parts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use crate::seeds::rng_for;

    #[test]
    fn every_shape_generates_a_valid_bottle_resting_on_the_table() {
        let cfg = SimConfig::default().bottles;
        for (k, shape) in SHAPES.iter().enumerate() {
            let o = generate(shape, 0, k as u64, &cfg, &mut rng_for(k as u64, &[])).unwrap();
            o.validate().unwrap();
            let lowest = o
                .parts
                .iter()
                .map(|p| {
                    let half = match p.shape {
                        PartShape::Cylinder { radius_m, .. } | PartShape::Capsule { radius_m, .. } => radius_m,
                        PartShape::Box { half_extents_m, .. } => half_extents_m[2],
                    };
                    p.object_from_part.translation.z - half
                })
                .fold(f64::INFINITY, f64::min);
            assert!(lowest.abs() < 1e-12, "{shape} lowest point {lowest}");
        }
    }

    #[test]
    fn one_end_is_denser_and_grippier() {
        let cfg = SimConfig::default().bottles;
        for seed in 0..10 {
            let o = generate("water", 0, seed, &cfg, &mut rng_for(seed, &[])).unwrap();
            let com = o.mass_properties().center_of_mass_m;
            let geometric: f64 = o.homogenized().mass_properties().center_of_mass_m.x;
            let (first, last) = (&o.parts[0], o.parts.last().unwrap());
            let dense_first = first.density_kg_m3 > last.density_kg_m3;
            assert_eq!(dense_first, first.friction > last.friction, "density and friction go together");
            // The center of mass moves toward the dense end.
            assert_eq!(dense_first, com.x < geometric, "seed {seed}");
        }
    }
}
