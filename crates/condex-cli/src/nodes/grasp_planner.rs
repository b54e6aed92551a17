//! The `grasp-planner` node: the paper's method on the cell. On a fresh depth frame (the arm
//! at rest), it finds the object against the table plane the calibration predicts, samples
//! antipodal candidates on the object, crops and scores them with the online ConDex
//! adaptation state (or DexNet, a config switch), converts the best one to the robot base
//! frame through the hand-eye calibration and publishes a `GraspCommand`.
//!
//! Each `GraspOutcome` is added to the object's context in O(1) (one encoder pass and a
//! running mean), so after a failure the next grasp is chosen with what the failure taught.
//! After a success, or `max_attempts` failures, the next object starts with an empty context.
//! DexNet has no context: after a failure it takes its best candidate at least
//! `dexnet_exclusion_m` away from every failed grasp of the object, so the comparison is fair.

use super::{Housekeeping, NodeContext};
use anyhow::{Context, Result, bail};
use candle_core::Device;
use condex_bus::Publisher;
use condex_camera::{CameraCalibration, DepthImage};
use condex_grasp::{FingerFootprint, ImageGrasp, grasp_crop, sample_antipodal};
use condex_model::{AdaptationState, Method, Model};
use condex_motion::Robot;
use condex_msgs::{ArmMode, ArmState, DepthFrame, GraspCommand, GraspOutcome, Phase, Pose, now_ns};
use iceoryx2::prelude::CallbackProgression;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::SeedableRng;
use std::time::{Duration, Instant};

/// A scored candidate, in the camera image and in the robot base frame.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub grasp: ImageGrasp,
    pub crop: [f32; 1024],
    pub quality: f32,
    pub grasp_in_base: Isometry3<f64>,
}

/// Everything the planner decides with; no bus, so it is testable on its own.
pub struct Planner {
    pub model: Model,
    pub adaptation: AdaptationState,
    pub intrinsics: condex_camera::CameraIntrinsics,
    pub base_from_camera: Isometry3<f64>,
    pub sampler: condex_grasp::AntipodalConfig,
    pub fingers: FingerFootprint,
    /// The TCP x axis at home, in the base frame: of the two symmetric yaws of a grasp, the
    /// one closer to it keeps the wrist away from its limits.
    pub preferred_x_in_base: Vector3<f64>,
    pub failed_in_base: Vec<Point3<f64>>,
    pub dexnet_exclusion_m: f64,
    /// Milliseconds of the last `plan`: sampling, cropping, scoring.
    pub last_timing_ms: [f64; 3],
    rng: rand_chacha::ChaCha8Rng,
}

