//! `config/sim.toml`: every range and setting of object generation, physics, the gripper,
//! the grasp trial, the camera and data collection. The repository's file is embedded as the
//! default, so the binary runs without one.

use crate::SimError;
use condex_camera::DepthNoise;
pub use condex_grasp::{AntipodalConfig, GripperConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The embedded default (`config/sim.toml`).
pub const DEFAULT_SIM_TOML: &str = include_str!("../../../config/sim.toml");

/// A closed interval `[low, high]`.
pub type Range = [f64; 2];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LettersConfig {
    pub categories: Vec<String>,
    pub cross_category: Vec<String>,
    pub instances_per_category: u32,
    pub ic_fraction: f64,
    pub cell_pitch_m: Range,
    pub cube_edge_fraction: Range,
    /// Log-uniform.
    pub density_kg_m3: Range,
    pub friction: Range,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BottlesConfig {
    pub cross_category: Vec<String>,
    pub variants_per_shape: u32,
    pub ic_fraction: f64,
    pub scale: Range,
    pub fill_fraction: Range,
    pub dense_density_kg_m3: Range,
    pub light_density_kg_m3: Range,
    pub dense_friction: Range,
    pub light_friction: Range,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsConfig {
    pub rate_hz: f64,
    pub solver_iterations: usize,
    pub contact_natural_frequency_hz: f64,
    pub table_friction: f64,
    pub settle_max_steps: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialConfig {
    pub close_time_s: f64,
    pub lift_height_m: f64,
    pub lift_time_s: f64,
    pub hold_time_s: f64,
    pub shake_amplitude_m: f64,
    pub shake_frequency_hz: f64,
    pub shake_time_s: f64,
    pub max_tilt_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub height_m: Range,
    pub noise: DepthNoise,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectionConfig {
    pub trials_per_object: u32,
}

/// The MuJoCo engine's own settings (`condex collect --engine mujoco`); rapier does not use
/// them (they are checked all the same). What each value is and why it was chosen:
/// `config/sim.toml` and docs/architecture.md ("A second engine").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MujocoConfig {
    /// MuJoCo's time step, s.
    pub timestep_s: f64,
    /// Contact `solref`: time constant (s) and damping ratio.
    pub solref: [f64; 2],
    /// Contact `solimp`: dmin, dmax, width (m), midpoint, power.
    pub solimp: [f64; 5],
    /// Contact dimensionality of cylinders and capsules: 3 (sliding friction), 4 (and
    /// torsional) or 6 (and rolling). Boxes always get 3: a face on a face gets several
    /// points, which resist twisting by themselves.
    pub condim: u32,
    /// Torsional friction as a length: a contact's torsional coefficient is its sliding one
    /// times this (a line contact of length L resists twisting with about mu N L / 4).
    pub torsional_length_m: f64,
    /// Rolling friction as a length (used with `condim = 6`), times the sliding coefficient.
    pub rolling_length_m: f64,
    /// Ratio of frictional to normal constraint impedance (MuJoCo's `impratio`; > 1 makes
    /// slip under a grasp rarer, with elliptic cones).
    pub impratio: f64,
    /// Gain of each finger's velocity actuator, N per (m/s); the force is capped at
    /// `gripper.grasp_force_n`.
    pub finger_kv: f64,
}

impl Default for MujocoConfig {
    fn default() -> Self {
        SimConfig::default().mujoco
    }
}

/// The whole simulation config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub letters: LettersConfig,
    pub bottles: BottlesConfig,
    pub physics: PhysicsConfig,
    pub gripper: GripperConfig,
    pub trial: TrialConfig,
    pub camera: CameraConfig,
    pub sampler: AntipodalConfig,
    pub collection: CollectionConfig,
    /// Absent in configs written before the MuJoCo engine: the embedded default's.
    #[serde(default)]
    pub mujoco: MujocoConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self::from_toml_str(DEFAULT_SIM_TOML, Path::new("<embedded config/sim.toml>")).expect("the embedded config/sim.toml is valid")
    }
}

struct Check<'a> {
    path: &'a Path,
}

impl Check<'_> {
    fn err(&self, field: &str, message: impl Into<String>) -> SimError {
        SimError::Config { path: self.path.to_owned(), field: field.into(), message: message.into() }
    }
    fn range(&self, field: &str, r: Range, min: f64, max: f64) -> Result<(), SimError> {
        let [lo, hi] = r;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min && hi <= max) {
            return Err(self.err(field, format!("[{lo}, {hi}] must be [low, high] with {min} <= low <= high <= {max}")));
        }
        Ok(())
    }
    /// A value in (0, max], or [0, max] with `zero_allowed`: a plausible physical quantity.
    fn within(&self, field: &str, v: f64, zero_allowed: bool, max: f64) -> Result<(), SimError> {
        let low_ok = if zero_allowed { v >= 0.0 } else { v > 0.0 };
        if v.is_finite() && low_ok && v <= max {
            Ok(())
        } else {
            let low = if zero_allowed { "[0" } else { "(0" };
            Err(self.err(field, format!("{v} is not in {low}, {max}]")))
        }
    }
    fn fraction(&self, field: &str, v: f64) -> Result<(), SimError> {
        if (0.0..1.0).contains(&v) { Ok(()) } else { Err(self.err(field, format!("{v} must be in [0, 1)"))) }
    }
}

