//! `condex calibrate capture`: the hand-eye calibration with a sphere the depth camera sees,
//! run through the cell's own nodes.
//!
//! With `arm-control` and `camera-ingest` running (and no `trajectory` or `grasp-planner`, which
//! would command the arm too), it drives the arm through poses that keep the sphere in the
//! camera's view (chosen from the cell's current calibration, however rough: the sphere only
//! has to stay in the image), each a jerk-limited joint motion streamed to `arm-control` as
//! setpoint chunks (so every command still passes its limit enforcer). At each pose, once the
//! arm has stood still for `settle`, it finds the sphere in the newest metric frame
//! ([`condex_camera::target::find_sphere`]), pairs its center with the TCP pose the arm
//! measured, and finally solves the point-set registration
//! ([`condex_camera::target::solve_points`]). The cell's hand-eye calibration says which:
//! - **eye-to-hand** (a fixed camera, the sphere held by the hand): `base_from_camera`, with
//!   the sphere's place on the TCP as a second unknown; the poses turn the sphere toward the
//!   camera;
//! - **eye-in-hand** (a wrist camera, the sphere fixed in the cell): `tcp_from_camera`, with
//!   the sphere's place in the base as a second unknown; the poses look at the sphere from
//!   around the view the arm starts at, where the camera must already see it (or give its
//!   rough place).

use crate::config::CellConfig;
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_camera::CameraCalibration;
use condex_camera::hand_eye::{CameraMount, HandEyeFile, Mount};
use condex_camera::target::{PointPair, PointsResult, SphereSearch, find_sphere, solve_points};
use condex_control::stream::Motion;
use condex_motion::{CONTROL_DT_S, JointSample, Phase, Robot, joint_motion};
use condex_msgs::{ArmMode, ArmState, DepthFrame, JointSetpoints, now_ns};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use std::time::{Duration, Instant};

/// What to capture.
#[derive(Clone, Debug)]
pub struct CaptureOptions {
    pub diameter_m: f64,
    /// Poses to visit (those whose sphere is found count).
    pub poses: usize,
    /// Eye-to-hand: where the sphere's center roughly is on the TCP, m (to aim the poses; it
    /// is solved for); absent: 5 cm along the TCP's z.
    pub center_in_tcp_guess_m: Option<[f64; 3]>,
    /// Eye-in-hand: where the fixed sphere's center roughly is in the base, m; absent: where
    /// the camera sees it at the arm's starting pose (by the current calibration).
    pub target_in_base_guess_m: Option<[f64; 3]>,
    /// How long the arm stands still before a frame is taken.
    pub settle: Duration,
    /// Frames per pose whose sphere centers are averaged (more than half must find it).
    pub frames_per_pose: usize,
    /// The sphere's distance from the camera, m: the poses stay within it.
    pub distance_m: (f64, f64),
    pub seed: u64,
    /// Move the arm (without it, the poses are planned and checked, and nothing moves).
    pub yes: bool,
}

impl CaptureOptions {
    pub fn new(diameter_m: f64, poses: usize) -> Self {
        CaptureOptions {
            diameter_m,
            poses,
            center_in_tcp_guess_m: None,
            target_in_base_guess_m: None,
            settle: Duration::from_millis(400),
            frames_per_pose: 3,
            distance_m: (0.30, 0.42),
            seed: 1,
            yes: false,
        }
    }
}

/// What came out.
#[derive(Clone, Debug)]
pub struct Capture {
    pub mount: Mount,
    pub pairs: Vec<PointPair>,
    pub result: PointsResult,
    /// The calibration the capture started from (`base_from_camera` or `tcp_from_camera`, as
    /// `result.transform`).
    pub initial: Isometry3<f64>,
    /// Poses visited whose sphere was not found, with why.
    pub skipped: Vec<String>,
}

