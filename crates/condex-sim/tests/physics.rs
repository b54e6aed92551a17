//! The grasp trial: per-part physics changes outcomes, trials are deterministic and
//! independent of order, the physics sensitivity of Letters is at least 20%, and the image
//! grasps line up with the 3D grasps that are executed.

use condex_camera::{CameraCalibration, CameraIntrinsics};
use condex_grasp::{WorldGrasp, grasp_crop, sample_antipodal};
use condex_sim::collect::Collector;
use condex_sim::render::{Mesh, render_depth};
use condex_sim::{DatasetKind, GraspSimulator, ObjectModel, Part, PartShape, SimConfig, TrialResult};
use nalgebra::{Isometry3, Point3, Unit, Vector3};

/// Six 2.5 cm cubes in a row along y; optionally the last one heavy.
fn bar(heavy_far_end: bool) -> ObjectModel {
    let e = 0.025;
    let parts = (0..6)
        .map(|i| Part {
            name: format!("cube{i}"),
            shape: PartShape::Box { half_extents_m: [e / 2.0; 3] },
            object_from_part: Isometry3::translation(0.0, (i as f64 - 2.5) * e, e / 2.0),
            density_kg_m3: if heavy_far_end && i == 5 { 12000.0 } else { 600.0 },
            friction: 0.6,
        })
        .collect();
    ObjectModel { name: "bar".into(), dataset: DatasetKind::Letters, category: "I".into(), instance: 0, seed: 0, parts }
}

fn across_bar_at(y: f64) -> WorldGrasp {
    WorldGrasp { center_in_world: Point3::new(0.0, y, 0.008), axis_in_world: Unit::new_normalize(Vector3::x()), width_m: 0.025 }
}

#[test]
fn an_off_center_grasp_holds_a_uniform_bar_and_loses_one_with_a_heavy_far_end() {
    let cfg = SimConfig::default();
    let mut sim = GraspSimulator::new(&cfg);
    let heavy = bar(true);
    let uniform = heavy.homogenized();
    let (sh, su) = (sim.settle(&heavy, &Isometry3::identity()), sim.settle(&uniform, &Isometry3::identity()));
    assert!((sh.mass_kg() - su.mass_kg()).abs() < 1e-4, "same total mass");
    assert!(sh.center_of_mass_in_world().y > 0.03, "the heavy end pulls the center of mass");
    // A grasp 5 cm to the light side of the geometric center.
    let g = across_bar_at(-0.05);
    let (oh, ou) = (sim.run_trial(&sh, &g), sim.run_trial(&su, &g));
    assert_eq!(ou.result, TrialResult::Success, "uniform bar: {ou:?}");
    assert!(!oh.success(), "heavy far end: {oh:?}");
    assert!((ou.closed_gap_m - 0.025).abs() < 5e-4, "fingers stop at the cube faces: {}", ou.closed_gap_m);
    // Near the heavy end's center of mass the heavy bar is held.
    let near_com = across_bar_at(sh.center_of_mass_in_world().y);
    assert_eq!(sim.run_trial(&sh, &near_com).result, TrialResult::Success);
}

#[test]
fn grasps_into_the_table_or_onto_nothing_fail() {
    let cfg = SimConfig::default();
    let mut sim = GraspSimulator::new(&cfg);
    let s = sim.settle(&bar(false), &Isometry3::identity());
    let mut g = across_bar_at(0.0);
    g.center_in_world.z = -0.002;
    assert_eq!(sim.run_trial(&s, &g).result, TrialResult::ApproachCollision);
    let beside = WorldGrasp { center_in_world: Point3::new(0.2, 0.0, 0.008), ..g };
    assert_eq!(sim.run_trial(&s, &beside).result, TrialResult::Missed);
}

#[test]
fn trials_are_deterministic_and_independent_of_order() {
    let cfg = SimConfig::default();
    let mut sim = GraspSimulator::new(&cfg);
    let s = sim.settle(&bar(true), &Isometry3::identity());
    let grasps: Vec<WorldGrasp> = (0..6).map(|k| across_bar_at(-0.05 + 0.02 * k as f64)).collect();
    let forward: Vec<_> = grasps.iter().map(|g| sim.run_trial(&s, g)).collect();
    let backward: Vec<_> = grasps.iter().rev().map(|g| sim.run_trial(&s, g)).collect();
    let mut fresh = GraspSimulator::new(&cfg);
    let s2 = fresh.settle(&bar(true), &Isometry3::identity());
    let again: Vec<_> = grasps.iter().map(|g| fresh.run_trial(&s2, g)).collect();
    assert_eq!(forward, backward.into_iter().rev().collect::<Vec<_>>());
    assert_eq!(forward, again);
}

#[test]
fn collecting_an_object_twice_gives_the_same_trials() {
    let cfg = SimConfig::default();
    let (o, _) = condex_sim::objects::generate(DatasetKind::Letters, false, Some(1), 2, &cfg).remove(3);
    let k = CameraIntrinsics::realsense_640x480();
    let a = Collector::new(&cfg, k).collect(&o).unwrap();
    let b = Collector::new(&cfg, k).collect(&o).unwrap();
    assert_eq!(a.trials.len(), 30);
    assert_eq!(a.depth, b.depth);
    for (x, y) in a.trials.iter().zip(&b.trials) {
        assert_eq!(x.crop, y.crop);
        assert_eq!(x.outcome, y.outcome);
    }
}

