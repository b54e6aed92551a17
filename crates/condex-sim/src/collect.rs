//! Data collection for one object, the paper's protocol: settle the object (random yaw),
//! render one noisy depth image from a random camera height, sample antipodal candidates on
//! it, execute `collection.trials_per_object` of them chosen at random in the physics
//! simulator, and keep (crop x, gripper depth z, label y, grasp pose) of each. Every random
//! choice is drawn from the object's own seed, so results do not depend on scheduling.

use crate::SimConfig;
use crate::engine::{GraspEngine, Settled};
use crate::object::ObjectModel;
use crate::physics::{GraspSimulator, TrialOutcome};
use crate::render::{Mesh, render_depth};
use crate::seeds::{rng_for, uniform};
use condex_camera::{CameraCalibration, CameraIntrinsics, DepthImage};
use condex_grasp::{DepthCrop, ImageGrasp, WorldGrasp, grasp_crop, sample_antipodal};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::RngExt;
use rand::seq::SliceRandom;

/// One executed grasp.
#[derive(Clone, Debug)]
pub struct Trial {
    pub crop: DepthCrop,
    pub grasp: ImageGrasp,
    pub grasp_in_world: WorldGrasp,
    pub outcome: TrialOutcome,
}

/// Everything collected on one object.
#[derive(Clone, Debug)]
pub struct ObjectTrials {
    pub candidates: usize,
    pub camera_height_m: f64,
    pub world_from_camera: Isometry3<f64>,
    pub world_from_object: Isometry3<f64>,
    pub trials: Vec<Trial>,
    /// The depth image the candidates were sampled on (noisy).
    pub depth: DepthImage,
}

/// The scene of one object: its settled pose, camera and image, ready for trials.
pub struct Scene<S> {
    pub settled: S,
    pub world_from_camera: Isometry3<f64>,
    pub camera_height_m: f64,
    pub depth: DepthImage,
}

/// Collects trials in one engine (rapier unless said); one per worker thread (it owns the
/// engine's world).
pub struct Collector<E = GraspSimulator> {
    sim: E,
    intrinsics: CameraIntrinsics,
}

impl Collector<GraspSimulator> {
    pub fn new(config: &SimConfig, intrinsics: CameraIntrinsics) -> Self {
        Self { sim: GraspSimulator::new(config), intrinsics }
    }
}

impl Collector {
    /// `object` with the collection's `seed` mixed into its own seed: every random choice of
    /// its collection (placement, camera, noise, grasps) then depends on both.
    pub fn seeded(object: &ObjectModel, seed: u64) -> ObjectModel {
        let mut object = object.clone();
        object.seed = crate::seeds::derive_seed(seed, &[&object.seed.to_string()]);
        object
    }

    /// The pose an object is placed at for collection: a random yaw about the table origin
    /// and a few millimeters of offset, from the object's seed.
    pub fn placement(object: &ObjectModel) -> Isometry3<f64> {
        let mut rng = rng_for(object.seed, &["placement"]);
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let dx = rng.random_range(-0.01..0.01);
        let dy = rng.random_range(-0.01..0.01);
        Isometry3::from_parts(Translation3::new(dx, dy, 0.0), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
    }
}

impl<E: GraspEngine> Collector<E> {
    /// A collector on `engine`.
    pub fn with_engine(engine: E, intrinsics: CameraIntrinsics) -> Self {
        Self { sim: engine, intrinsics }
    }

    pub fn simulator(&mut self) -> &mut E {
        &mut self.sim
    }

    /// Settles `object` at `world_from_object` and renders its depth image.
    pub fn scene(&mut self, object: &ObjectModel, world_from_object: &Isometry3<f64>) -> Result<Scene<E::Settled>, crate::SimError> {
        let config = self.sim.config().clone();
        let settled = self.sim.settle_object(object, world_from_object)?;
        let mut rng = rng_for(object.seed, &["camera"]);
        let camera_height_m = uniform(&mut rng, config.camera.height_m);
        let world_from_camera = CameraCalibration::looking_down(camera_height_m);
        let mesh = Mesh::of_object(object).transformed(&settled.world_from_object());
        let mut depth = render_depth(&self.intrinsics, &world_from_camera, &[&mesh]);
        config.camera.noise.apply(&mut depth, &mut rng);
        Ok(Scene { settled, world_from_camera, camera_height_m, depth })
    }

    /// The paper's protocol on one object.
    pub fn collect(&mut self, object: &ObjectModel) -> Result<ObjectTrials, crate::SimError> {
        let config = self.sim.config().clone();
        let world_from_object = Collector::placement(object);
        let scene = self.scene(object, &world_from_object)?;
        let mut rng = rng_for(object.seed, &["grasps"]);
        let fingers = config.gripper.footprint();
        let mut candidates = sample_antipodal(&scene.depth, &self.intrinsics, &config.sampler, Some(&fingers), &mut rng);
        let count = candidates.len();
        candidates.shuffle(&mut rng);
        candidates.truncate(config.collection.trials_per_object as usize);
        let trials = candidates
            .into_iter()
            .map(|grasp| {
                let grasp_in_world = grasp.to_world(&self.intrinsics, &scene.world_from_camera);
                let outcome = self.sim.trial(&scene.settled, &grasp_in_world);
                Trial { crop: grasp_crop(&scene.depth, &grasp), grasp, grasp_in_world, outcome }
            })
            .collect();
        Ok(ObjectTrials {
            candidates: count,
            camera_height_m: scene.camera_height_m,
            world_from_camera: scene.world_from_camera,
            world_from_object: scene.settled.world_from_object(),
            trials,
            depth: scene.depth,
        })
    }

    /// The physics sensitivity check: the same world grasps on the object's homogeneous
    /// twin (same shape and mass, uniform density, mean friction), placed the same way.
    /// Returns the twin's outcomes, in order.
    pub fn rerun_homogeneous(&mut self, object: &ObjectModel, trials: &ObjectTrials) -> Result<Vec<TrialOutcome>, crate::SimError> {
        let grasps: Vec<WorldGrasp> = trials.trials.iter().map(|t| t.grasp_in_world).collect();
        self.rerun(&object.homogenized(), &Collector::placement(object), &grasps)
    }

    /// `grasps` on `object` settled at `world_from_object` (the same grasps in another
    /// engine, or on a twin). Returns the outcomes, in order.
    pub fn rerun(
        &mut self,
        object: &ObjectModel,
        world_from_object: &Isometry3<f64>,
        grasps: &[WorldGrasp],
    ) -> Result<Vec<TrialOutcome>, crate::SimError> {
        let settled = self.sim.settle_object(object, world_from_object)?;
        Ok(grasps.iter().map(|g| self.sim.trial(&settled, g)).collect())
    }
}