/// Runs the capture on the cell of `config` (its bus namespace), printing progress through
/// `progress`.
pub fn run(config: &CellConfig, options: &CaptureOptions, progress: &mut dyn FnMut(&str)) -> Result<Capture> {
    if !(0.02..=0.3).contains(&options.diameter_m) {
        bail!("--diameter-m {} is outside 0.02..=0.3 m (a smaller sphere is too few pixels to fit)", options.diameter_m);
    }
    if !(6..=200).contains(&options.poses) {
        bail!("--poses {}: give 6 to 200 (15 or more recommended)", options.poses);
    }
    // The camera calibration must load (camera-ingest's frames carry its intrinsics).
    CameraCalibration::load(&config.calibration.camera)
        .with_context(|| format!("the camera calibration (field `calibration.camera` = {})", config.calibration.camera.display()))?;
    let hand_eye = HandEyeFile::load(&config.calibration.hand_eye)
        .with_context(|| format!("the hand-eye calibration (field `calibration.hand_eye` = {})", config.calibration.hand_eye.display()))?;
    let mount = hand_eye.mount_transform(&config.calibration.hand_eye)?;
    let (initial, kind) = match mount {
        CameraMount::EyeToHand { base_from_camera } => (base_from_camera, Mount::EyeToHand),
        CameraMount::EyeInHand { tcp_from_camera } => (tcp_from_camera, Mount::EyeInHand),
    };
    config.check_sim_camera_mount(&mount)?;
    if kind == Mount::EyeToHand && options.target_in_base_guess_m.is_some() {
        bail!(
            "the sphere's place in the base (--target-in-base-m) is for an eye-in-hand capture; {} is eye-to-hand (the sphere rides on the TCP: --center-in-tcp-m)",
            config.calibration.hand_eye.display()
        );
    }
    if kind == Mount::EyeInHand && options.center_in_tcp_guess_m.is_some() {
        bail!(
            "the sphere's place on the TCP (--center-in-tcp-m) is for an eye-to-hand capture; {} is eye-in-hand (the sphere stands fixed in the cell: --target-in-base-m)",
            config.calibration.hand_eye.display()
        );
    }
    if options.frames_per_pose == 0 {
        bail!("frames per pose: give at least 1");
    }
    let robot = config.robot.model.robot();
    let bus = Bus::open("calibrate-capture", &config.bus.namespace)?;
    let topics = Topics::default();
    let peers = bus.live_peers();
    let running = |node: &str| peers.iter().any(|p| p.ends_with(&format!("/{node}")));
    for node in ["trajectory", "grasp-planner"] {
        if running(node) {
            bail!(
                "the {node} node of cell {:?} is running: it would command the arm too; stop it (the capture needs arm-control and camera-ingest only)",
                config.bus.namespace
            );
        }
    }
    for node in ["arm-control", "camera-ingest"] {
        if !running(node) {
            bail!("the {node} node of cell {:?} is not running: start it first (`condex node {node} --config ...`)", config.bus.namespace);
        }
    }
    let arm = bus.subscriber::<ArmState>(&topics.arm_state)?;
    let frames = bus.subscriber::<DepthFrame>(&topics.depth)?;
    let mut setpoints = bus.publisher::<JointSetpoints>(&topics.setpoints, robot.frame_names().0)?;
    let first = wait_arm(&arm, Duration::from_secs(10))?;
    let table_z_in_base = (config.world_from_base().inverse() * Point3::origin()).z;
    let scale = config.trajectory.motion.joint_scale;
    let search = SphereSearch::new(options.diameter_m);
    let aim = match mount {
        CameraMount::EyeToHand { base_from_camera } => {
            let center_in_tcp = Vector3::from(options.center_in_tcp_guess_m.unwrap_or([0.0, 0.0, 0.05]));
            if center_in_tcp.norm() < 1e-6 {
                bail!("--center-in-tcp-m 0,0,0: give where the sphere is on the TCP (roughly), so the poses can turn it to the camera");
            }
            Aim::SphereOnTcp { base_from_camera, center_in_tcp }
        }
        CameraMount::EyeInHand { tcp_from_camera } => {
            let base_from_camera = first.tcp_in_base.to_isometry() * tcp_from_camera;
            let sphere_in_base = match options.target_in_base_guess_m {
                Some(p) => Point3::from(p),
                None => {
                    let p = locate_fixed_sphere(&arm, &frames, &search, options, first.resets, progress)?;
                    let b = base_from_camera * p;
                    progress(&format!(
                        "the sphere seen {:.3} m from the camera at the starting pose: at ({:.3}, {:.3}, {:.3}) m in the base by the current calibration",
                        p.coords.norm(),
                        b.x,
                        b.y,
                        b.z
                    ));
                    b
                }
            };
            Aim::CameraOnTcp { tcp_from_camera, sphere_in_base, start_base_from_camera: base_from_camera }
        }
    };
    let targets = plan_poses(&robot, &aim, table_z_in_base, options, &first.q_commanded, &scale)?;
    progress(&format!(
        "{} poses planned with the sphere in the camera's view, {:.2}-{:.2} m from it",
        targets.len(),
        options.distance_m.0,
        options.distance_m.1
    ));
    if !options.yes {
        bail!(
            "{} poses planned and checked; nothing moved: add --yes to drive the arm through them (keep the space around it clear)",
            targets.len()
        );
    }
    let mut pairs = Vec::new();
    let mut radii = Vec::new();
    let mut skipped = Vec::new();
    let resets = first.resets;
    for (i, q_target) in targets.iter().enumerate() {
        let state = wait_arm(&arm, Duration::from_secs(10))?;
        check_arm(&state, resets)?;
        move_to(&robot, config, &arm, &mut setpoints, &state, q_target, 2_000_000 + i as u64)?;
        let rest = wait_still(&arm, options.settle, resets)?;
        if let Some(j) = (0..7).find(|&j| (rest.q[j] - q_target[j]).abs() > 0.01) {
            bail!(
                "the arm stands {:.3} rad from pose {}'s joint {} after its motion: arm-control did not follow the capture's setpoints (see its log)",
                (rest.q[j] - q_target[j]).abs(),
                i + 1,
                j + 1
            );
        }
        let measured = measure_sphere(&frames, rest.header.stamp_ns, &search, options.frames_per_pose)?;
        let after = wait_arm(&arm, Duration::from_secs(2))?;
        check_arm(&after, resets)?;
        if !after.joints_still() {
            bail!("the arm moved while the frames of pose {} were taken: stopped", i + 1);
        }
        match measured {
            Ok(m) => {
                progress(&format!(
                    "pose {}/{}: sphere at ({:.4}, {:.4}, {:.4}) m in the camera, in {} of {} frames within {:.2} mm, {} points a frame",
                    i + 1,
                    targets.len(),
                    m.center.x,
                    m.center.y,
                    m.center.z,
                    m.frames,
                    options.frames_per_pose,
                    m.spread_m * 1e3,
                    m.inliers
                ));
                radii.extend(m.radii);
                pairs.push(PointPair { base_from_tcp: rest.tcp_in_base.to_isometry(), target_in_camera: m.center });
            }
            Err(why) => {
                progress(&format!("pose {}/{}: skipped: {why}", i + 1, targets.len()));
                skipped.push(format!("pose {}: {why}", i + 1));
            }
        }
    }
    if pairs.len() < 6 {
        bail!("the sphere was found at {} of {} poses (6 needed): {}", pairs.len(), targets.len(), skipped.join("; "));
    }
    // A wrong diameter moves every center along its ray by the same amount: into the
    // calibration, not the residuals.
    radii.sort_by(f64::total_cmp);
    let median = radii[radii.len() / 2];
    if (median - options.diameter_m / 2.0).abs() > 0.0005 {
        progress(&format!(
            "warning: the spheres fit a diameter of {:.4} m, not the {:.4} m given: an error of the diameter shifts the calibration along the camera's view; measure the sphere",
            2.0 * median,
            options.diameter_m
        ));
    }
    let result = solve_points(kind, &pairs)?;
    Ok(Capture { mount: kind, pairs, result, initial, skipped })
}

