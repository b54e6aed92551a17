//! The `grasp-planner` node: the paper's method on the cell. On a fresh depth frame (the arm
//! at rest), it segments the object from the table (a plane fit seeded by the calibration),
//! samples antipodal candidates on the object, crops and scores them with the online ConDex
//! adaptation state (or DexNet, a config switch), picks one (rank, or gqcnn's cross-entropy
//! method), converts it to the robot base frame through the hand-eye calibration and
//! publishes a `GraspCommand`.
//!
//! Each `GraspOutcome` is added to the object's context in O(1) (one encoder pass and a
//! running mean; for an attentive ConDex also the trial's attention key), so after a failure
//! the next grasp is chosen with what the failure taught.
//! After a success, or `max_attempts` failures, the next object starts with an empty context.
//! DexNet has no context: after a failure it takes its best candidate at least
//! `dexnet_exclusion_m` away from every failed grasp of the object, so the comparison is fair.
//!
//! The planner keeps no state the bus does not have: outcomes carry the object, the attempt,
//! the crop and the executed pose, and the outcome topic keeps a history, so a restarted
//! planner rebuilds the current object's context from it and carries on where it stopped.

use super::{Housekeeping, NodeContext};
use crate::cell_config::{CellConfig, GraspPlannerConfig};
use anyhow::{Context, Result, bail};
use candle_core::Device;
use condex_bus::Publisher;
use condex_camera::hand_eye::{CameraMount, HandEyeFile};
use condex_camera::{CameraCalibration, DepthImage};
use condex_grasp::segment::{Plane, Roi, SegmentConfig, grow, sample_antipodal_in_roi, segment_object};
use condex_grasp::{FingerFootprint, ImageGrasp, grasp_crop};
use condex_model::{AdaptationState, Method, Model};
use condex_motion::Robot;
use condex_msgs::{ArmMode, ArmState, DepthFrame, GraspCandidates, GraspCommand, GraspOutcome, Phase, Pose, now_ns};
use iceoryx2::prelude::CallbackProgression;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::time::{Duration, Instant};

/// A scored candidate, in the camera image and in the robot base frame.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub grasp: ImageGrasp,
    pub crop: [f32; 1024],
    pub quality: f32,
    pub grasp_in_base: Isometry3<f64>,
}

/// How a grasp is chosen among the candidates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Policy {
    /// Score `num_candidates` antipodal samples, take the best.
    Rank,
    /// gqcnn's `CrossEntropyRobustGraspingPolicy`: score `seeds` antipodal samples, then
    /// `iterations` times fit a mixture to the best `elite_fraction` (one Gaussian per elite
    /// grasp, a shared diagonal covariance from their spread) and score `samples` grasps drawn
    /// from it; the best of everything scored wins.
    Cem { seeds: usize, iterations: usize, elite_fraction: f64, samples: usize },
}

impl Policy {
    pub fn from_config(g: &GraspPlannerConfig) -> Self {
        match g.policy.as_str() {
            "cem" => Policy::Cem { seeds: g.cem_seeds, iterations: g.cem_iterations, elite_fraction: g.cem_elite_fraction, samples: g.cem_samples },
            _ => Policy::Rank,
        }
    }
}

/// Milliseconds of the last `plan`'s stages.
#[derive(Clone, Copy, Debug, Default)]
pub struct PlanTiming {
    pub segment_ms: f64,
    pub sample_ms: f64,
    pub crop_ms: f64,
    pub score_ms: f64,
    pub scored: usize,
}

/// Everything the planner decides with; no bus, so it is testable and benchmarkable alone.
pub struct Planner {
    pub model: Model,
    pub adaptation: AdaptationState,
    pub intrinsics: condex_camera::CameraIntrinsics,
    /// The table plane in the camera frame, from the camera calibration (refit per frame).
    pub table_in_camera: Plane,
    pub segment: SegmentConfig,
    pub sampler: condex_grasp::AntipodalConfig,
    pub fingers: FingerFootprint,
    pub policy: Policy,
    /// The TCP x axis at home, in the base frame: of the two symmetric yaws of a grasp, the
    /// one closer to it keeps the wrist away from its limits.
    pub preferred_x_in_base: Vector3<f64>,
    pub failed_in_base: Vec<Point3<f64>>,
    pub dexnet_exclusion_m: f64,
    pub last_timing: PlanTiming,
    seed: u64,
    rng: rand_chacha::ChaCha8Rng,
}

