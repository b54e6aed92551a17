//! The `grasp-planner` node: [`condex_planner::Planner`] on the cell. On a fresh depth frame
//! (the arm at rest) it plans, converts the best grasp to the robot base frame through the
//! hand-eye calibration and publishes the candidates and a `GraspCommand`; each
//! `GraspOutcome` becomes context for the object's next grasp. After a success, or
//! `max_attempts` failures, the next object starts with an empty context.
//!
//! The planner keeps no state the bus does not have: outcomes carry the object, the attempt,
//! the crop and the executed pose, and the outcome topic keeps a history, so a restarted
//! planner rebuilds the current object's context from it and carries on where it stopped.

use super::NodeContext;
use crate::config::{CellConfig, GraspPlannerConfig, Inference, PolicyKind};
use crate::runner::{Flow, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result, bail};
use condex_bus::{Publisher, Subscriber};
use condex_camera::CameraCalibration;
use condex_camera::DepthImage;
use condex_camera::hand_eye::{CameraMount, HandEyeFile};
use condex_model::{Method, Model, TrunkKernel};
use condex_msgs::{ArmMode, ArmState, DepthFrame, GraspCandidates, GraspCommand, GraspOutcome, NewObject, Phase, Pose, now_ns};
use condex_planner::{ContextRule, ObjectShape, Outcome, Planner, Policy, Progress};
use iceoryx2::prelude::CallbackProgression;
use std::time::{Duration, Instant};

/// The planner's policy as the config gives it.
pub fn policy(g: &GraspPlannerConfig) -> Policy {
    match g.policy {
        PolicyKind::Rank => Policy::Rank,
        PolicyKind::Cem => {
            Policy::Cem { seeds: g.cem_seeds, iterations: g.cem_iterations, elite_fraction: g.cem_elite_fraction, samples: g.cem_samples }
        }
    }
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
        let method = cfg.planner;
        let path = match method {
            Method::Condex => &cfg.condex_checkpoint,
            Method::Dexnet => &cfg.dexnet_checkpoint,
            Method::Igml => &cfg.igml_checkpoint,
        };
        let device = match cfg.inference {
            Inference::Cuda => condex_model::device("cuda").context("field `grasp_planner.inference` = \"cuda\"")?,
            _ => candle_core::Device::Cpu,
        };
        let mut model = condex_planner::load_checkpoint_on(path, method, &device)?;
        let attention = if model.net.network.attention_dim > 0 { ", with attention over its context" } else { "" };
        tracing::info!("checkpoint {} ({}{attention})", path.display(), method.name());
        let prepare = |model: &mut Model, kernel: TrunkKernel| {
            model.net.set_inference_kernel(kernel).with_context(|| format!("preparing {} for scoring", path.display()))
        };
        match cfg.inference.kernel() {
            // On the GPU every layer runs on candle's ops; the CPU kernels do not apply.
            None if cfg.inference == Inference::Cuda => {}
            Some(kernel) => {
                if !prepare(&mut model, kernel)? {
                    bail!(
                        "field `grasp_planner.inference` = \"{}\": {} ({}); use \"auto\" or \"f32\" (a recording made with it replays elsewhere only with --config and another value, and its commands may then differ)",
                        cfg.inference.name(),
                        if kernel.available() {
                            format!("{}'s widths do not fit the kernel", path.display())
                        } else {
                            "this CPU lacks the kernel's instructions".into()
                        },
                        kernel.name()
                    );
                }
            }
            // The fastest that takes; the reference always does.
            None => {
                for kernel in TrunkKernel::ALL {
                    if prepare(&mut model, kernel)? {
                        break;
                    }
                }
            }
        }
        tracing::info!("{}: scoring on {}", path.display(), model.net.inference_path());
        let (camera, mount) = Self::calibrations(config)?;
        Ok(Self { method, model, camera, mount })
    }

    /// The camera and hand-eye calibrations of `[calibration]`, each error naming its field
    /// (what the launcher checks before a remote planner's cell starts, too).
    pub fn calibrations(config: &CellConfig) -> Result<(CameraCalibration, CameraMount)> {
        let camera = CameraCalibration::load(&config.calibration.camera)
            .with_context(|| format!("the camera calibration (field `calibration.camera` = {})", config.calibration.camera.display()))?;
        let hand_eye = HandEyeFile::load(&config.calibration.hand_eye).with_context(|| {
            format!("the hand-eye calibration (field `calibration.hand_eye` = {})", config.calibration.hand_eye.display())
        })?;
        let mount = hand_eye.mount_transform(&config.calibration.hand_eye)?;
        config.check_sim_camera_mount(&mount)?;
        Ok((camera, mount))
    }
}