/// Where the capture aims its poses.
enum Aim {
    /// Eye-to-hand: the sphere on the TCP, turned toward the fixed camera.
    SphereOnTcp { base_from_camera: Isometry3<f64>, center_in_tcp: Vector3<f64> },
    /// Eye-in-hand: the camera on the TCP, looking at the fixed sphere from around the view the
    /// arm started at.
    CameraOnTcp { tcp_from_camera: Isometry3<f64>, sphere_in_base: Point3<f64>, start_base_from_camera: Isometry3<f64> },
}

impl Aim {
    /// A random TCP pose with the sphere `z` m in front of the camera, at (`x`, `y`) times `z`
    /// off its axis.
    fn sample(&self, rng: &mut impl RngExt, z: f64, x: f64, y: f64) -> Isometry3<f64> {
        let in_camera = Vector3::new(x * z, y * z, z);
        match self {
            Aim::SphereOnTcp { base_from_camera, center_in_tcp } => {
                let sphere = base_from_camera * Point3::from(in_camera);
                let camera_in_base = base_from_camera.translation.vector;
                // The TCP-to-sphere direction toward the camera, tilted up to 25 degrees, turned freely.
                let to_camera = (camera_in_base - sphere.coords).normalize();
                let tilt = random_tilt(rng, &to_camera, 25f64.to_radians());
                let to_sphere_in_tcp = center_in_tcp.normalize();
                let aim = UnitQuaternion::rotation_between(&to_sphere_in_tcp, &(tilt * to_camera)).unwrap_or_else(UnitQuaternion::identity);
                let spin = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(to_sphere_in_tcp), rng.random_range(-3.1..3.1));
                let rotation = aim * spin;
                Isometry3::from_parts(Translation3::from(sphere.coords - rotation * center_in_tcp), rotation)
            }
            Aim::CameraOnTcp { tcp_from_camera, sphere_in_base, start_base_from_camera } => {
                // The line of sight to the sphere: the start's, tilted up to 45 degrees.
                let start = start_base_from_camera;
                let start_sight = (sphere_in_base - start.translation.vector).coords.normalize();
                let sight = random_tilt(rng, &start_sight, 45f64.to_radians()) * start_sight;
                // The optical axis turned onto it from the start's, rolled up to 1.2 rad about
                // it, then turned so the sphere lies at `in_camera`.
                let axis = start.rotation * Vector3::z();
                let onto = UnitQuaternion::rotation_between(&axis, &sight).unwrap_or_else(UnitQuaternion::identity);
                let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-1.2..1.2));
                let off_axis = UnitQuaternion::rotation_between(&in_camera, &Vector3::z()).unwrap_or_else(UnitQuaternion::identity);
                let rotation = onto * start.rotation * roll * off_axis;
                let camera = sphere_in_base.coords - sight * in_camera.norm();
                Isometry3::from_parts(Translation3::from(camera), rotation) * tcp_from_camera.inverse()
            }
        }
    }

    /// Whether the arm at `q` keeps clear: the TCP, the flange and the sphere (eye-to-hand) or
    /// the camera (eye-in-hand) 5 cm above the table, and 15 cm from the camera (eye-to-hand)
    /// or 12 cm from the sphere (eye-in-hand).
    fn clear(&self, robot: &Robot, q: &condex_motion::Joints, table_z_in_base: f64) -> bool {
        let tcp = robot.fk(q);
        let (carried, keep_off, distance) = match self {
            Aim::SphereOnTcp { base_from_camera, center_in_tcp } => {
                ((tcp * Point3::from(*center_in_tcp)).coords, base_from_camera.translation.vector, 0.15)
            }
            Aim::CameraOnTcp { tcp_from_camera, sphere_in_base, .. } => {
                ((tcp * tcp_from_camera).translation.vector, sphere_in_base.coords, 0.12)
            }
        };
        let points = [tcp.translation.vector, robot.fk_flange(q).translation.vector, carried];
        points.iter().all(|p| p.z > table_z_in_base + 0.05 && (p - keep_off).norm() > distance)
    }
}