/// Why a frame gave no grasp.
#[derive(Debug, thiserror::Error)]
pub enum NoGrasp {
    #[error("no object on the table: no pixel stands above the table plane (or the camera calibration does not see the table where it says)")]
    NoObject,
    #[error("no antipodal candidate on the object")]
    NoCandidate,
    #[error("every candidate lies within {0} m of a failed grasp")]
    AllExcluded(f64),
}

impl Planner {
    pub fn new(model: Model, calibration: &CameraCalibration, sim: &condex_sim::SimConfig, policy: Policy, candidates: usize, seed: u64) -> Result<Self> {
        let adaptation = AdaptationState::new(&model.net, &Device::Cpu)?;
        let robot = Robot::panda();
        let mut sampler = sim.sampler;
        sampler.max_candidates = candidates;
        Ok(Self {
            model,
            adaptation,
            intrinsics: calibration.intrinsics,
            table_in_camera: Plane::table_in_camera(&calibration.world_from_camera, 0.0),
            segment: SegmentConfig::default(),
            sampler,
            fingers: condex_sim::collect::finger_footprint(sim),
            policy,
            preferred_x_in_base: robot.fk(&robot.home()).rotation * Vector3::x(),
            failed_in_base: Vec::new(),
            dexnet_exclusion_m: 0.02,
            last_timing: PlanTiming::default(),
            seed,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The random stream of grasp `grasp_id`: what it samples depends on the seed, the grasp
    /// and the frame only, not on how many frames were planned on before (frames without a
    /// grasp, a restart), so a replay of a recording plans the same grasps.
    pub fn seed_for_grasp(&mut self, grasp_id: u64) {
        self.rng = condex_sim::seeds::rng_for(self.seed, &["grasp-planner", &grasp_id.to_string()]);
    }

    /// A new object: forget its context.
    pub fn reset(&mut self) -> Result<()> {
        self.adaptation.reset()?;
        self.failed_in_base.clear();
        Ok(())
    }

    /// The executed grasp's result: context for ConDex and IGML, an excluded region for DexNet.
    pub fn add_outcome(&mut self, crop: &[f32], depth_m: f32, success: bool, grasp_in_base: &Isometry3<f64>) -> Result<()> {
        match self.model.net.method {
            Method::Condex | Method::Igml => self.adaptation.add_trial(&self.model.net, crop, depth_m, success)?,
            Method::Dexnet => {
                if !success {
                    self.failed_in_base.push(Point3::from(grasp_in_base.translation.vector));
                }
            }
        }
        Ok(())
    }

    /// Candidates on `image`, scored, best first (never empty on success).
    pub fn plan(&mut self, image: &DepthImage, base_from_camera: &Isometry3<f64>) -> Result<std::result::Result<Vec<Candidate>, NoGrasp>> {
        let mut timing = PlanTiming::default();
        let t = Instant::now();
        let Some(seg) = segment_object(image, &self.intrinsics, &self.table_in_camera, &self.segment) else {
            self.last_timing = timing;
            return Ok(Err(NoGrasp::NoObject));
        };
        // The object and room for the fingers (and the sampler's background checks) around it.
        let depth = seg.table.offset_m.abs().max(0.1);
        let margin_px = ((self.sampler.max_width_m + 0.03) * self.intrinsics.fx / depth).ceil() as u32;
        let roi = grow(&seg.object_box, margin_px, image.width, image.height);
        timing.segment_ms = ms(t);
        let seeds = match self.policy {
            Policy::Rank => self.sampler.max_candidates,
            Policy::Cem { seeds, .. } => seeds,
        };
        let mut config = self.sampler;
        config.max_candidates = seeds;
        let t = Instant::now();
        let grasps = sample_antipodal_in_roi(image, &self.intrinsics, &roi, &config, Some(&self.fingers), &mut self.rng);
        timing.sample_ms = ms(t);
        if grasps.is_empty() {
            self.last_timing = timing;
            return Ok(Err(NoGrasp::NoCandidate));
        }
        let mut scored = self.score(image, grasps, &mut timing)?;
        if let Policy::Cem { iterations, elite_fraction, samples, .. } = self.policy {
            for _ in 0..iterations {
                scored.sort_by(|a, b| b.1.total_cmp(&a.1));
                let elite = ((scored.len() as f64 * elite_fraction).ceil() as usize).clamp(1, scored.len());
                let t = Instant::now();
                let drawn = self.draw_from_elite(image, &roi, &scored[..elite], samples);
                timing.sample_ms += ms(t);
                if drawn.is_empty() {
                    break;
                }
                let more = self.score(image, drawn, &mut timing)?;
                scored.extend(more);
            }
        }
        timing.scored = scored.len();
        self.last_timing = timing;
        let mut out: Vec<Candidate> = scored
            .into_iter()
            .map(|((grasp, crop), quality)| {
                let world = grasp.to_world(&self.intrinsics, base_from_camera);
                let grasp_in_base = world.tcp_pose(&self.preferred_x_in_base);
                Candidate { grasp, crop, quality, grasp_in_base }
            })
            .filter(|c| {
                let p = Point3::from(c.grasp_in_base.translation.vector);
                self.failed_in_base.iter().all(|f| (f - p).norm() >= self.dexnet_exclusion_m)
            })
            .collect();
        if out.is_empty() {
            return Ok(Err(NoGrasp::AllExcluded(self.dexnet_exclusion_m)));
        }
        out.sort_by(|a, b| b.quality.total_cmp(&a.quality));
        Ok(Ok(out))
    }

    #[allow(clippy::type_complexity)]
    fn score(&mut self, image: &DepthImage, grasps: Vec<ImageGrasp>, timing: &mut PlanTiming) -> Result<Vec<((ImageGrasp, [f32; 1024]), f32)>> {
        let t = Instant::now();
        let crops: Vec<[f32; 1024]> = {
            use rayon::prelude::*;
            grasps.par_iter().map(|g| grasp_crop(image, g)).collect()
        };
        let flat: Vec<f32> = crops.iter().flatten().copied().collect();
        let depths: Vec<f32> = grasps.iter().map(|g| g.depth_m as f32).collect();
        timing.crop_ms += ms(t);
        let t = Instant::now();
        let scores = self.adaptation.score(&self.model.net, &flat, &depths)?;
        timing.score_ms += ms(t);
        Ok(grasps.into_iter().zip(crops).zip(scores).collect())
    }

    /// `n` grasps from the mixture around the elite: a random elite grasp, moved by half the
    /// elite's spread in center, angle and depth (at least a pixel, a degree and a
    /// millimeter); grasps whose fingers would hit something, or that leave the object's
    /// region, are drawn again (a bounded number of times).
    #[allow(clippy::type_complexity)]
    fn draw_from_elite(&mut self, image: &DepthImage, roi: &Roi, elite: &[((ImageGrasp, [f32; 1024]), f32)], n: usize) -> Vec<ImageGrasp> {
        let spread = |f: &dyn Fn(&ImageGrasp) -> f64, floor: f64| {
            let m = elite.iter().map(|e| f(&e.0.0)).sum::<f64>() / elite.len() as f64;
            let var = elite.iter().map(|e| (f(&e.0.0) - m).powi(2)).sum::<f64>() / elite.len() as f64;
            var.sqrt().max(floor)
        };
        // gqcnn's gmm_reg_covar regularizes the same way: a floor under each spread.
        let su = spread(&|g| g.center_px[0], 1.0) * 0.5;
        let sv = spread(&|g| g.center_px[1], 1.0) * 0.5;
        let sa = spread(&|g| g.angle_rad, 1f64.to_radians()) * 0.5;
        let sd = spread(&|g| g.depth_m, 0.001) * 0.5;
        let unit = Normal::new(0.0, 1.0).expect("a unit normal");
        let mut out = Vec::with_capacity(n);
        for _ in 0..n * 4 {
            if out.len() >= n {
                break;
            }
            let parent = elite[self.rng.random_range(0..elite.len())].0.0;
            let mut g = parent;
            g.center_px[0] += su * unit.sample(&mut self.rng);
            g.center_px[1] += sv * unit.sample(&mut self.rng);
            g.angle_rad += sa * unit.sample(&mut self.rng);
            g.depth_m += sd * unit.sample(&mut self.rng);
            let inside = g.center_px[0] >= roi.u0 as f64 && g.center_px[0] < roi.u1 as f64 && g.center_px[1] >= roi.v0 as f64 && g.center_px[1] < roi.v1 as f64;
            // Fingertips below the surface between the contacts, and still above the table.
            // The footprint check keeps the fingers off the object's top and the table.
            if inside && g.depth_m > 0.0 && self.fingers.is_free(image, &self.intrinsics, &g) {
                out.push(g);
            }
        }
        out
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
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

/// Everything the planner node loads before it runs: the checkpoint and both calibrations.
/// The launcher calls this too, so a missing or malformed file stops the cell before any
/// node moves the arm.
pub struct PlannerSetup {
    pub method: Method,
    pub model: Model,
    pub camera: CameraCalibration,
    pub mount: CameraMount,
}

impl PlannerSetup {
    pub fn load(config: &CellConfig) -> Result<Self> {
        let cfg = &config.grasp_planner;
        let method = match cfg.planner.as_str() {
            "condex" => Method::Condex,
            "dexnet" => Method::Dexnet,
            "igml" => Method::Igml,
            other => bail!("field `grasp_planner.planner`: {other:?} is not condex, dexnet or igml"),
        };
        let path = match method {
            Method::Condex => &cfg.condex_checkpoint,
            Method::Dexnet => &cfg.dexnet_checkpoint,
            Method::Igml => &cfg.igml_checkpoint,
        };
        let mut model = load_model(path, method)?;
        let attention = if model.net.network.attention_dim > 0 { ", with attention over its context" } else { "" };
        tracing::info!("checkpoint {} ({}{attention})", path.display(), method.name());
        let amx = cfg.inference != "f32" && model.net.enable_amx_inference().with_context(|| format!("preparing {} for AMX scoring", path.display()))?;
        if cfg.inference == "bf16" && !amx {
            bail!(
                "field `grasp_planner.inference` = \"bf16\": this CPU has no AMX tiles (or {}'s widths do not fit them); use \"auto\" or \"f32\" (a recording made on AMX replays here only with --config and inference = \"f32\", and its commands will then differ)",
                path.display()
            );
        }
        if cfg.inference == "auto" && !amx {
            tracing::info!("{}: no AMX on this CPU (or widths its tiles do not fit): scoring in f32", path.display());
        }
        let camera = CameraCalibration::load(&config.calibration.camera)
            .with_context(|| format!("the camera calibration (field `calibration.camera` = {})", config.calibration.camera.display()))?;
        let hand_eye = HandEyeFile::load(&config.calibration.hand_eye)
            .with_context(|| format!("the hand-eye calibration (field `calibration.hand_eye` = {})", config.calibration.hand_eye.display()))?;
        let mount = hand_eye.mount_transform(&config.calibration.hand_eye)?;
        Ok(Self { method, model, camera, mount })
    }
}

/// The object being grasped and its attempts so far, rebuilt from the outcomes.
#[derive(Debug, PartialEq)]
pub struct Progress {
    pub object_id: u64,
    /// Outcomes of the current object so far.
    pub attempts: u32,
    pub last_grasp_id: u64,
}

impl Default for Progress {
    fn default() -> Self {
        Self { object_id: 1, attempts: 0, last_grasp_id: 0 }
    }
}

impl Progress {
    /// Applies an outcome not seen before (older grasp ids are ignored) to the progress and
    /// the planner's context. Returns whether it was new.
    pub fn apply(&mut self, planner: &mut Planner, o: &GraspOutcome, max_attempts: u32) -> Result<bool> {
        if o.grasp_id <= self.last_grasp_id {
            return Ok(false);
        }
        self.last_grasp_id = o.grasp_id;
        if o.object_id == 0 {
            tracing::warn!(grasp_id = o.grasp_id, "an outcome without its grasp command (arm-control did not see it): not context");
            return Ok(false);
        }
        if o.object_id != self.object_id {
            // Outcomes of an object this process did not plan from its first attempt: a
            // restart. Its context is rebuilt from them.
            planner.reset()?;
            self.object_id = o.object_id;
        }
        self.attempts = o.attempt;
        planner.add_outcome(&o.crop, o.depth_m, o.success == 1, &o.grasp_in_base.to_isometry())?;
        if o.success == 1 || o.attempt >= max_attempts {
            if o.success != 1 {
                tracing::warn!(object_id = o.object_id, "giving up on the object after {} attempts", o.attempt);
            }
            self.object_id += 1;
            self.attempts = 0;
            planner.reset()?;
        }
        Ok(true)
    }
}

enum State {
    /// Waiting for the arm to rest (and a frame taken after that).
    WaitIdle { idle_since: Option<u64> },
    /// A command is out: waiting for its outcome.
    Executing { grasp_id: u64, since: Instant, moved: bool, rest_since: Option<Instant> },
}

pub(crate) fn resting(s: &ArmState) -> bool {
    s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.dq.iter().all(|v| v.abs() < 1e-3)
}

pub fn run(ctx: NodeContext) -> Result<()> {
    let cfg = ctx.config.grasp_planner.clone();
    let setup = PlannerSetup::load(&ctx.config)?;
    let method = setup.method;
    let sim = condex_sim::SimConfig::default();
    let policy = Policy::from_config(&cfg);
    let precision = if setup.model.net.amx_inference() { "bf16 on AMX tiles" } else { "f32" };
    let mut planner = Planner::new(setup.model, &setup.camera, &sim, policy, cfg.num_candidates, cfg.seed)?;

    let frames = ctx.bus.subscriber::<DepthFrame>(&ctx.topics.depth)?;
    let outcomes = ctx.bus.subscriber::<GraspOutcome>(&ctx.topics.grasp_outcome)?;
    let arm = ctx.bus.subscriber::<ArmState>(&ctx.topics.arm_state)?;
    let mut commands: Publisher<GraspCommand> = ctx.bus.publisher(&ctx.topics.grasp_command, "panda_link0")?;
    let mut scored: Publisher<GraspCandidates> = ctx.bus.publisher(&ctx.topics.grasp_candidates, "panda_link0")?;
    let mut housekeeping = Housekeeping::new(&ctx)?;
    let waitset = ctx.bus.waitset()?;
    let _frames_guard = waitset.attach_notification(frames.listener())?;
    let _outcomes_guard = waitset.attach_notification(outcomes.listener())?;
    let _tick = waitset.attach_interval(Duration::from_millis(50))?;
    let mut progress = Progress::default();
    let mut next_grasp_id = 1u64;
    let mut state = State::WaitIdle { idle_since: None };
    let mut last_no_grasp = None::<String>;
    let mut last_arm = None::<ArmState>;
    tracing::info!("ready: {} planner, {:?}, {} candidates per frame scored in {precision}, up to {} attempts per object", method.name(), policy, cfg.num_candidates, cfg.max_attempts);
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
            let resumed = !matches!(state, State::Executing { .. }) && o.grasp_id >= next_grasp_id;
            if !progress.apply(&mut planner, &o, cfg.max_attempts)? {
                continue;
            }
            next_grasp_id = next_grasp_id.max(o.grasp_id + 1);
            if resumed {
                tracing::info!(object_id = o.object_id, attempt = o.attempt, grasp_id = o.grasp_id, "an outcome from before this process started: resuming");
            }
            tracing::info!(object_id = o.object_id, attempt = o.attempt, grasp_id = o.grasp_id, success = o.success == 1, context = planner.adaptation.count(), "outcome");
            state = State::WaitIdle { idle_since: None };
        }
        // The newest arm state (the last one seen when nothing new arrived since).
        if let Some(s) = arm.latest()? {
            last_arm = Some(*s);
        }
        let arm_state = last_arm;
        match &mut state {
            State::Executing { since, grasp_id, moved, rest_since } => {
                let _ = frames.latest()?;
                let at_rest = arm_state.as_ref().is_some_and(resting);
                *moved |= !at_rest;
                let waited = since.elapsed();
                if !*moved && waited > Duration::from_secs(5) {
                    tracing::warn!(grasp_id = *grasp_id, "the arm did not take up the grasp within 5 s (see the trajectory and arm-control logs): planning again");
                    state = State::WaitIdle { idle_since: None };
                } else if *moved && at_rest {
                    // Back at rest without an outcome: the motion was stopped before the lift.
                    if rest_since.get_or_insert_with(Instant::now).elapsed() > Duration::from_secs(2) {
                        tracing::warn!(grasp_id = *grasp_id, "the arm is back at rest without an outcome (the grasp was stopped): planning again");
                        state = State::WaitIdle { idle_since: None };
                    }
                } else if waited > Duration::from_secs(cfg.grasp_timeout_s) {
                    tracing::warn!(grasp_id = *grasp_id, "no outcome after {} s: planning again", cfg.grasp_timeout_s);
                    state = State::WaitIdle { idle_since: None };
                } else if !at_rest {
                    *rest_since = None;
                }
            }
            State::WaitIdle { idle_since } => {
                let Some(arm_now) = arm_state.filter(resting) else {
                    *idle_since = None;
                    let _ = frames.latest()?;
                    continue;
                };
                let since = *idle_since.get_or_insert(now);
                let Some(frame) = frames.latest()? else { continue };
                // A frame that arrived after the arm came to rest and the object settled. Its
                // arrival stamp (this host's clock) rather than its capture stamp (the camera
                // host's): a planner on a remote machine (behind the zenoh bridge) compares
                // times of one clock. Arrival is a few ms after capture.
                if frame.header.stamp_ns < since + cfg.settle_ms * 1_000_000 {
                    continue;
                }
                let started = Instant::now();
                let image = DepthImage { width: frame.width, height: frame.height, depth_m: frame.pixels().to_vec() };
                let frame_stamp = frame.capture_stamp_ns;
                drop(frame);
                let base_from_camera = setup.mount.base_from_camera(&arm_now.tcp_in_base.to_isometry());
                planner.seed_for_grasp(next_grasp_id);
                let candidates = match planner.plan(&image, &base_from_camera)? {
                    Ok(c) => c,
                    Err(why) => {
                        // Said once per kind, not 30 times a second.
                        let text = why.to_string();
                        if last_no_grasp.as_deref() != Some(&text) {
                            tracing::warn!(object_id = progress.object_id, "no grasp on this frame: {text}");
                            last_no_grasp = Some(text);
                        }
                        continue;
                    }
                };
                last_no_grasp = None;
                let best = &candidates[0];
                let attempt = progress.attempts + 1;
                let (grasp_id, object_id) = (next_grasp_id, progress.object_id);
                next_grasp_id += 1;
                // What was scored (best first), then the command: a recording shows both.
                scored.send_with(|m| {
                    m.grasp_id = grasp_id;
                    m.object_id = object_id;
                    m.attempt = attempt;
                    m.count = candidates.len().min(condex_msgs::MAX_CANDIDATES) as u32;
                    for (i, c) in candidates.iter().take(condex_msgs::MAX_CANDIDATES).enumerate() {
                        m.grasp_in_base[i] = Pose::from_isometry(&c.grasp_in_base);
                        m.quality[i] = c.quality.clamp(0.0, 1.0);
                        m.width_m[i] = c.grasp.width_m as f32;
                    }
                })?;
                commands.send_with(|m| {
                    m.grasp_id = grasp_id;
                    m.object_id = object_id;
                    m.attempt = attempt;
                    m.quality = best.quality;
                    m.grasp_in_base = Pose::from_isometry(&best.grasp_in_base);
                    m.width_m = best.grasp.width_m;
                    m.depth_m = best.grasp.depth_m as f32;
                    m.frame_stamp_ns = frame_stamp;
                    m.crop = best.crop;
                })?;
                let t = planner.last_timing;
                tracing::info!(
                    object_id,
                    attempt,
                    grasp_id,
                    quality = best.quality,
                    scored = t.scored,
                    context = planner.adaptation.count(),
                    "planned in {:.1} ms (segment {:.1}, sample {:.1}, crop {:.1}, score {:.1}; frame to command {:.1} ms)",
                    started.elapsed().as_secs_f64() * 1e3,
                    t.segment_ms,
                    t.sample_ms,
                    t.crop_ms,
                    t.score_ms,
                    now_ns().saturating_sub(frame_stamp) as f64 * 1e-6
                );
                state = State::Executing { grasp_id, since: Instant::now(), moved: false, rest_since: None };
            }
        }
    }
    tracing::info!("stopping");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo(path: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
    }

    fn planner(method: Method) -> Planner {
        planner_of(
            match method {
                Method::Condex => "models/letters-condex.safetensors",
                Method::Dexnet => "models/letters-dexnet.safetensors",
                Method::Igml => "models/letters-igml.safetensors",
            },
            method,
        )
    }

    fn planner_of(checkpoint: &str, method: Method) -> Planner {
        let model = load_model(&repo(checkpoint), method).unwrap();
        let camera = CameraCalibration::load(&repo("calibration/sim_camera.toml")).unwrap();
        Planner::new(model, &camera, &condex_sim::SimConfig::default(), Policy::Rank, 100, 0).unwrap()
    }

    /// The sim camera's frame of the cell's first object (Letters S 0 at its placement).
    fn frame() -> (DepthImage, Isometry3<f64>) {
        let config = CellConfig::load(None).unwrap();
        let sim = condex_sim::SimConfig::default();
        let robot = Robot::panda();
        let mut hw = condex_hw::sim::SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
        let object = crate::nodes::sim_hw::configured_object(&config.sim_hw, &sim, 0).unwrap();
        hw.set_object(&object, &condex_sim::collect::Collector::placement(&object));
        let mut camera = condex_hw::sim::SimCamera::new(CameraCalibration::sim_default(), sim.camera.noise, 0);
        let image = camera.render(hw.world().object_mesh_in_world().as_ref());
        let hand_eye = HandEyeFile::load(&repo("calibration/sim_hand_eye.toml")).unwrap();
        let mount = hand_eye.mount_transform(std::path::Path::new("sim_hand_eye.toml")).unwrap();
        (image, mount.base_from_camera(&robot.fk(&robot.home())))
    }

    fn outcome(grasp_id: u64, object_id: u64, attempt: u32, success: bool, c: &Candidate) -> Box<GraspOutcome> {
        let mut o = condex_msgs::boxed_zeroed::<GraspOutcome>();
        o.grasp_id = grasp_id;
        o.object_id = object_id;
        o.attempt = attempt;
        o.success = success as u8;
        o.grasp_in_base = Pose::from_isometry(&c.grasp_in_base);
        o.depth_m = c.grasp.depth_m as f32;
        o.crop = c.crop;
        o
    }

    #[test]
    fn the_planned_grasp_lies_on_the_object_in_the_base_frame() {
        let mut p = planner(Method::Condex);
        let (image, base_from_camera) = frame();
        let best = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
        // The object stands at the table's center: 0.55 m in front of the base, on the table.
        let t = best.grasp_in_base.translation.vector;
        assert!((t.x - 0.55).abs() < 0.08 && t.y.abs() < 0.08, "{t:?}");
        assert!(t.z > 0.0 && t.z < 0.06, "the fingertips close just above the table: {t:?}");
        assert!(p.last_timing.scored > 20, "{:?}", p.last_timing);
    }

    #[test]
    fn a_failure_changes_condex_s_and_igml_s_next_choice_and_dexnet_moves_away() {
        let (image, base_from_camera) = frame();
        let mut p = planner(Method::Condex);
        let first = p.plan(&image, &base_from_camera).unwrap().unwrap();
        let failed = first[0].clone();
        let mut progress = Progress::default();
        assert!(progress.apply(&mut p, &outcome(1, 1, 1, false, &failed), 3).unwrap());
        assert_eq!(p.adaptation.count(), 1);
        // The same candidates, scored with the failure as context: the failed grasp is worth
        // less than before.
        let flat: Vec<f32> = failed.crop.to_vec();
        let after = p.adaptation.score(&p.model.net, &flat, &[failed.grasp.depth_m as f32]).unwrap()[0];
        assert!(after < failed.quality, "the failed grasp scores {after} after failing, {} before", failed.quality);

        // IGML adapts its head on the failure: the failed grasp is worth less than before too.
        let mut g = planner(Method::Igml);
        let first = g.plan(&image, &base_from_camera).unwrap().unwrap();
        let failed = first[0].clone();
        g.add_outcome(&failed.crop, failed.grasp.depth_m as f32, false, &failed.grasp_in_base).unwrap();
        let after = g.adaptation.score(&g.model.net, &failed.crop, &[failed.grasp.depth_m as f32]).unwrap()[0];
        assert!(after < failed.quality, "IGML: the failed grasp scores {after} after failing, {} before", failed.quality);

        let mut d = planner(Method::Dexnet);
        let first = d.plan(&image, &base_from_camera).unwrap().unwrap();
        let failed = first[0].clone();
        d.add_outcome(&failed.crop, failed.grasp.depth_m as f32, false, &failed.grasp_in_base).unwrap();
        let second = d.plan(&image, &base_from_camera).unwrap().unwrap();
        let gap = (second[0].grasp_in_base.translation.vector - failed.grasp_in_base.translation.vector).norm();
        assert!(gap >= d.dexnet_exclusion_m, "DexNet's regrasp is {gap} m from its failed grasp");
    }

    /// In the same frame, with the same candidates, the cell's default ConDex (attentive)
    /// does not choose again the grasp that has just failed. (The paper's ConDex, whose mean
    /// r cannot say which trial failed, often does: `condex eval regrasp`; printed here.)
    #[test]
    fn after_a_failure_the_attentive_condex_does_not_retry_the_same_grasp() {
        let (image, base_from_camera) = frame();
        for (checkpoint, must_move) in [("models/letters-condex-attentive.safetensors", true), ("models/letters-condex.safetensors", false)] {
            let mut p = planner_of(checkpoint, Method::Condex);
            p.seed_for_grasp(1);
            let failed = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
            p.add_outcome(&failed.crop, failed.grasp.depth_m as f32, false, &failed.grasp_in_base).unwrap();
            p.seed_for_grasp(1);
            let second = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
            let gap_m = (second.grasp_in_base.translation.vector - failed.grasp_in_base.translation.vector).norm();
            let turn_deg = (second.grasp.angle_rad - failed.grasp.angle_rad).to_degrees();
            let same = gap_m < 1e-3 && turn_deg.abs() < 1.0;
            eprintln!("{checkpoint}: regrasp {:.1} mm and {turn_deg:.1} deg from the failed grasp (quality {:.3}, the failed one {:.3} before)", gap_m * 1e3, second.quality, failed.quality);
            if must_move {
                assert!(!same, "{checkpoint} chose the failed grasp again");
            }
        }
    }

    #[test]
    fn a_restarted_planner_rebuilds_the_current_object_from_the_outcome_history() {
        let (image, base_from_camera) = frame();
        let mut p = planner(Method::Condex);
        let c = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
        // History: object 1 succeeded, object 2 failed twice; max 3 attempts.
        let history = [outcome(1, 1, 1, true, &c), outcome(2, 2, 1, false, &c), outcome(3, 2, 2, false, &c)];
        let mut progress = Progress::default();
        for o in &history {
            assert!(progress.apply(&mut p, o, 3).unwrap());
        }
        assert_eq!(progress, Progress { object_id: 2, attempts: 2, last_grasp_id: 3 });
        assert_eq!(p.adaptation.count(), 2, "object 2's two failures are its context");
        // Seen again (the history of a second subscriber): ignored.
        assert!(!progress.apply(&mut p, &history[2], 3).unwrap());
        // The third failure ends the object: the next starts empty.
        assert!(progress.apply(&mut p, &outcome(4, 2, 3, false, &c), 3).unwrap());
        assert_eq!(progress, Progress { object_id: 3, attempts: 0, last_grasp_id: 4 });
        assert_eq!(p.adaptation.count(), 0);
    }

    #[test]
    fn cem_scores_its_seeds_and_the_refits() {
        let (image, base_from_camera) = frame();
        let mut p = planner(Method::Condex);
        p.policy = Policy::Cem { seeds: 60, iterations: 3, elite_fraction: 0.25, samples: 20 };
        let out = p.plan(&image, &base_from_camera).unwrap().unwrap();
        assert!(p.last_timing.scored > 60 && p.last_timing.scored <= 60 + 3 * 20, "{:?}", p.last_timing);
        assert!(out.windows(2).all(|w| w[0].quality >= w[1].quality));
    }

    #[test]
    fn an_empty_table_gives_no_grasp() {
        let mut p = planner(Method::Condex);
        let mut camera = condex_hw::sim::SimCamera::new(CameraCalibration::sim_default(), condex_camera::DepthNoise::none(), 0);
        let empty = camera.render(None);
        let (_, base_from_camera) = frame();
        assert!(matches!(p.plan(&empty, &base_from_camera).unwrap(), Err(NoGrasp::NoObject)));
    }
}
