//! The grasp planner as a library: a depth image, the camera calibration and the object's
//! context trials in, a ranked list of grasps in the robot base frame out. No bus, no
//! processes, no physics engine: the cell's `grasp-planner` node, a ROS 2 node, a GPU service
//! or a notebook all call the same [`Planner`].
//!
//! On a depth image it segments the object from the table (a plane fit seeded by the
//! calibration), samples antipodal candidates on the object, crops and scores them with the
//! online ConDex adaptation state (or DexNet, or IGML), and picks one ([`Policy::Rank`], or
//! gqcnn's cross-entropy method [`Policy::Cem`]). Each executed grasp's outcome is added to the
//! object's context in O(1) ([`Planner::add_outcome`]: one encoder pass and a running mean),
//! so after a failure the next grasp is chosen with what the failure taught. DexNet has no
//! context: after a failure it takes its best candidate at least `dexnet_exclusion_m` away
//! from every failed grasp of the object, so the comparison is fair. [`Progress`] rebuilds
//! the current object and its context from a history of outcomes (a restarted planner).
//!
//! ```no_run
//! use condex_camera::{CameraCalibration, DepthImage};
//! use condex_grasp::{AntipodalConfig, GripperConfig};
//! use condex_model::Method;
//! use condex_planner::{Planner, Policy, load_checkpoint};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let model = load_checkpoint("models/letters-condex-attentive.safetensors".as_ref(), Method::Condex)?;
//! let camera = CameraCalibration::load("calibration/sim_camera.toml".as_ref())?;
//! let sim: toml::Table = toml::from_str(&std::fs::read_to_string("config/sim.toml")?)?;
//! let hand: GripperConfig = sim["gripper"].clone().try_into()?;
//! let sampler: AntipodalConfig = sim["sampler"].clone().try_into()?;
//! let mut planner = Planner::new(model, &camera, &hand, sampler, Policy::Rank, 100, 0)?;
//!
//! let image = DepthImage { width: 640, height: 480, depth_m: vec![0.7; 640 * 480] };
//! let base_from_camera = nalgebra::Isometry3::identity();
//! match planner.plan(&image, &base_from_camera)? {
//!     Ok(candidates) => println!("best grasp in the base frame: {}", candidates[0].grasp_in_base),
//!     Err(why) => println!("no grasp: {why}"),
//! }
//! // The robot tried the best grasp and it failed: the next plan knows.
//! # let best = planner.plan(&image, &base_from_camera)?.unwrap().remove(0);
//! planner.add_outcome(&best.crop, best.grasp.depth_m as f32, false, &best.grasp_in_base)?;
//! # Ok(())
//! # }
//! ```

use candle_core::Device;
use condex_camera::{CameraCalibration, DepthImage};
pub use condex_grasp::segment::ObjectShape;
use condex_grasp::segment::{Plane, Roi, SegmentConfig, grow, sample_antipodal_in_roi, segment_object};
use condex_grasp::{AntipodalConfig, FingerFootprint, GripperConfig, ImageGrasp, grasp_crop};
use condex_model::{AdaptationState, Method, Model, ModelError};
use condex_motion::Robot;
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Every failure of the planner; file-related ones name the file.
#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("grasp planner checkpoint {path} not found: train one (`condex train --data DIR --method {method} --out {path}`) or set the grasp_planner checkpoint in the cell config", method = .method.name())]
    CheckpointMissing { path: PathBuf, method: Method },
    #[error("{path} holds a {found} network; the {want} planner needs a {want} checkpoint", found = .found.name(), want = .want.name())]
    WrongMethod { path: PathBuf, found: Method, want: Method },
    #[error("loading {path}: {source}")]
    Load { path: PathBuf, source: ModelError },
    #[error("scoring: {0}")]
    Tensor(#[from] candle_core::Error),
}

pub type Result<T, E = PlannerError> = std::result::Result<T, E>;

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
    /// Scored candidates per frame (the rank policy's, the CEM's seeds).
    pub fn seeds(&self, num_candidates: usize) -> usize {
        match *self {
            Policy::Rank => num_candidates,
            Policy::Cem { seeds, .. } => seeds,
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
    pub sampler: AntipodalConfig,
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
    #[error(
        "no object on the table: no pixel stands above the table plane (or the camera calibration does not see the table where it says)"
    )]
    NoObject,
    #[error("no antipodal candidate on the object")]
    NoCandidate,
    #[error("every candidate lies within {0} m of a failed grasp")]
    AllExcluded(f64),
}

