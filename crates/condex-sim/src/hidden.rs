//! The hidden physics one grasp meets, recomputed from the object file and the settled scene:
//! the object's mass, its center of mass relative to the grasp (the lever the lift and the
//! shake twist the grasp with), and the part each finger presses on (its friction and
//! density). No network ever sees these; they are ground truth for analysing what a
//! grasp's outcome depends on and what a few trials on an object can reveal of it.

use crate::{ObjectModel, PartShape, SettledObject};
use condex_grasp::WorldGrasp;
use nalgebra::{Point3, Vector3};

/// The part one finger presses on: the part nearest the contact point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPart {
    /// Index into the object's parts.
    pub part: usize,
    pub friction: f64,
    pub density_kg_m3: f64,
    /// Distance from the contact point to that part's surface (0 inside it).
    pub distance_m: f64,
}

/// What one grasp meets of an object's hidden physics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspPhysics {
    pub mass_kg: f64,
    /// Center of mass minus grasp center, horizontally across the closing axis: the lever
    /// arm gravity twists the grasp about that axis with.
    pub com_across_m: f64,
    /// ... along the closing axis, from finger one toward finger two.
    pub com_along_m: f64,
    /// ... vertically (positive: the center of mass is above the fingertips).
    pub com_above_m: f64,
    /// The parts under finger one (at center - axis x width/2) and finger two.
    pub contacts: [ContactPart; 2],
}

impl PartShape {
    /// Distance from `p` (in the part's frame) to the shape's surface; 0 inside it.
    pub fn distance_m(&self, p: &Point3<f64>) -> f64 {
        match *self {
            PartShape::Box { half_extents_m: [x, y, z] } => {
                let outside = Vector3::new((p.x.abs() - x).max(0.0), (p.y.abs() - y).max(0.0), (p.z.abs() - z).max(0.0));
                outside.norm()
            }
            PartShape::Cylinder { radius_m, half_length_m } => {
                let radial = (p.x.hypot(p.y) - radius_m).max(0.0);
                let axial = (p.z.abs() - half_length_m).max(0.0);
                radial.hypot(axial)
            }
            PartShape::Capsule { radius_m, half_length_m } => {
                let on_axis = Point3::new(0.0, 0.0, p.z.clamp(-half_length_m, half_length_m));
                ((p - on_axis).norm() - radius_m).max(0.0)
            }
        }
    }
}