/// A rotation by a random angle up to `max_rad` about a random axis across `about`.
fn random_tilt(rng: &mut impl RngExt, about: &Vector3<f64>, max_rad: f64) -> UnitQuaternion<f64> {
    let random = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    about.cross(&random).try_normalize(1e-9).map_or(UnitQuaternion::identity(), |a| {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(a), rng.random_range(0.0..max_rad))
    })
}

/// The sphere seen in `n` successive frames taken at or after `after_ns`.
struct Measured {
    /// The mean of the centers that agree, in the camera.
    center: Point3<f64>,
    /// How many agree, and the farthest of them from the mean, m.
    frames: usize,
    spread_m: f64,
    /// Their fitted radii, m, and mean inliers.
    radii: Vec<f64>,
    inliers: usize,
}

/// The sphere in `n` successive frames, its centers that agree averaged (the depth noise that
/// changes from frame to frame averages out): those within 3 mm of the one most others agree
/// with, so a frame whose fit took another round surface does not count. Why not, when fewer
/// than half of them agree (the outer error is the bus's or the camera's).
fn measure_sphere(
    frames: &condex_bus::Subscriber<DepthFrame>,
    after_ns: u64,
    search: &SphereSearch,
    n: usize,
) -> Result<std::result::Result<Measured, String>> {
    let mut found = Vec::new();
    let mut stamp_ns = after_ns;
    let mut last_error = None;
    for _ in 0..n {
        let (k, depth, stamp) = wait_frame(frames, stamp_ns, Duration::from_secs(5))?;
        stamp_ns = stamp + 1;
        match find_sphere(&depth, &k, search) {
            Ok(f) => found.push(f),
            Err(e) => last_error = Some(e.to_string()),
        }
    }
    let near = |a: &Point3<f64>| found.iter().filter(|b| (b.center_in_camera - a).norm() <= 0.003).count();
    let agreed: Vec<_> = match found.iter().max_by_key(|f| near(&f.center_in_camera)) {
        Some(best) => found.iter().filter(|f| (f.center_in_camera - best.center_in_camera).norm() <= 0.003).collect(),
        None => Vec::new(),
    };
    if 2 * agreed.len() <= n {
        let others = if agreed.len() < found.len() {
            format!(", {} more elsewhere: something round beside it, or the camera or sphere moved", found.len() - agreed.len())
        } else {
            String::new()
        };
        return Ok(Err(format!(
            "the sphere found in {} of {n} frames{others}{}",
            agreed.len(),
            last_error.map(|e| format!(" ({e})")).unwrap_or_default()
        )));
    }
    let center = Point3::from(agreed.iter().map(|f| f.center_in_camera.coords).sum::<Vector3<f64>>() / agreed.len() as f64);
    Ok(Ok(Measured {
        center,
        frames: agreed.len(),
        spread_m: agreed.iter().map(|f| (f.center_in_camera - center).norm()).fold(0.0, f64::max),
        radii: agreed.iter().map(|f| f.fitted_radius_m).collect(),
        inliers: agreed.iter().map(|f| f.inliers).sum::<usize>() / agreed.len(),
    }))
}