impl Planner {
    /// A planner for `model` on the camera of `calibration`, sampling for the hand `gripper`
    /// (the fingers' footprint and opening) with `sampler`, `candidates` candidates a frame.
    pub fn new(
        model: Model,
        calibration: &CameraCalibration,
        gripper: &GripperConfig,
        sampler: AntipodalConfig,
        policy: Policy,
        candidates: usize,
        seed: u64,
    ) -> Result<Self> {
        let adaptation = AdaptationState::new(&model.net, &model.device())?;
        let robot = Robot::panda();
        let mut sampler = sampler;
        sampler.max_candidates = candidates;
        Ok(Self {
            model,
            adaptation,
            intrinsics: calibration.intrinsics,
            table_in_camera: Plane::table_in_camera(&calibration.world_from_camera, 0.0),
            segment: SegmentConfig::default(),
            sampler,
            fingers: gripper.footprint(),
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
        self.rng = condex_dataset::seeds::rng_for(self.seed, &["grasp-planner", &grasp_id.to_string()]);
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

    /// The shape of the object on `image` (`None` on an empty table): what
    /// [`ContextRule::SceneChange`] compares.
    pub fn object_shape(&self, image: &DepthImage) -> Option<ObjectShape> {
        let seg = segment_object(image, &self.intrinsics, &self.table_in_camera, &self.segment)?;
        ObjectShape::of(image, &self.intrinsics, &seg, &self.segment)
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
        let seeds = self.policy.seeds(self.sampler.max_candidates);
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
    fn score(
        &mut self,
        image: &DepthImage,
        grasps: Vec<ImageGrasp>,
        timing: &mut PlanTiming,
    ) -> Result<Vec<((ImageGrasp, [f32; 1024]), f32)>> {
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
            let inside = g.center_px[0] >= roi.u0 as f64
                && g.center_px[0] < roi.u1 as f64
                && g.center_px[1] >= roi.v0 as f64
                && g.center_px[1] < roi.v1 as f64;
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

/// Loads the checkpoint at `path` for scoring on the CPU; it must hold a `want` network.
pub fn load_checkpoint(path: &Path, want: Method) -> Result<Model> {
    load_checkpoint_on(path, want, &Device::Cpu)
}

/// [`load_checkpoint`] onto `device` (a GPU: `condex_model::device`); the planner scores
/// where its model is.
pub fn load_checkpoint_on(path: &Path, want: Method, device: &Device) -> Result<Model> {
    if !path.exists() {
        return Err(PlannerError::CheckpointMissing { path: path.to_owned(), method: want });
    }
    let (model, _) = Model::load(path, device).map_err(|source| PlannerError::Load { path: path.to_owned(), source })?;
    if model.net.method != want {
        return Err(PlannerError::WrongMethod { path: path.to_owned(), found: model.net.method, want });
    }
    Ok(model)
}

/// One executed grasp's result, as the robot reports it.
#[derive(Clone, Copy, Debug)]
pub struct Outcome<'a> {
    pub grasp_id: u64,
    /// 0: an outcome whose grasp command the robot did not see (no context).
    pub object_id: u64,
    pub attempt: u32,
    pub success: bool,
    /// The grasp's crop and gripper depth, as they were scored.
    pub crop: &'a [f32],
    pub depth_m: f32,
    pub grasp_in_base: Isometry3<f64>,
}

/// When the planner starts a new context (a new object). A real cell has no simulator to say
/// which object is on the table: either the attempts rule stands in for it, or the operator
/// says so.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContextRule {
    /// After a success or `max_attempts` failures (the simulated cell places its next object
    /// then), and whenever the operator says so.
    #[default]
    PerObject,
    /// Only when the operator says so (`condex cell new-object`): the same object grasped
    /// again and again with its context accumulating, as in the paper's real-robot trials.
    Operator,
    /// When the scene changed after a successful place (the object on the table is not the
    /// size the placed one was: [`ObjectShape::differs`]), and whenever the operator says
    /// so. The same object put back keeps its context; another object of the same shape
    /// needs the operator.
    SceneChange,
}

impl ContextRule {
    pub fn name(self) -> &'static str {
        match self {
            ContextRule::PerObject => "per-object",
            ContextRule::Operator => "operator",
            ContextRule::SceneChange => "scene-change",
        }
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
    /// the planner's context; under [`ContextRule::PerObject`] a success or the last allowed
    /// failure then starts the next object. Returns whether it was new.
    pub fn apply(&mut self, planner: &mut Planner, o: &Outcome, max_attempts: u32, rule: ContextRule) -> Result<bool> {
        if o.grasp_id <= self.last_grasp_id {
            return Ok(false);
        }
        self.last_grasp_id = o.grasp_id;
        if o.object_id == 0 {
            tracing::warn!(grasp_id = o.grasp_id, "an outcome without its grasp command (arm-control did not see it): not context");
            return Ok(false);
        }
        if o.object_id < self.object_id {
            // The outcome of a grasp planned before the operator called a new object: not
            // the new object's context, and the call stands.
            tracing::info!(grasp_id = o.grasp_id, object_id = o.object_id, "an outcome of the previous object: not context");
            return Ok(true);
        }
        if o.object_id != self.object_id {
            // Outcomes of an object this process did not plan from its first attempt: a
            // restart. Its context is rebuilt from them.
            planner.reset()?;
            self.object_id = o.object_id;
        }
        self.attempts = o.attempt;
        planner.add_outcome(o.crop, o.depth_m, o.success, &o.grasp_in_base)?;
        if rule == ContextRule::PerObject && (o.success || o.attempt >= max_attempts) {
            if !o.success {
                tracing::warn!(object_id = o.object_id, "giving up on the object after {} attempts", o.attempt);
            }
            self.new_object(planner)?;
        }
        Ok(true)
    }

    /// A new object: its grasps start with an empty context.
    pub fn new_object(&mut self, planner: &mut Planner) -> Result<()> {
        self.object_id += 1;
        self.attempts = 0;
        planner.reset()
    }
}