impl SimConfig {
    /// Parses and validates a config; `path` names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SimError> {
        let config: SimConfig =
            toml::from_str(text).map_err(|e| SimError::ConfigParse { path: path.to_owned(), message: e.to_string() })?;
        config.validate(path)?;
        Ok(config)
    }

    /// Reads `path`, or the embedded default when `None`.
    pub fn load(path: Option<&Path>) -> Result<Self, SimError> {
        match path {
            None => Ok(Self::default()),
            Some(p) => {
                let text = condex_files::read_to_string(p, condex_files::CONFIG_MAX_BYTES)
                    .map_err(|source| SimError::Io { path: p.to_owned(), source })?;
                Self::from_toml_str(&text, p)
            }
        }
    }

    /// Checks every value; the error names the field (`section.field`).
    pub fn validate(&self, path: &Path) -> Result<(), SimError> {
        let c = Check { path };
        let l = &self.letters;
        if l.categories.is_empty() {
            return Err(c.err("letters.categories", "list at least one category"));
        }
        for cat in &l.categories {
            if !crate::letters::CATEGORIES.contains(&cat.as_str()) {
                return Err(c.err("letters.categories", format!("unknown category `{cat}`; known: {:?}", crate::letters::CATEGORIES)));
            }
        }
        for cat in &l.cross_category {
            if !l.categories.contains(cat) {
                return Err(c.err("letters.cross_category", format!("`{cat}` is not in letters.categories")));
            }
        }
        if l.instances_per_category == 0 {
            return Err(c.err("letters.instances_per_category", "must be at least 1"));
        }
        c.fraction("letters.ic_fraction", l.ic_fraction)?;
        c.range("letters.cell_pitch_m", l.cell_pitch_m, 0.005, 0.1)?;
        c.range("letters.cube_edge_fraction", l.cube_edge_fraction, 0.3, 1.0)?;
        c.range("letters.density_kg_m3", l.density_kg_m3, 1.0, 50_000.0)?;
        c.range("letters.friction", l.friction, 0.0, 5.0)?;

        let b = &self.bottles;
        for shape in &b.cross_category {
            if !crate::bottles::SHAPES.contains(&shape.as_str()) {
                return Err(c.err("bottles.cross_category", format!("unknown shape `{shape}`; known: {:?}", crate::bottles::SHAPES)));
            }
        }
        if b.variants_per_shape == 0 {
            return Err(c.err("bottles.variants_per_shape", "must be at least 1"));
        }
        c.fraction("bottles.ic_fraction", b.ic_fraction)?;
        c.range("bottles.scale", b.scale, 0.1, 10.0)?;
        c.range("bottles.fill_fraction", b.fill_fraction, 0.0, 1.0)?;
        c.range("bottles.dense_density_kg_m3", b.dense_density_kg_m3, 1.0, 50_000.0)?;
        c.range("bottles.light_density_kg_m3", b.light_density_kg_m3, 1.0, 50_000.0)?;
        c.range("bottles.dense_friction", b.dense_friction, 0.0, 5.0)?;
        c.range("bottles.light_friction", b.light_friction, 0.0, 5.0)?;

        let p = &self.physics;
        c.range("physics.rate_hz", [p.rate_hz, p.rate_hz], 30.0, 10_000.0)?;
        if !(1..=100).contains(&p.solver_iterations) {
            return Err(c.err("physics.solver_iterations", "must be in 1..=100"));
        }
        c.range("physics.contact_natural_frequency_hz", [p.contact_natural_frequency_hz; 2], 1.0, 1e6)?;
        c.range("physics.table_friction", [p.table_friction; 2], 0.0, 5.0)?;
        if !(1..=100_000).contains(&p.settle_max_steps) {
            return Err(c.err("physics.settle_max_steps", "must be in 1..=100000"));
        }

        // Each within what a parallel-jaw gripper can be (a 2F-140 opens 0.14 m, a Robotiq
        // Hand-E holds 185 N; the bounds leave an order of magnitude).
        let g = &self.gripper;
        for (name, v, max) in [
            ("gripper.max_opening_m", g.max_opening_m, 0.5),
            ("gripper.max_force_n", g.max_force_n, 2000.0),
            ("gripper.grasp_force_n", g.grasp_force_n, 2000.0),
            ("gripper.close_speed_m_s", g.close_speed_m_s, 2.0),
            ("gripper.finger_length_m", g.finger_length_m, 0.3),
            ("gripper.pad_width_m", g.pad_width_m, 0.1),
            ("gripper.finger_thickness_m", g.finger_thickness_m, 0.1),
            ("gripper.finger_mass_kg", g.finger_mass_kg, 10.0),
            ("gripper.finger_friction", g.finger_friction, 5.0),
        ] {
            c.within(name, v, false, max)?;
        }
        for v in g.palm_extents_m {
            c.within("gripper.palm_extents_m", v, false, 1.0)?;
        }
        if g.grasp_force_n > g.max_force_n {
            return Err(c.err("gripper.grasp_force_n", format!("{} N exceeds gripper.max_force_n ({} N)", g.grasp_force_n, g.max_force_n)));
        }
        c.within("gripper.approach_clearance_m", g.approach_clearance_m, true, 0.1)?;

        // A trial is seconds long: its phases within 30 s each.
        let t = &self.trial;
        for (name, v, max) in [
            ("trial.close_time_s", t.close_time_s, 10.0),
            ("trial.lift_height_m", t.lift_height_m, 1.0),
            ("trial.lift_time_s", t.lift_time_s, 10.0),
            ("trial.max_tilt_deg", t.max_tilt_deg, 90.0),
        ] {
            c.within(name, v, false, max)?;
        }
        for (name, v, max) in [
            ("trial.hold_time_s", t.hold_time_s, 30.0),
            ("trial.shake_amplitude_m", t.shake_amplitude_m, 0.1),
            ("trial.shake_frequency_hz", t.shake_frequency_hz, 50.0),
            ("trial.shake_time_s", t.shake_time_s, 30.0),
        ] {
            c.within(name, v, true, max)?;
        }

        c.range("camera.height_m", self.camera.height_m, 0.1, 5.0)?;
        self.camera.noise.validate().map_err(|(f, m)| c.err(&format!("camera.noise.{f}"), m))?;
        self.sampler.validate().map_err(|(f, m)| c.err(&format!("sampler.{f}"), m))?;
        if self.sampler.max_width_m > g.max_opening_m {
            return Err(c.err(
                "sampler.max_width_m",
                format!("{} m exceeds the gripper stroke gripper.max_opening_m ({} m)", self.sampler.max_width_m, g.max_opening_m),
            ));
        }
        if !(1..=10_000).contains(&self.collection.trials_per_object) {
            return Err(c.err("collection.trials_per_object", "must be in 1..=10000"));
        }

        let m = &self.mujoco;
        c.range("mujoco.timestep_s", [m.timestep_s; 2], 1e-5, 0.01)?;
        c.range("mujoco.solref[0]", [m.solref[0]; 2], 1e-4, 1.0)?;
        if m.solref[0] < 2.0 * m.timestep_s {
            return Err(c.err(
                "mujoco.solref",
                format!("time constant {} s is below twice mujoco.timestep_s ({} s): MuJoCo would raise it", m.solref[0], m.timestep_s),
            ));
        }
        c.range("mujoco.solref[1]", [m.solref[1]; 2], 0.1, 10.0)?;
        let [dmin, dmax, width, mid, power] = m.solimp;
        if !(0.0 < dmin && dmin <= dmax && dmax < 1.0) {
            return Err(c.err("mujoco.solimp", format!("dmin {dmin} and dmax {dmax} must satisfy 0 < dmin <= dmax < 1")));
        }
        c.range("mujoco.solimp[2]", [width; 2], 0.0, 0.1)?;
        c.range("mujoco.solimp[3]", [mid; 2], 0.0, 1.0)?;
        c.range("mujoco.solimp[4]", [power; 2], 1.0, 10.0)?;
        if ![3, 4, 6].contains(&m.condim) {
            return Err(c.err("mujoco.condim", format!("{} must be 3, 4 or 6", m.condim)));
        }
        c.within("mujoco.torsional_length_m", m.torsional_length_m, true, 0.1)?;
        c.within("mujoco.rolling_length_m", m.rolling_length_m, true, 0.1)?;
        c.range("mujoco.impratio", [m.impratio; 2], 1.0, 1000.0)?;
        c.within("mujoco.finger_kv", m.finger_kv, false, 1e6)?;
        Ok(())
    }

    /// The config's TOML as a run records it (its hash names the run's config): the
    /// `[mujoco]` section only for a MuJoCo run, so a rapier run's hash is what it was before
    /// that section existed.
    pub fn run_toml(&self, engine: crate::engine::Engine) -> String {
        /// The config as it was before the `[mujoco]` section, field for field.
        #[derive(Serialize)]
        struct WithoutMujoco<'a> {
            letters: &'a LettersConfig,
            bottles: &'a BottlesConfig,
            physics: &'a PhysicsConfig,
            gripper: &'a GripperConfig,
            trial: &'a TrialConfig,
            camera: &'a CameraConfig,
            sampler: &'a AntipodalConfig,
            collection: &'a CollectionConfig,
        }
        match engine {
            crate::engine::Engine::Mujoco => toml::to_string(self),
            crate::engine::Engine::Rapier => toml::to_string(&WithoutMujoco {
                letters: &self.letters,
                bottles: &self.bottles,
                physics: &self.physics,
                gripper: &self.gripper,
                trial: &self.trial,
                camera: &self.camera,
                sampler: &self.sampler,
                collection: &self.collection,
            }),
        }
        .expect("the config serializes")
    }

    /// The simulation time step, seconds.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.physics.rate_hz
    }
}