/// Eye-in-hand: the sphere's center in the camera at the arm's starting pose, once the arm
/// has stood still for `settle`, measured as at every pose.
fn locate_fixed_sphere(
    arm: &condex_bus::Subscriber<ArmState>,
    frames: &condex_bus::Subscriber<DepthFrame>,
    search: &SphereSearch,
    options: &CaptureOptions,
    resets: u64,
    progress: &mut dyn FnMut(&str),
) -> Result<Point3<f64>> {
    let rest = wait_still(arm, options.settle, resets)?;
    let (near, far) = options.distance_m;
    let m = measure_sphere(frames, rest.header.stamp_ns, search, options.frames_per_pose)?.map_err(|why| {
        anyhow::anyhow!(
            "the wrist camera does not see the sphere at the arm's starting pose ({why}): move the arm so the camera sees it {near}-{far} m away, or give its rough place with --target-in-base-m X,Y,Z"
        )
    })?;
    let d = m.center.coords.norm();
    if !(near..=far).contains(&d) {
        progress(&format!(
            "warning: the sphere is {d:.3} m from the camera at the starting pose, outside the {near}-{far} m the poses keep: they may be hard to reach from here"
        ));
    }
    Ok(m.center)
}

/// Joint targets with the sphere in the camera's view (by the current calibration), at the
/// configured distance and spread over the image (see [`Aim::sample`]), each after the first
/// reachable near the previous pose (no joint more than 1 rad from it), 0.05 rad inside every
/// joint limit, and clear ([`Aim::clear`]) along the whole motion there.
fn plan_poses(
    robot: &Robot,
    aim: &Aim,
    table_z_in_base: f64,
    o: &CaptureOptions,
    q_now: &condex_motion::Joints,
    scale: &condex_motion::LimitScale,
) -> Result<Vec<condex_motion::Joints>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed);
    let limits = robot.limits();
    let ik = condex_motion::IkOptions { restarts: 0, ..Default::default() };
    let mut out: Vec<condex_motion::Joints> = Vec::new();
    let mut seed = *q_now;
    let mut refused = std::collections::BTreeMap::<&str, usize>::new();
    for _ in 0..o.poses * 200 {
        if out.len() == o.poses {
            break;
        }
        let z = rng.random_range(o.distance_m.0..o.distance_m.1);
        // Spread over most of the image (a 640x480 D435-like view is 0.52 of the distance
        // across from the axis, 0.39 up): a wide spread of points pins the rotation down.
        let (x, y) = (rng.random_range(-0.3..0.3), rng.random_range(-0.22..0.22));
        let tcp = aim.sample(&mut rng, z, x, y);
        // The first pose anywhere the arm reaches (its motion is checked like every other),
        // the next ones near the previous.
        let first = out.is_empty();
        let options = if first { condex_motion::IkOptions::default() } else { ik.clone() };
        let Ok(solution) = robot.ik_with(&tcp, &seed, &options) else {
            *refused.entry("unreachable").or_default() += 1;
            continue;
        };
        let q = solution.q;
        if !first && (0..7).any(|j| (q[j] - seed[j]).abs() > 1.0) {
            *refused.entry("more than 1 rad from the previous pose").or_default() += 1;
            continue;
        }
        if !(0..robot.dof()).all(|j| q[j] > limits.position_min[j] + 0.05 && q[j] < limits.position_max[j] - 0.05) {
            *refused.entry("near a joint limit").or_default() += 1;
            continue;
        }
        // The motion there, checked every 10 ms.
        let start = JointSample { q: seed, dq: [0.0; 7], ddq: [0.0; 7] };
        let Ok(samples) = joint_motion(robot, &start, &q, scale, CONTROL_DT_S) else {
            *refused.entry("no motion").or_default() += 1;
            continue;
        };
        if !samples.iter().step_by(10).all(|s| aim.clear(robot, &s.q, table_z_in_base)) {
            *refused
                .entry(match aim {
                    Aim::SphereOnTcp { .. } => "the motion passes near the table or the camera",
                    Aim::CameraOnTcp { .. } => "the motion passes near the table or the sphere",
                })
                .or_default() += 1;
            continue;
        }
        out.push(q);
        seed = q;
    }
    if out.len() < 6 {
        let check = match aim {
            Aim::SphereOnTcp { .. } => "check calibration.hand_eye (the camera's rough pose) and --center-in-tcp-m",
            Aim::CameraOnTcp { .. } => {
                "check calibration.hand_eye (the camera's rough place on the TCP) and the sphere's place (start with the camera seeing it from above, or give --target-in-base-m)"
            }
        };
        bail!(
            "only {} poses keep the sphere in view, within reach and clear of the table, the camera and the sphere (refused: {refused:?}): {check}",
            out.len()
        );
    }
    Ok(out)
}

