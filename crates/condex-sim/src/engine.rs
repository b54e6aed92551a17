//! The engine seam: the grasp trial runs on rapier (pure Rust, always built) or on MuJoCo
//! (the `mujoco` cargo feature). Both take the same objects, gripper and trial config and
//! judge with the same rule (`crate::trial`), so their labels compare like for like.

use crate::SimError;
use crate::config::SimConfig;
use crate::object::ObjectModel;
use crate::physics::{GraspSimulator, SettledObject, TrialOutcome};
use condex_grasp::WorldGrasp;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// A physics engine for the grasp trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Engine {
    /// rapier3d 0.36 (the engine every shipped dataset was labeled in).
    #[default]
    Rapier,
    /// MuJoCo 3.17.0 through mujoco-rs.
    Mujoco,
}

impl Engine {
    pub const ALL: [Engine; 2] = [Engine::Rapier, Engine::Mujoco];

    pub fn name(self) -> &'static str {
        match self {
            Engine::Rapier => "rapier",
            Engine::Mujoco => "mujoco",
        }
    }

    /// Whether this build carries the engine.
    pub fn built(self) -> bool {
        match self {
            Engine::Rapier => true,
            Engine::Mujoco => cfg!(feature = "mujoco"),
        }
    }

    /// Checks that the engine can run here, before any work starts; returns its version.
    /// MuJoCo: this build has the feature and the libmujoco it loaded is 3.17.0.
    pub fn check(self) -> Result<String, SimError> {
        match self {
            Engine::Rapier => Ok("rapier3d 0.36".into()),
            #[cfg(feature = "mujoco")]
            Engine::Mujoco => crate::mujoco::check_library(),
            #[cfg(not(feature = "mujoco"))]
            Engine::Mujoco => Err(SimError::Engine {
                engine: "mujoco",
                message: "this condex was built without it: run scripts/mujoco/setup.sh, then build with \
                          `MUJOCO_DYNAMIC_LINK_DIR=$PWD/target/mujoco/lib cargo build --release --features mujoco` \
                          (MUJOCO_DYNAMIC_LINK_DIR: the absolute directory holding libmujoco.so.3.17.0)"
                    .into(),
            }),
        }
    }
}

impl std::fmt::Display for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Engine {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "rapier" => Ok(Self::Rapier),
            "mujoco" => Ok(Self::Mujoco),
            other => Err(format!("unknown engine `{other}`: use `rapier` or `mujoco`")),
        }
    }
}

/// An object at rest in an engine's world, ready for any number of trials.
pub trait Settled {
    /// The object's pose at rest.
    fn world_from_object(&self) -> Isometry3<f64>;
}

/// The grasp trial in one engine: settle an object once, then run trials from that state.
/// Each trial starts from the same settled state, so its outcome does not depend on which
/// trials ran before.
pub trait GraspEngine {
    type Settled: Settled;
    fn engine(&self) -> Engine;
    fn config(&self) -> &SimConfig;
    /// Places `object` on the table at `world_from_object` (its z = 0 plane on the table) and
    /// steps until it rests.
    fn settle_object(&mut self, object: &ObjectModel, world_from_object: &Isometry3<f64>) -> Result<Self::Settled, SimError>;
    /// One top-down grasp on a settled object.
    fn trial(&mut self, settled: &Self::Settled, grasp: &WorldGrasp) -> TrialOutcome;
}

impl Settled for SettledObject {
    fn world_from_object(&self) -> Isometry3<f64> {
        self.world_from_object
    }
}

impl GraspEngine for GraspSimulator {
    type Settled = SettledObject;
    fn engine(&self) -> Engine {
        Engine::Rapier
    }
    fn config(&self) -> &SimConfig {
        GraspSimulator::config(self)
    }
    fn settle_object(&mut self, object: &ObjectModel, world_from_object: &Isometry3<f64>) -> Result<SettledObject, SimError> {
        Ok(self.settle(object, world_from_object))
    }
    fn trial(&mut self, settled: &SettledObject, grasp: &WorldGrasp) -> TrialOutcome {
        self.run_trial(settled, grasp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back() {
        for e in Engine::ALL {
            assert_eq!(e.name().parse::<Engine>().unwrap(), e);
        }
        assert!("bullet".parse::<Engine>().unwrap_err().contains("rapier"));
        assert!(Engine::Rapier.check().is_ok());
    }

    #[cfg(not(feature = "mujoco"))]
    #[test]
    fn mujoco_without_the_feature_says_how_to_build_it() {
        let e = Engine::Mujoco.check().unwrap_err().to_string();
        assert!(e.contains("--features mujoco") && e.contains("MUJOCO_DYNAMIC_LINK_DIR"), "{e}");
    }
}