/// The physics sensitivity check: on a sample of Letters objects, the same grasps on
/// the homogeneous twin (same shape and mass, mean friction) flip label at least 20% of the
/// time.
#[test]
fn letters_labels_depend_on_the_hidden_physics() {
    let cfg = SimConfig::default();
    let k = CameraIntrinsics::realsense_640x480();
    let mut c = Collector::new(&cfg, k);
    let objects = condex_sim::objects::generate(DatasetKind::Letters, false, Some(2), 21, &cfg);
    let (mut trials, mut flips, mut positives) = (0, 0, 0);
    for (o, _) in &objects {
        let t = c.collect(o).unwrap();
        let twin = c.rerun_homogeneous(o, &t).unwrap();
        for (a, b) in t.trials.iter().zip(&twin) {
            trials += 1;
            positives += a.outcome.success() as u32;
            flips += (a.outcome.success() != b.success()) as u32;
        }
    }
    let flip_rate = flips as f64 / trials as f64;
    let positive_rate = positives as f64 / trials as f64;
    eprintln!("{trials} trials on {} objects: flip rate {flip_rate:.3}, positive rate {positive_rate:.3}", objects.len());
    assert!(flip_rate >= 0.20, "flip rate {flip_rate:.3} < 0.20");
    assert!((0.35..=0.65).contains(&positive_rate), "positive rate {positive_rate:.3}");
}

/// A grasp sampled on the rendered image, deprojected and executed, lines up with the object:
/// its contacts sit on the box's sides, its fingertips below the top, and its crop shows the
/// box centered with the jaws' contact columns at the box edges.
#[test]
fn crops_line_up_with_the_executed_grasp() {
    let cfg = SimConfig::default();
    let k = CameraIntrinsics::realsense_640x480();
    let world_from_camera = CameraCalibration::looking_down(0.6);
    // A 3 x 10 x 2.5 cm box, rotated 30 degrees, off the image center.
    let half = [0.015, 0.05, 0.0125];
    let world_from_box = Isometry3::new(Vector3::new(0.04, -0.03, half[2]), Vector3::z() * std::f64::consts::FRAC_PI_6);
    let mesh = Mesh::of_shape(&PartShape::Box { half_extents_m: half }).transformed(&world_from_box);
    let depth = render_depth(&k, &world_from_camera, &[&mesh]);
    let mut rng = condex_sim::seeds::rng_for(5, &[]);
    let grasps = sample_antipodal(&depth, &k, &cfg.sampler, Some(&cfg.gripper.footprint()), &mut rng);
    assert!(grasps.len() >= 20, "{} candidates", grasps.len());
    let mut checked_crops = 0;
    for g in &grasps {
        let w = g.to_world(&k, &world_from_camera);
        let box_from_world = world_from_box.inverse();
        let axis = w.axis_in_world.into_inner();
        for sign in [-1.0, 1.0] {
            let contact = box_from_world * (w.center_in_world + axis * sign * w.width_m / 2.0);
            // On one of the box's side faces (within 2 mm), inside its extent along the face.
            // (3.5 mm: the silhouette is the box's top edge; the grasp center is deprojected at
            // the deeper gripper depth, which moves it outward by perspective, ~2 mm here.)
            let tol = 0.0035;
            let on_x = (contact.x.abs() - half[0]).abs() < tol && contact.y.abs() <= half[1] + tol;
            let on_y = (contact.y.abs() - half[1]).abs() < tol && contact.x.abs() <= half[0] + tol;
            assert!(on_x || on_y, "contact {contact:?} is not on the box's sides");
        }
        let tip_z = w.center_in_world.z;
        assert!(tip_z > 0.0 && tip_z < 2.0 * half[2], "fingertips at {tip_z}");
        // The crop: the box in the middle, the table beyond the contacts (away from the box's
        // ends, where the crop's center strip runs partly off the box).
        if (box_from_world * w.center_in_world).y.abs() > half[1] - 0.006 {
            continue;
        }
        checked_crops += 1;
        let crop = grasp_crop(&depth, g);
        let row = &crop[16 * 32..17 * 32];
        let top = 0.6 - 2.0 * half[2];
        assert!((row[15] as f64 - top).abs() < 0.002 && (row[16] as f64 - top).abs() < 0.002, "crop center {row:?}");
        let contact_col = g.width_m / 2.0 * k.fx / g.depth_m / 3.0; // crop pixels from the center
        let outside = (16.0 + contact_col + 2.0).round() as usize;
        if outside < 32 {
            assert!((row[outside] as f64 - 0.6).abs() < 0.002, "beyond the contact the table: {row:?}");
        }
        let inside = (16.0 + contact_col - 1.5).floor() as usize;
        assert!((row[inside] as f64 - top).abs() < 0.003, "inside the contact the box: {row:?}");
    }
    assert!(checked_crops >= 10, "{checked_crops} crops checked");
}