fn wait_arm(arm: &condex_bus::Subscriber<ArmState>, timeout: Duration) -> Result<ArmState> {
    let started = Instant::now();
    loop {
        if let Some(s) = arm.latest()? {
            return Ok(*s);
        }
        if started.elapsed() > timeout {
            bail!("no arm state in {} s: is arm-control running on this cell's namespace?", timeout.as_secs());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A faulted, e-stopped or stopping arm, or one reset since the capture began, ends it.
fn check_arm(s: &ArmState, resets: u64) -> Result<()> {
    match ArmMode::from_code(s.mode) {
        Some(mode @ (ArmMode::Faulted | ArmMode::EStopped | ArmMode::Stopping)) => {
            bail!("the arm is {}: the capture stopped; clear it and start the capture again", mode.name())
        }
        _ if s.resets != resets => bail!("the arm was reset during the capture: the capture stopped; start it again"),
        _ => Ok(()),
    }
}

/// Sends one joint motion from where the arm is commanded to `q_target` (streamed, or whole
/// to an arm that takes it so), and waits for its end.
fn move_to(
    robot: &Robot,
    config: &CellConfig,
    arm: &condex_bus::Subscriber<ArmState>,
    setpoints: &mut condex_bus::Publisher<JointSetpoints>,
    state: &ArmState,
    q_target: &condex_motion::Joints,
    motion_id: u64,
) -> Result<()> {
    let start = JointSample { q: state.q_commanded, dq: [0.0; 7], ddq: [0.0; 7] };
    let samples = joint_motion(robot, &start, q_target, &config.trajectory.motion.joint_scale, CONTROL_DT_S)?;
    let dt_ns = (CONTROL_DT_S * 1e9) as u64;
    // An arm whose controller takes each motion whole gets all of it before its start, as
    // the trajectory node sends it (arm-control checks it whole); others get it streamed.
    let whole = config.hardware.arm.takes_whole_motions();
    let lead_ns = if whole { crate::nodes::trajectory::WHOLE_MOTION_LEAD_NS } else { 20_000_000 };
    let t0 = state.control_time_at(now_ns()) + lead_ns;
    let motion = Motion::from_samples(motion_id, Phase::Home, &samples, t0, dt_ns);
    let lookahead = (config.trajectory.lookahead_ms * 1_000_000 / dt_ns).max(1) as usize;
    let period = Duration::from_millis(config.trajectory.send_period_ms.max(1));
    let deadline = Instant::now() + Duration::from_secs_f64(samples.len() as f64 * CONTROL_DT_S + 10.0);
    if whole {
        for k in 0..motion.whole_chunks() {
            setpoints.send_with(|m| {
                motion.write_whole_chunk(k, m);
            })?;
            if (k + 1) % crate::nodes::trajectory::WHOLE_MOTION_CHUNKS_PER_STEP == 0 {
                std::thread::sleep(period);
            }
        }
    }
    loop {
        let s = wait_arm(arm, Duration::from_secs(2))?;
        let now = s.control_time_at(now_ns());
        if let Some(mode @ (ArmMode::Faulted | ArmMode::EStopped | ArmMode::Stopping)) = ArmMode::from_code(s.mode) {
            bail!("the arm went {} during the capture's motion: stopped", mode.name());
        }
        if motion.finished_at(now) {
            return Ok(());
        }
        if !whole {
            setpoints.send_with(|m| motion.write_chunk(now, lookahead, m))?;
        }
        if Instant::now() > deadline {
            bail!("the capture's motion did not end in time: is arm-control following setpoints?");
        }
        std::thread::sleep(period);
    }
}

/// Waits until the arm has stood still, idle, for `settle`; its state then.
fn wait_still(arm: &condex_bus::Subscriber<ArmState>, settle: Duration, resets: u64) -> Result<ArmState> {
    let started = Instant::now();
    let mut still_since: Option<Instant> = None;
    loop {
        let s = wait_arm(arm, Duration::from_secs(2))?;
        check_arm(&s, resets)?;
        let still = s.joints_still() && ArmMode::from_code(s.mode) == Some(ArmMode::Idle);
        match (still, still_since) {
            (true, Some(t)) if t.elapsed() >= settle => return Ok(s),
            (true, None) => still_since = Some(Instant::now()),
            (false, _) => still_since = None,
            _ => {}
        }
        if started.elapsed() > Duration::from_secs(20) {
            bail!("the arm did not come to rest in 20 s after the capture's motion");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The first metric frame taken at or after `after_ns`: its intrinsics (the camera's, as
/// camera-ingest sends them), depth and capture stamp.
fn wait_frame(
    frames: &condex_bus::Subscriber<DepthFrame>,
    after_ns: u64,
    timeout: Duration,
) -> Result<(condex_camera::CameraIntrinsics, Vec<f32>, u64)> {
    let started = Instant::now();
    loop {
        if let Some(f) = frames.latest()?
            && f.capture_stamp_ns >= after_ns
        {
            let [fx, fy, cx, cy] = f.intrinsics;
            let k = condex_camera::CameraIntrinsics { width: f.width, height: f.height, fx, fy, cx, cy };
            return Ok((k, f.pixels().to_vec(), f.capture_stamp_ns));
        }
        if started.elapsed() > timeout {
            bail!("no depth frame in {} s after the arm came to rest: is camera-ingest running?", timeout.as_secs());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