/// Where a config came from, for messages.
pub fn describe(path: Option<&Path>) -> PathBuf {
    path.map(Path::to_owned).unwrap_or_else(|| PathBuf::from("<embedded config/sim.toml>"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid() {
        let c = SimConfig::default();
        assert_eq!(c.letters.categories.len(), 10);
        assert_eq!(c.collection.trials_per_object, 30);
    }

    fn err_of(text: &str) -> String {
        SimConfig::from_toml_str(text, Path::new("sim.toml")).unwrap_err().to_string()
    }

    #[test]
    fn bad_values_name_the_field() {
        let e = err_of(&DEFAULT_SIM_TOML.replace("grasp_force_n = 40.0", "grasp_force_n = 90.0"));
        assert!(e.contains("sim.toml") && e.contains("gripper.grasp_force_n"), "{e}");
        let e = err_of(&DEFAULT_SIM_TOML.replace("friction = [0.05, 1.5]", "friction = [1.5, 0.05]"));
        assert!(e.contains("letters.friction"), "{e}");
        let e = err_of(&DEFAULT_SIM_TOML.replace("cross_category = [\"S\", \"G\"]", "cross_category = [\"Q\"]"));
        assert!(e.contains("letters.cross_category"), "{e}");
        let e = err_of(&DEFAULT_SIM_TOML.replace("field_cell_px = 16", "field_cell_px = 0"));
        assert!(e.contains("camera.noise.field_cell_px"), "{e}");
        // Absurd but finite values: forces, frequencies and durations out of any gripper's range.
        for (from, to, field) in [
            ("max_force_n = 70.0", "max_force_n = 1e9", "gripper.max_force_n"),
            ("shake_frequency_hz = 4.0", "shake_frequency_hz = 1e12", "trial.shake_frequency_hz"),
            ("hold_time_s = 0.1", "hold_time_s = 1e6", "trial.hold_time_s"),
            ("contact_natural_frequency_hz = 1000.0", "contact_natural_frequency_hz = 1e12", "physics.contact_natural_frequency_hz"),
            ("trials_per_object = 30", "trials_per_object = 4000000000", "collection.trials_per_object"),
        ] {
            assert!(DEFAULT_SIM_TOML.contains(from), "{from}");
            let e = err_of(&DEFAULT_SIM_TOML.replace(from, to));
            assert!(e.contains(field), "{to}: {e}");
        }
    }

    #[test]
    fn a_rapier_runs_config_text_has_no_mujoco_section_and_a_mujoco_runs_has() {
        let c = SimConfig::default();
        let rapier = c.run_toml(crate::Engine::Rapier);
        let mujoco = c.run_toml(crate::Engine::Mujoco);
        assert!(!rapier.contains("[mujoco]") && mujoco.contains("[mujoco]"));
        assert!(mujoco.starts_with(&rapier), "the sections before [mujoco] are the same text");
        // A config written before the section loads with the embedded one.
        let old = DEFAULT_SIM_TOML[..DEFAULT_SIM_TOML.find("[mujoco]").unwrap()].to_string();
        assert_eq!(SimConfig::from_toml_str(&old, Path::new("old.toml")).unwrap(), c);
    }

    #[test]
    fn unknown_fields_are_errors() {
        let e = err_of(&DEFAULT_SIM_TOML.replace("[trial]", "[trial]\nwobble = 1.0"));
        assert!(e.contains("wobble"), "{e}");
    }
}