enum State {
    /// Waiting for the arm to rest (and a frame taken after that).
    WaitIdle { idle_since: Option<u64> },
    /// A command is out: waiting for its outcome.
    Executing { grasp_id: u64, since: Instant, moved: bool, rest_since: Option<Instant> },
}

/// The arm at rest: idle, no motion phase, every joint still.
pub fn resting(s: &ArmState) -> bool {
    s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.joints_still()
}

/// An outcome message as the planner reads it.
pub fn outcome_of(o: &GraspOutcome) -> Outcome<'_> {
    Outcome {
        grasp_id: o.grasp_id,
        object_id: o.object_id,
        attempt: o.attempt,
        success: o.success == 1,
        crop: &o.crop,
        depth_m: o.depth_m,
        grasp_in_base: o.grasp_in_base.to_isometry(),
    }
}

pub struct GraspPlanner {
    cfg: GraspPlannerConfig,
    planner: Planner,
    mount: CameraMount,
    frames: Subscriber<DepthFrame>,
    outcomes: Subscriber<GraspOutcome>,
    new_objects: Subscriber<NewObject>,
    arm: Subscriber<ArmState>,
    commands: Publisher<GraspCommand>,
    scored: Publisher<GraspCandidates>,
    waitset: condex_bus::WaitSet,
    progress: Progress,
    next_grasp_id: u64,
    state: State,
    last_no_grasp: Option<String>,
    last_arm: Option<ArmState>,
    /// Under [`ContextRule::SceneChange`]: the shape of the object the newest command was
    /// planned on, and, after that grasp's success, the shape the next frame is compared with.
    planned_shape: Option<(u64, ObjectShape)>,
    placed_shape: Option<ObjectShape>,
}