impl Planner {
    pub fn new(model: Model, calibration: &CameraCalibration, base_from_camera: Isometry3<f64>, sim: &condex_sim::SimConfig, candidates: usize, seed: u64) -> Result<Self> {
        let adaptation = AdaptationState::new(&model.net, &Device::Cpu)?;
        let robot = Robot::panda();
        let mut sampler = sim.sampler.clone();
        sampler.max_candidates = candidates;
        Ok(Self {
            model,
            adaptation,
            intrinsics: calibration.intrinsics,
            base_from_camera,
            sampler,
            fingers: condex_sim::collect::finger_footprint(sim),
            preferred_x_in_base: robot.fk(&robot.home()).rotation * Vector3::x(),
            failed_in_base: Vec::new(),
            dexnet_exclusion_m: 0.02,
            last_timing_ms: [0.0; 3],
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// A new object: forget its context.
    pub fn reset(&mut self) -> Result<()> {
        self.adaptation.reset()?;
        self.failed_in_base.clear();
        Ok(())
    }

    /// The executed grasp's result: context for ConDex, an excluded region for DexNet.
    pub fn add_outcome(&mut self, crop: &[f32], depth_m: f32, success: bool, grasp_in_base: Option<&Isometry3<f64>>) -> Result<()> {
        match self.model.net.method {
            Method::Condex => self.adaptation.add_trial(&self.model.net, crop, depth_m, success)?,
            Method::Dexnet => {
                if let (false, Some(g)) = (success, grasp_in_base) {
                    self.failed_in_base.push(Point3::from(g.translation.vector));
                }
            }
        }
        Ok(())
    }

    /// Candidates on `image`, scored, best first.
    pub fn plan(&mut self, image: &DepthImage) -> Result<Vec<Candidate>> {
        let t0 = Instant::now();
        let grasps = sample_antipodal(image, &self.intrinsics, &self.sampler, Some(&self.fingers), &mut self.rng);
        if grasps.is_empty() {
            return Ok(Vec::new());
        }
        let t1 = Instant::now();
        let crops: Vec<[f32; 1024]> = grasps.iter().map(|g| grasp_crop(image, g)).collect();
        let flat: Vec<f32> = crops.iter().flatten().copied().collect();
        let depths: Vec<f32> = grasps.iter().map(|g| g.depth_m as f32).collect();
        let t2 = Instant::now();
        let scores = self.adaptation.score(&self.model.net, &flat, &depths)?;
        self.last_timing_ms = [t1 - t0, t2 - t1, t2.elapsed()].map(|d| d.as_secs_f64() * 1e3);
        let mut out: Vec<Candidate> = grasps
            .into_iter()
            .zip(crops)
            .zip(scores)
            .map(|((grasp, crop), quality)| {
                let world = grasp.to_world(&self.intrinsics, &self.base_from_camera);
                let grasp_in_base = world.tcp_pose(&self.preferred_x_in_base);
                Candidate { grasp, crop, quality, grasp_in_base }
            })
            .filter(|c| {
                let p = Point3::from(c.grasp_in_base.translation.vector);
                self.failed_in_base.iter().all(|f| (f - p).norm() >= self.dexnet_exclusion_m)
            })
            .collect();
        out.sort_by(|a, b| b.quality.total_cmp(&a.quality));
        Ok(out)
    }
}

fn load_model(path: &std::path::Path, want: Method) -> Result<Model> {
    if !path.exists() {
        bail!(
            "grasp planner checkpoint {} not found: train one (`condex train --data DIR --method {} --out {}`) or set the grasp_planner checkpoint in the cell config",
            path.display(),
            want.name(),
            path.display()
        );
    }
    let (model, _) = Model::load(path, &Device::Cpu).with_context(|| format!("loading {}", path.display()))?;
    if model.net.method != want {
        bail!("{} holds a {} network; the {} planner needs a {} checkpoint", path.display(), model.net.method.name(), want.name(), want.name());
    }
    Ok(model)
}

enum State {
    /// Waiting for the arm to rest (and a frame taken after that).
    WaitIdle { idle_since: Option<u64> },
    Executing { grasp_id: u64, since: Instant, grasp_in_base: Isometry3<f64> },
}

pub fn run(ctx: NodeContext) -> Result<()> {
    let cfg = ctx.config.grasp_planner.clone();
    let method = match cfg.planner.as_str() {
        "condex" => Method::Condex,
        "dexnet" => Method::Dexnet,
        other => bail!("field `grasp_planner.planner`: {other:?} is not condex or dexnet"),
    };
    let path = match method {
        Method::Condex => &cfg.condex_checkpoint,
        Method::Dexnet => &cfg.dexnet_checkpoint,
    };
    let model = load_model(path, method)?;
    let calibration = CameraCalibration::sim_default();
    let base_from_camera = ctx.config.world_from_base().inverse() * calibration.world_from_camera;
    let sim = condex_sim::SimConfig::default();
    let mut planner = Planner::new(model, &calibration, base_from_camera, &sim, cfg.num_candidates, cfg.seed)?;

    let frames = ctx.bus.subscriber::<DepthFrame>(&ctx.topics.depth)?;
    let outcomes = ctx.bus.subscriber::<GraspOutcome>(&ctx.topics.grasp_outcome)?;
    let arm = ctx.bus.subscriber::<ArmState>(&ctx.topics.arm_state)?;
    let mut commands: Publisher<GraspCommand> = ctx.bus.publisher(&ctx.topics.grasp_command, "panda_link0")?;
    let mut housekeeping = Housekeeping::new(&ctx)?;
    let waitset = ctx.bus.waitset()?;
    let _frames_guard = waitset.attach_notification(frames.listener())?;
    let _outcomes_guard = waitset.attach_notification(outcomes.listener())?;
    let _tick = waitset.attach_interval(Duration::from_millis(50))?;
    let (mut object_id, mut attempt, mut next_grasp_id) = (1u64, 0u32, 1u64);
    let mut state = State::WaitIdle { idle_since: None };
    tracing::info!("ready: {} planner, {} candidates per frame, up to {} attempts per object", method.name(), cfg.num_candidates, cfg.max_attempts);
    println!("condex node grasp-planner ready");
    loop {
        match waitset.wait_and_process_once(|_| CallbackProgression::Continue) {
            Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest | iceoryx2::waitset::WaitSetRunResult::Interrupt) => break,
            Ok(_) => {}
            Err(e) => bail!("waiting for frames: {e:?}"),
        }
        frames.clear_events();
        outcomes.clear_events();
        let now = now_ns();
        housekeeping.tick(&ctx.bus, now)?;
        while let Some(o) = outcomes.receive()? {
            let State::Executing { grasp_id, grasp_in_base, .. } = &state else { continue };
            if o.grasp_id != *grasp_id {
                continue;
            }
            planner.add_outcome(&o.crop, o.depth_m, o.success == 1, Some(grasp_in_base))?;
            tracing::info!(object_id, attempt, grasp_id = o.grasp_id, success = o.success == 1, context = planner.adaptation.count(), "outcome");
            if o.success == 1 || attempt >= cfg.max_attempts {
                if o.success != 1 {
                    tracing::warn!(object_id, "giving up on the object after {attempt} attempts");
                }
                object_id += 1;
                attempt = 0;
                planner.reset()?;
            }
            state = State::WaitIdle { idle_since: None };
        }
        let arm_state = arm.latest()?.map(|s| *s);
        match &mut state {
            State::Executing { since, grasp_id, .. } => {
                if since.elapsed() > Duration::from_secs(cfg.grasp_timeout_s) {
                    tracing::warn!(grasp_id = *grasp_id, "no outcome after {} s: planning again", cfg.grasp_timeout_s);
                    state = State::WaitIdle { idle_since: None };
                }
                let _ = frames.latest()?;
            }
            State::WaitIdle { idle_since } => {
                let resting = arm_state.is_some_and(|s| s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.dq.iter().all(|v| v.abs() < 1e-3));
                if !resting {
                    *idle_since = None;
                    let _ = frames.latest()?;
                    continue;
                }
                let since = *idle_since.get_or_insert(now);
                let Some(frame) = frames.latest()? else { continue };
                // A frame taken after the arm came to rest and the object settled.
                if frame.header.stamp_ns < since + cfg.settle_ms * 1_000_000 {
                    continue;
                }
                let started = Instant::now();
                let image = DepthImage { width: frame.width, height: frame.height, depth_m: frame.pixels().to_vec() };
                let frame_stamp = frame.header.stamp_ns;
                drop(frame);
                let candidates = planner.plan(&image)?;
                let Some(best) = candidates.first() else {
                    tracing::warn!(object_id, "no grasp candidate on this frame");
                    continue;
                };
                attempt += 1;
                let grasp_id = next_grasp_id;
                next_grasp_id += 1;
                commands.send_with(|m| {
                    m.grasp_id = grasp_id;
                    m.object_id = object_id;
                    m.attempt = attempt;
                    m.quality = best.quality;
                    m.grasp_in_base = Pose::from_isometry(&best.grasp_in_base);
                    m.width_m = best.grasp.width_m;
                    m.depth_m = best.grasp.depth_m as f32;
                    m.crop = best.crop;
                })?;
                tracing::info!(
                    object_id,
                    attempt,
                    grasp_id,
                    quality = best.quality,
                    candidates = candidates.len(),
                    context = planner.adaptation.count(),
                    "planned in {:.1} ms (sample {:.1}, crop {:.1}, score {:.1}; frame to command {:.1} ms)",
                    started.elapsed().as_secs_f64() * 1e3,
                    planner.last_timing_ms[0],
                    planner.last_timing_ms[1],
                    planner.last_timing_ms[2],
                    now_ns().saturating_sub(frame_stamp) as f64 * 1e-6
                );
                state = State::Executing { grasp_id, since: Instant::now(), grasp_in_base: best.grasp_in_base };
            }
        }
    }
    tracing::info!("stopping");
    Ok(())
}
