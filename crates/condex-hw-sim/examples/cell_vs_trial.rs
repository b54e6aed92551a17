//! Do the live cell's physics agree with the grasp trial's? The same grasps, executed twice:
//! as the offline physics trial (`condex collect`, `condex eval grasp`), and the way the cell
//! executes them: the ruckig pick through the simulated arm at 1 kHz with the trajectory
//! node's gripper commands, judged after the lift as arm-control judges it.
//!
//! `cargo run --release -p condex-hw-sim --example cell_vs_trial -- [OBJECTS] [GRASPS_PER_OBJECT]`
//!
//! Objects are the cell's (`sim_hw` defaults: Letters S0, G0, S1, ... placed as the cell
//! places them); grasps are random antipodal candidates on the cell camera's image. It prints
//! each grasp, then the table of (trial result, cell outcome) counts and how far the approach
//! moved the object before the fingers closed.
use condex_camera::CameraCalibration;
use condex_grasp::sample_antipodal;
use condex_hw::GripperSetpoint;
use condex_hw_sim::{SimCamera, SimHardware};
use condex_motion::{GraspMotionConfig, JointSample, Phase, Robot, plan_grasp};
use condex_sim::collect::Collector;
use condex_sim::{DatasetKind, GraspSimulator, SimConfig};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::collections::BTreeMap;

// The cell's defaults (config/cell.toml and the trajectory node).
const GRIPPER_SPEED_M_S: f64 = 0.1;
const GRASP_FORCE_N: f64 = 40.0;
const OPENING_MARGIN_M: f64 = 0.02;
const MIN_GRASP_WIDTH_M: f64 = 0.002;

fn arg(args: &[String], i: usize, name: &str, default: usize) -> usize {
    match args.get(i) {
        None => default,
        Some(s) => s.parse().unwrap_or_else(|_| {
            eprintln!("{name}: `{s}` is not a count");
            std::process::exit(2)
        }),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let objects = arg(&args, 1, "OBJECTS", 20);
    let per_object = arg(&args, 2, "GRASPS_PER_OBJECT", 8);
    let config = SimConfig::default();
    let max_rotation_rad = config.trial.max_tilt_deg.to_radians();
    let robot = Robot::panda();
    let world_from_base = Isometry3::translation(-0.55, 0.0, 0.0);
    let calibration = CameraCalibration::sim_default();
    let base_from_camera = world_from_base.inverse() * calibration.world_from_camera;
    let preferred_x = robot.fk(&robot.home()).rotation * Vector3::x();
    let motion = GraspMotionConfig::default();
    let mut sim = GraspSimulator::new(&config);
    let mut table = BTreeMap::<(String, &str), usize>::new();
    let mut pushed_mm = Vec::new();
    for n in 0..objects {
        let (category, instance) = (["S", "G"][n % 2], (n / 2) as u32);
        let set = condex_sim::objects::generate(DatasetKind::Letters, false, Some(instance + 1), 0, &config);
        let Some(object) = set.into_iter().map(|(o, _)| o).find(|o| o.category == category && o.instance == instance) else {
            eprintln!("no Letters {category} instance {instance}");
            std::process::exit(1)
        };
        let placement = Collector::placement(&object);
        let settled = sim.settle(&object, &placement);
        let mesh = condex_sim::render::Mesh::of_object(&object).transformed(&settled.world_from_object);
        let image = SimCamera::new(calibration.clone(), config.camera.noise, n as u64).render(Some(&mesh));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64);
        let mut grasps = sample_antipodal(&image, &calibration.intrinsics, &config.sampler, Some(&config.gripper.footprint()), &mut rng);
        grasps.shuffle(&mut rng);
        grasps.truncate(per_object);
        for grasp in grasps {
            let trial = sim.run_trial(&settled, &grasp.to_world(&calibration.intrinsics, &calibration.world_from_camera));
            let grasp_in_base = grasp.to_world(&calibration.intrinsics, &base_from_camera).tcp_pose(&preferred_x);
            let plan = match plan_grasp(&robot, &JointSample::at_rest(robot.home()), &grasp_in_base, &motion) {
                Ok(p) => p,
                Err(e) => {
                    println!("{}: no motion to the grasp: {e}", object.name);
                    continue;
                }
            };
            let mut hw = SimHardware::new(&config, robot.clone(), world_from_base, robot.home(), 0.001, 20);
            hw.set_object(&object, &placement);
            let start = hw.world().world_from_object().expect("an object is placed");
            let (mut t_ns, mut seq, mut last) = (0u64, 0u64, None);
            let mut outcome = "no outcome";
            for (phase, sample) in plan.samples() {
                if last != Some(phase) {
                    match last {
                        Some(Phase::Approach) => {
                            let now = hw.world().world_from_object().expect("an object is placed");
                            pushed_mm.push((now.translation.vector - start.translation.vector).norm() * 1e3);
                        }
                        Some(Phase::Lift) => {
                            let g = hw.gripper();
                            outcome = if !(g.object_detected && g.width_m >= MIN_GRASP_WIDTH_M) {
                                "not held"
                            } else if g.in_hand_rotation_rad > max_rotation_rad {
                                "turned in the hand"
                            } else {
                                "success"
                            };
                            break;
                        }
                        _ => {}
                    }
                    match phase {
                        Phase::ToPregrasp => hw.command_gripper(&GripperSetpoint::Move {
                            width_m: (grasp.width_m + OPENING_MARGIN_M).min(0.08),
                            speed_m_s: GRIPPER_SPEED_M_S,
                        }),
                        Phase::Close => hw.command_gripper(&GripperSetpoint::Grasp {
                            width_m: 0.0,
                            speed_m_s: GRIPPER_SPEED_M_S,
                            force_n: GRASP_FORCE_N,
                        }),
                        _ => {}
                    }
                    last = Some(phase);
                }
                t_ns += 1_000_000;
                seq += 1;
                hw.step(t_ns, Some(&condex_hw_sim::SimCommand { q: sample.q, stamp_ns: t_ns, seq }));
            }
            println!("{} width {:.1} mm: trial {:?}, cell {outcome}", object.name, grasp.width_m * 1e3, trial.result);
            *table.entry((format!("{:?}", trial.result), outcome)).or_default() += 1;
        }
    }
    println!("\n(trial result, cell outcome): count");
    for ((trial, cell), count) in &table {
        println!("{trial:>18}  {cell:<20} {count}");
    }
    let agree: usize = table.iter().filter(|((t, c), _)| (t == "Success") == (*c == "success")).map(|(_, n)| n).sum();
    let total: usize = table.values().sum();
    println!("success/failure agree on {agree} of {total} grasps");
    pushed_mm.sort_by(f64::total_cmp);
    if let (Some(median), Some(max)) = (pushed_mm.get(pushed_mm.len() / 2), pushed_mm.last()) {
        println!("the approach moved the object: median {median:.2} mm, max {max:.2} mm");
    }
}