impl Node for GraspPlanner {
    const NAME: crate::NodeName = crate::NodeName::GraspPlanner;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let cfg = ctx.config.grasp_planner.clone();
        let setup = PlannerSetup::load(&ctx.config)?;
        let method = setup.method;
        let policy = policy(&cfg);
        let precision = if setup.model.device().is_cpu() { setup.model.net.inference_kernel().name() } else { "cuda" };
        let planner = Planner::new(setup.model, &setup.camera, &ctx.sim.gripper, ctx.sim.sampler, policy, cfg.num_candidates, cfg.seed)?;
        tracing::info!(
            "{} planner, {:?}, {} candidates per frame scored on {precision}, {}",
            method.name(),
            policy,
            cfg.num_candidates,
            match cfg.context_rule {
                ContextRule::PerObject => format!("a new context after a success or {} attempts, or when told", cfg.max_attempts),
                ContextRule::Operator =>
                    format!("a new context only when told (`condex cell new-object`, topic {:?})", ctx.topics.new_object),
                ContextRule::SceneChange => format!(
                    "a new context when the object seen after a successful place differs from it by more than {} m, or when told",
                    cfg.scene_change_m
                ),
            }
        );
        Ok(Some(Self {
            planner,
            mount: setup.mount,
            frames: ctx.bus.subscriber::<DepthFrame>(&ctx.topics.depth)?,
            outcomes: ctx.bus.subscriber::<GraspOutcome>(&ctx.topics.grasp_outcome)?,
            new_objects: ctx.bus.subscriber::<NewObject>(&ctx.topics.new_object)?,
            arm: ctx.bus.subscriber::<ArmState>(&ctx.topics.arm_state)?,
            commands: ctx.bus.publisher(&ctx.topics.grasp_command, ctx.base_frame())?,
            scored: ctx.bus.publisher(&ctx.topics.grasp_candidates, ctx.base_frame())?,
            waitset: ctx.bus.waitset()?,
            progress: Progress::default(),
            next_grasp_id: 1,
            state: State::WaitIdle { idle_since: None },
            last_no_grasp: None,
            last_arm: None,
            planned_shape: None,
            placed_shape: None,
            cfg,
        }))
    }

    fn pace(&self) -> Pace {
        Pace::SelfPaced
    }

    /// Waits (at most 50 ms) for a frame or an outcome, then takes the outcomes and, with
    /// the arm at rest and the object settled, plans on the newest frame.
    fn step(&mut self, ctx: &NodeContext, _tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        if self.wait(&ctx.bus)? {
            return Ok(Flow::Stop);
        }
        let now = now_ns();
        while let Some(o) = self.outcomes.receive()? {
            let resumed = !matches!(self.state, State::Executing { .. }) && o.grasp_id >= self.next_grasp_id;
            if !self.progress.apply(&mut self.planner, &outcome_of(&o), self.cfg.max_attempts, self.cfg.context_rule)? {
                continue;
            }
            self.next_grasp_id = self.next_grasp_id.max(o.grasp_id + 1);
            // A success of the current object (not one planned before an operator's new-object):
            // its shape is what the next object seen is compared with.
            if o.success == 1
                && o.object_id == self.progress.object_id
                && let Some((_, shape)) = self.planned_shape.filter(|(id, _)| *id == o.grasp_id)
            {
                self.placed_shape = Some(shape);
            }
            if resumed {
                tracing::info!(
                    object_id = o.object_id,
                    attempt = o.attempt,
                    grasp_id = o.grasp_id,
                    "an outcome from before this process started: resuming"
                );
            }
            tracing::info!(
                object_id = o.object_id,
                attempt = o.attempt,
                grasp_id = o.grasp_id,
                success = o.success == 1,
                context = self.planner.adaptation.count(),
                "outcome"
            );
            self.state = State::WaitIdle { idle_since: None };
        }
        // After the outcomes: an operator's "new object" ends the context they built.
        while let Some(n) = self.new_objects.receive()? {
            self.placed_shape = None;
            self.progress.new_object(&mut self.planner)?;
            tracing::info!(object_id = self.progress.object_id, reason = n.reason.as_str(), "a new object: its grasps start a new context");
        }
        // The newest arm state (the last one seen when nothing new arrived since).
        if let Some(s) = self.arm.latest()? {
            self.last_arm = Some(*s);
        }
        let arm_state = self.last_arm;
        let cfg = &self.cfg;
        match &mut self.state {
            State::Executing { since, grasp_id, moved, rest_since } => {
                let _ = self.frames.latest()?;
                let at_rest = arm_state.as_ref().is_some_and(resting);
                *moved |= !at_rest;
                let waited = since.elapsed();
                if !*moved && waited > Duration::from_secs(5) {
                    tracing::warn!(
                        grasp_id = *grasp_id,
                        "the arm did not take up the grasp within 5 s (see the trajectory and arm-control logs): planning again"
                    );
                    self.state = State::WaitIdle { idle_since: None };
                } else if *moved && at_rest {
                    // Back at rest without an outcome: the motion was stopped before the lift.
                    if rest_since.get_or_insert_with(Instant::now).elapsed() > Duration::from_secs(2) {
                        tracing::warn!(
                            grasp_id = *grasp_id,
                            "the arm is back at rest without an outcome (the grasp was stopped): planning again"
                        );
                        self.state = State::WaitIdle { idle_since: None };
                    }
                } else if waited > Duration::from_secs(cfg.grasp_timeout_s) {
                    tracing::warn!(grasp_id = *grasp_id, "no outcome after {} s: planning again", cfg.grasp_timeout_s);
                    self.state = State::WaitIdle { idle_since: None };
                } else if !at_rest {
                    *rest_since = None;
                }
            }
            State::WaitIdle { idle_since } => {
                let Some(arm_now) = arm_state.filter(resting) else {
                    *idle_since = None;
                    let _ = self.frames.latest()?;
                    return Ok(Flow::Continue);
                };
                let since = *idle_since.get_or_insert(now);
                self.plan(&arm_now, since)?;
            }
        }
        Ok(Flow::Continue)
    }
}

