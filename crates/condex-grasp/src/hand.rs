//! The parallel-jaw hand's geometry and force settings: one description shared by the physics
//! simulator (its fingers), the sampler (the fingers' image footprint), the planner and the
//! cell's trajectory (how far the fingers open for an approach). It is the `[gripper]`
//! section of `config/sim.toml`, the hand that labeled the training data.

use crate::FingerFootprint;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    pub max_opening_m: f64,
    pub max_force_n: f64,
    pub grasp_force_n: f64,
    pub close_speed_m_s: f64,
    pub finger_length_m: f64,
    pub pad_width_m: f64,
    pub finger_thickness_m: f64,
    pub finger_mass_kg: f64,
    pub finger_friction: f64,
    pub palm_extents_m: [f64; 3],
    pub approach_clearance_m: f64,
}

impl GripperConfig {
    /// The fingers' opening for the approach to a grasp of `grasp_width_m`: the width plus
    /// `approach_clearance_m` on each side, at most `max_opening_m`. The grasp trial, the
    /// sampler's finger footprint and the cell's trajectory all open this wide.
    pub fn approach_opening_m(&self, grasp_width_m: f64) -> f64 {
        (grasp_width_m + 2.0 * self.approach_clearance_m).min(self.max_opening_m)
    }

    /// The open fingers' footprint, for the sampler's image-space collision check.
    pub fn footprint(&self) -> FingerFootprint {
        FingerFootprint {
            thickness_m: self.finger_thickness_m,
            width_m: self.pad_width_m,
            clearance_m: self.approach_clearance_m,
            length_m: self.finger_length_m,
            max_opening_m: self.max_opening_m,
        }
    }
}