/// The hidden physics `grasp` meets on `object` settled as `settled` (the object the scene
/// was settled from; its parts give the contacts).
pub fn grasp_physics(object: &ObjectModel, settled: &SettledObject, grasp: &WorldGrasp) -> GraspPhysics {
    let com = settled.center_of_mass_in_world();
    let axis = grasp.axis_in_world.into_inner();
    let across = Vector3::z().cross(&axis);
    let d = com - grasp.center_in_world;
    let contact = |sign: f64| -> ContactPart {
        let point_in_world = grasp.center_in_world + axis * (sign * grasp.width_m / 2.0);
        let mut best: Option<ContactPart> = None;
        for (i, part) in object.parts.iter().enumerate() {
            let world_from_part = settled.world_from_object * part.object_from_part;
            let distance_m = part.shape.distance_m(&world_from_part.inverse_transform_point(&point_in_world));
            if best.is_none_or(|b| distance_m < b.distance_m) {
                best = Some(ContactPart { part: i, friction: part.friction, density_kg_m3: part.density_kg_m3, distance_m });
            }
        }
        best.expect("an object has parts")
    };
    GraspPhysics {
        mass_kg: settled.mass_kg(),
        com_across_m: d.dot(&across),
        com_along_m: d.dot(&axis),
        com_above_m: d.z,
        contacts: [contact(-1.0), contact(1.0)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Part;
    use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion};

    #[test]
    fn distances_to_each_shape() {
        let b = PartShape::Box { half_extents_m: [0.01, 0.02, 0.03] };
        assert_eq!(b.distance_m(&Point3::new(0.0, 0.0, 0.0)), 0.0);
        assert!((b.distance_m(&Point3::new(0.04, 0.0, 0.0)) - 0.03).abs() < 1e-12);
        assert!((b.distance_m(&Point3::new(0.04, 0.06, 0.0)) - 0.05).abs() < 1e-12);
        let c = PartShape::Cylinder { radius_m: 0.01, half_length_m: 0.05 };
        assert!((c.distance_m(&Point3::new(0.0, 0.03, 0.0)) - 0.02).abs() < 1e-12);
        assert!((c.distance_m(&Point3::new(0.0, 0.0, 0.07)) - 0.02).abs() < 1e-12);
        let s = PartShape::Capsule { radius_m: 0.01, half_length_m: 0.05 };
        assert!((s.distance_m(&Point3::new(0.0, 0.0, 0.08)) - 0.02).abs() < 1e-12);
        assert_eq!(s.distance_m(&Point3::new(0.0, 0.005, 0.055)), 0.0);
    }

    #[test]
    fn a_grasp_on_a_two_cube_bar_meets_its_parts_and_lever() {
        // Two 2 cm cubes along x, the right one 9x denser: the center of mass sits 0.8 cm
        // right of the joint. A grasp at the joint closing along y has that lever across its
        // axis; one closing along x, 4 cm wide, presses one finger on each cube.
        let cube = |x: f64, density: f64, friction: f64| Part {
            name: format!("c{x}"),
            shape: PartShape::Box { half_extents_m: [0.01; 3] },
            object_from_part: Isometry3::translation(x, 0.0, 0.01),
            density_kg_m3: density,
            friction,
        };
        let object = ObjectModel {
            name: "bar".into(),
            dataset: crate::DatasetKind::Letters,
            category: "I".into(),
            instance: 0,
            seed: 1,
            parts: vec![cube(-0.01, 1000.0, 0.2), cube(0.01, 9000.0, 1.2)],
        };
        let config = crate::SimConfig::default();
        let mut sim = crate::GraspSimulator::new(&config);
        let settled = sim.settle(&object, &Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), UnitQuaternion::identity()));
        let across_x =
            WorldGrasp { center_in_world: Point3::new(0.0, 0.0, 0.01), axis_in_world: Unit::new_normalize(Vector3::y()), width_m: 0.02 };
        let g = grasp_physics(&object, &settled, &across_x);
        assert!((g.mass_kg - 0.08).abs() < 1e-3, "{g:?}");
        // across = z x y = -x: the heavy right cube puts the center of mass at -0.008 across.
        assert!((g.com_across_m + 0.008).abs() < 1e-3, "{g:?}");
        assert!(g.com_along_m.abs() < 1e-3 && g.com_above_m.abs() < 1e-3, "{g:?}");
        let along_x =
            WorldGrasp { center_in_world: Point3::new(0.0, 0.0, 0.01), axis_in_world: Unit::new_normalize(Vector3::x()), width_m: 0.04 };
        let g = grasp_physics(&object, &settled, &along_x);
        assert_eq!((g.contacts[0].part, g.contacts[1].part), (0, 1));
        assert_eq!((g.contacts[0].friction, g.contacts[1].friction), (0.2, 1.2));
        assert!(g.contacts.iter().all(|c| c.distance_m < 1e-3), "{g:?}");
        assert!((g.com_along_m - 0.008).abs() < 1e-3, "{g:?}");

        // The same bar turned 90 degrees and moved (its heavy cube now at +y), grasped at the
        // joint along the diagonal: the lever splits evenly across and along, and each
        // finger, 4.1 mm off its cube's corner, still finds the nearer cube.
        let placed = Isometry3::from_parts(
            Translation3::new(0.1, 0.05, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let settled = sim.settle(&object, &placed);
        let diagonal = WorldGrasp {
            center_in_world: Point3::new(0.1, 0.05, 0.01),
            axis_in_world: Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)),
            width_m: 0.04,
        };
        let g = grasp_physics(&object, &settled, &diagonal);
        let half = 0.008 / std::f64::consts::SQRT_2;
        assert!((g.com_across_m - half).abs() < 1e-3 && (g.com_along_m - half).abs() < 1e-3, "{g:?}");
        assert_eq!((g.contacts[0].part, g.contacts[1].part), (0, 1), "{g:?}");
        assert!(g.contacts.iter().all(|c| (c.distance_m - 0.0041).abs() < 1e-3), "{g:?}");
    }
}