impl GraspPlanner {
    /// After a successful place, the first object seen again: another size is another
    /// object, and starts a new context; the same object put back keeps its context.
    fn compare_with_the_placed_object(&mut self, seen: &ObjectShape) -> Result<()> {
        let Some(placed) = self.placed_shape.take() else { return Ok(()) };
        let size = |s: &ObjectShape| format!("{:.3} x {:.3} x {:.3} m", s.length_m, s.width_m, s.height_m);
        if placed.differs(seen, self.cfg.scene_change_m) {
            self.progress.new_object(&mut self.planner)?;
            tracing::info!(
                object_id = self.progress.object_id,
                "the scene changed after the place (an object of {} where {} was placed): a new object, a new context",
                size(seen),
                size(&placed)
            );
        } else {
            tracing::info!(
                object_id = self.progress.object_id,
                context = self.planner.adaptation.count(),
                "the placed object is back ({} against {}): its context goes on",
                size(seen),
                size(&placed)
            );
        }
        Ok(())
    }

    /// Waits for a frame, an outcome or 50 ms; true on SIGINT/SIGTERM.
    fn wait(&self, bus: &condex_bus::Bus) -> Result<bool> {
        let attach = |e| anyhow::anyhow!("waiting for frames: {e:?}");
        let _frames = self.waitset.attach_notification(self.frames.listener()).map_err(attach)?;
        let _outcomes = self.waitset.attach_notification(self.outcomes.listener()).map_err(attach)?;
        let _tick = self.waitset.attach_interval(Duration::from_millis(50)).map_err(attach)?;
        let stop = match self.waitset.wait_and_process_once(|_| CallbackProgression::Continue) {
            Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest) => true,
            // An interrupted wait: SIGINT/SIGTERM (taken now, before another step plans), or
            // another signal (the process was stopped and continued), after which it goes on.
            Ok(iceoryx2::waitset::WaitSetRunResult::Interrupt) => bus.termination_requested(),
            Ok(_) => false,
            Err(e) => bail!("waiting for frames: {e:?}"),
        };
        self.frames.clear_events();
        self.outcomes.clear_events();
        Ok(stop)
    }

    /// Plans on the newest frame if it was taken `settle_ms` after the arm came to rest
    /// (`rest_since_ns`), and sends the command.
    fn plan(&mut self, arm_now: &ArmState, rest_since_ns: u64) -> Result<()> {
        let Some(frame) = self.frames.latest()? else { return Ok(()) };
        // A frame that arrived after the arm came to rest and the object settled. Its
        // arrival stamp (this host's clock) rather than its capture stamp (the camera
        // host's): a planner on a remote machine (behind the zenoh bridge) compares
        // times of one clock. Arrival is a few ms after capture.
        if frame.header.stamp_ns < rest_since_ns + self.cfg.settle_ms * 1_000_000 {
            return Ok(());
        }
        let [fx, fy, cx, cy] = frame.intrinsics;
        let frame_k = condex_camera::CameraIntrinsics { width: frame.width, height: frame.height, fx, fy, cx, cy };
        if !frame_k.agrees_with(&self.planner.intrinsics) {
            anyhow::bail!(
                "the depth frames carry the camera's intrinsics {}, but the planner's camera calibration (calibration.camera) has {}: grasps would land in the wrong place; give camera-ingest and grasp-planner the same calibration",
                frame_k.describe(),
                self.planner.intrinsics.describe()
            );
        }
        let started = Instant::now();
        let image = DepthImage { width: frame.width, height: frame.height, depth_m: frame.pixels().to_vec() };
        let frame_stamp = frame.capture_stamp_ns;
        drop(frame);
        // Under the scene-change rule, the object seen (none on an empty table: the plan below
        // says so, and the comparison waits for an object).
        let shape = if self.cfg.context_rule == ContextRule::SceneChange { self.planner.object_shape(&image) } else { None };
        if let Some(seen) = &shape {
            self.compare_with_the_placed_object(seen)?;
        }
        let base_from_camera = self.mount.base_from_camera(&arm_now.tcp_in_base.to_isometry());
        let planner = &mut self.planner;
        planner.seed_for_grasp(self.next_grasp_id);
        let candidates = match planner.plan(&image, &base_from_camera)? {
            Ok(c) => c,
            Err(why) => {
                // Said once per kind, not 30 times a second.
                let text = why.to_string();
                if self.last_no_grasp.as_deref() != Some(&text) {
                    tracing::warn!(object_id = self.progress.object_id, "no grasp on this frame: {text}");
                    self.last_no_grasp = Some(text);
                }
                return Ok(());
            }
        };
        self.last_no_grasp = None;
        let best = &candidates[0];
        let attempt = self.progress.attempts + 1;
        let (grasp_id, object_id) = (self.next_grasp_id, self.progress.object_id);
        self.next_grasp_id += 1;
        self.planned_shape = shape.map(|s| (grasp_id, s));
        // What was scored (best first), then the command: a recording shows both.
        self.scored.send_with(|m| {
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
        self.commands.send_with(|m| {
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
        let t = self.planner.last_timing;
        tracing::info!(
            object_id,
            attempt,
            grasp_id,
            quality = best.quality,
            scored = t.scored,
            context = self.planner.adaptation.count(),
            "planned in {:.1} ms (segment {:.1}, sample {:.1}, crop {:.1}, score {:.1}; frame to command {:.1} ms)",
            started.elapsed().as_secs_f64() * 1e3,
            t.segment_ms,
            t.sample_ms,
            t.crop_ms,
            t.score_ms,
            now_ns().saturating_sub(frame_stamp) as f64 * 1e-6
        );
        self.state = State::Executing { grasp_id, since: Instant::now(), moved: false, rest_since: None };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_motion::Robot;
    use condex_planner::{Candidate, NoGrasp};
    use nalgebra::Isometry3;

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
        let model = condex_planner::load_checkpoint(&repo(checkpoint), method).unwrap();
        let camera = CameraCalibration::load(&repo("calibration/sim_camera.toml")).unwrap();
        let sim = condex_sim::SimConfig::default();
        Planner::new(model, &camera, &sim.gripper, sim.sampler, Policy::Rank, 100, 0).unwrap()
    }

    /// `grasp_planner.inference`: each value takes the kernel it names where the CPU has it
    /// and is an error naming the field where it does not; `auto` takes the fastest here.
    #[test]
    fn inference_takes_the_kernel_it_names_or_says_why_not() {
        let mut config = CellConfig::load(None).unwrap();
        let g = &mut config.grasp_planner;
        g.condex_checkpoint = repo("models/letters-condex-attentive.safetensors");
        for path in [&mut config.calibration.camera, &mut config.calibration.hand_eye] {
            *path = repo(&path.to_string_lossy());
        }
        for inference in [Inference::Auto, Inference::Bf16, Inference::Avx2, Inference::F32] {
            config.grasp_planner.inference = inference;
            let wanted = inference.kernel().unwrap_or_else(TrunkKernel::best_available);
            match PlannerSetup::load(&config) {
                Ok(setup) => {
                    assert!(wanted.available(), "{inference:?}: took a kernel this CPU lacks");
                    assert_eq!(setup.model.net.inference_kernel(), wanted, "{inference:?}");
                }
                Err(e) => {
                    let e = format!("{e:#}");
                    assert!(!wanted.available(), "{inference:?}: {e}");
                    assert!(e.contains("grasp_planner.inference") && e.contains(inference.name()), "{e}");
                }
            }
        }
        // `cuda`: the checkpoint on the GPU, or an error naming the field and what is missing.
        config.grasp_planner.inference = Inference::Cuda;
        match PlannerSetup::load(&config) {
            Ok(setup) => assert!(setup.model.device().is_cuda() && setup.model.net.inference_path().starts_with("cuda")),
            Err(e) => {
                let e = format!("{e:#}");
                assert!(e.contains("grasp_planner.inference") && e.contains("cuda"), "{e}");
                if !condex_model::CUDA_BUILT {
                    assert!(e.contains("--features cuda"), "{e}");
                }
            }
        }
    }

    /// The sim camera's frame of the cell's first object (Letters S 0 at its placement).
    fn frame() -> (DepthImage, Isometry3<f64>) {
        let config = CellConfig::load(None).unwrap();
        let sim = condex_sim::SimConfig::default();
        let robot = Robot::panda();
        let mut hw = condex_hw_sim::SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
        let object = crate::nodes::sim_hw::configured_object(&config.sim_hw, &sim, 0).unwrap();
        hw.set_object(&object, &condex_sim::collect::Collector::placement(&object));
        let mut camera = condex_hw_sim::SimCamera::new(CameraCalibration::sim_default(), sim.camera.noise, 0);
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
        assert!(progress.apply(&mut p, &outcome_of(&outcome(1, 1, 1, false, &failed)), 3, ContextRule::PerObject).unwrap());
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
        for (checkpoint, must_move) in [("models/letters-condex-attentive.safetensors", true), ("models/letters-condex.safetensors", false)]
        {
            let mut p = planner_of(checkpoint, Method::Condex);
            p.seed_for_grasp(1);
            let failed = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
            p.add_outcome(&failed.crop, failed.grasp.depth_m as f32, false, &failed.grasp_in_base).unwrap();
            p.seed_for_grasp(1);
            let second = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
            let gap_m = (second.grasp_in_base.translation.vector - failed.grasp_in_base.translation.vector).norm();
            let turn_deg = (second.grasp.angle_rad - failed.grasp.angle_rad).to_degrees();
            let same = gap_m < 1e-3 && turn_deg.abs() < 1.0;
            eprintln!(
                "{checkpoint}: regrasp {:.1} mm and {turn_deg:.1} deg from the failed grasp (quality {:.3}, the failed one {:.3} before)",
                gap_m * 1e3,
                second.quality,
                failed.quality
            );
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
            assert!(progress.apply(&mut p, &outcome_of(o), 3, ContextRule::PerObject).unwrap());
        }
        assert_eq!(progress, Progress { object_id: 2, attempts: 2, last_grasp_id: 3 });
        assert_eq!(p.adaptation.count(), 2, "object 2's two failures are its context");
        // Seen again (the history of a second subscriber): ignored.
        assert!(!progress.apply(&mut p, &outcome_of(&history[2]), 3, ContextRule::PerObject).unwrap());
        // The third failure ends the object: the next starts empty.
        assert!(progress.apply(&mut p, &outcome_of(&outcome(4, 2, 3, false, &c)), 3, ContextRule::PerObject).unwrap());
        assert_eq!(progress, Progress { object_id: 3, attempts: 0, last_grasp_id: 4 });
        assert_eq!(p.adaptation.count(), 0);
    }

    #[test]
    fn under_the_operator_rule_the_context_accumulates_until_a_new_object_is_called() {
        let (image, base_from_camera) = frame();
        let mut p = planner(Method::Condex);
        let c = p.plan(&image, &base_from_camera).unwrap().unwrap().remove(0);
        let mut progress = Progress::default();
        // The paper's real-robot protocol: the same object, success or not, past max_attempts.
        for (k, success) in [true, false, true, true].into_iter().enumerate() {
            let o = outcome(k as u64 + 1, 1, k as u32 + 1, success, &c);
            assert!(progress.apply(&mut p, &outcome_of(&o), 3, ContextRule::Operator).unwrap());
        }
        assert_eq!(progress, Progress { object_id: 1, attempts: 4, last_grasp_id: 4 });
        assert_eq!(p.adaptation.count(), 4, "every trial is context");
        // The operator says a new object is on the table.
        progress.new_object(&mut p).unwrap();
        assert_eq!(progress, Progress { object_id: 2, attempts: 0, last_grasp_id: 4 });
        assert_eq!(p.adaptation.count(), 0);
        // The grasp that was under way when the call came reports on the old object: the
        // call stands, and it is no context of the new one.
        assert!(progress.apply(&mut p, &outcome_of(&outcome(5, 1, 5, false, &c)), 3, ContextRule::Operator).unwrap());
        assert_eq!(progress, Progress { object_id: 2, attempts: 0, last_grasp_id: 5 });
        assert_eq!(p.adaptation.count(), 0);
        // Under the per-object rule a call works too, and a success still ends the object.
        assert!(progress.apply(&mut p, &outcome_of(&outcome(6, 2, 1, true, &c)), 3, ContextRule::PerObject).unwrap());
        assert_eq!(progress.object_id, 3);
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
        let mut camera = condex_hw_sim::SimCamera::new(CameraCalibration::sim_default(), condex_camera::DepthNoise::none(), 0);
        let empty = camera.render(None);
        let (_, base_from_camera) = frame();
        assert!(matches!(p.plan(&empty, &base_from_camera).unwrap(), Err(NoGrasp::NoObject)));
    }
}
