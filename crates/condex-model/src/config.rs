//! `config/model/*.toml`: the network's widths and the training schedule.

use crate::ModelError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The light CPU model (the default).
pub const LIGHT_TOML: &str = include_str!("../../../config/model/light.toml");
/// The paper-width model.
pub const FULL_TOML: &str = include_str!("../../../config/model/full.toml");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    pub conv_filters: usize,
    pub fc3: usize,
    pub pose_fc: usize,
    pub fc4: usize,
    pub embedding_dim: usize,
    pub encoder_hidden: usize,
    /// ConDex: width of the decoder's attention over the context trials (0: none, the
    /// paper's CNP, whose decoder sees only the mean r). With it, each candidate also reads
    /// an attention-weighted r of the trials that look like it (`net.rs`).
    #[serde(default)]
    pub attention_dim: usize,
}

impl NetworkConfig {
    /// Multiply-adds of one candidate's forward pass through the GQ-CNN (trunk, pose stream,
    /// fc4, fc5), with ConDex's task embedding at fc4 when `with_embedding`: the work a score
    /// costs, so a latency can be read as an arithmetic rate.
    pub fn forward_macs_per_grasp(&self, with_embedding: bool) -> u64 {
        let f = self.conv_filters as u64;
        let conv = |pixels: u64, in_c: u64, k: u64| pixels * in_c * k * k * f;
        let trunk = conv(32 * 32, 1, 7) + conv(32 * 32, f, 5) + conv(16 * 16, f, 3) + conv(16 * 16, f, 3);
        let fc3 = 8 * 8 * f * self.fc3 as u64;
        let extra = if with_embedding { (self.embedding_dim * (1 + (self.attention_dim > 0) as usize)) as u64 } else { 0 };
        let fc4 = (self.fc3 + self.pose_fc) as u64 + extra;
        trunk + fc3 + self.pose_fc as u64 + fc4 * self.fc4 as u64 + 2 * self.fc4 as u64
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingConfig {
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub batch_objects: usize,
    pub batch_samples: usize,
    pub max_context: usize,
    pub max_steps: usize,
    pub eval_every: usize,
    pub patience: usize,
    pub seed: u64,
    /// How the learning rate moves over `max_steps` (default: constant).
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// The rate a `cosine` schedule ends at (default 0).
    #[serde(default)]
    pub min_learning_rate: f64,
    /// The convolutions' arithmetic (default f32).
    #[serde(default)]
    pub precision: Precision,
    /// ConDex: the loss also covers the context trials themselves, as in the Conditional
    /// Neural Process paper (Garnelo et al. 2018: the targets include the context points).
    /// Without it the decoder never sees a target that is one of its context trials, and a
    /// failed grasp in the context leaves that very grasp ranked where it was (default false:
    /// the targets are the object's other trials).
    #[serde(default)]
    pub targets_include_context: bool,
}

/// The convolutions' arithmetic in training.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 throughout, the convolutions' forward passes and input gradients on the AVX2
    /// kernels where the CPU has them (`ConvKernels::Avx2`: the same arithmetic to float
    /// rounding, in another order, and faster), else on im2col and gemm.
    #[default]
    F32,
    /// f32 on im2col and gemm only, on any CPU: the kernels the shipped checkpoints were
    /// trained on, for repeating such a run bit for bit.
    #[serde(rename = "f32-reference")]
    F32Reference,
    /// Mixed precision where the CPU has AMX: forward passes and input gradients of the
    /// convolutions, and conv1_2's weight gradient, with bf16 inputs and weights on AMX
    /// tiles (f32 sums); the other weight gradients, the optimizer, the weights and
    /// everything else f32. Elsewhere the same as f32.
    Bf16,
}

/// The learning-rate schedule.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// `learning_rate` throughout.
    #[default]
    Constant,
    /// Half a cosine from `learning_rate` at the first step towards `min_learning_rate`:
    /// step s of M is at phase (s - 1) / M, so the last step's rate is just above the floor.
    Cosine,
}

impl TrainingConfig {
    /// The learning rate of step `step` (1-based) of `max_steps`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        match self.lr_schedule {
            LrSchedule::Constant => self.learning_rate,
            LrSchedule::Cosine => {
                let progress = (step.saturating_sub(1) as f64 / self.max_steps.max(1) as f64).min(1.0);
                let (hi, lo) = (self.learning_rate, self.min_learning_rate);
                lo + 0.5 * (hi - lo) * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        }
    }
}

/// IGML's inner loop: plain SGD on the context trials' cross-entropy, over the head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IgmlConfig {
    /// Inner-loop learning rate.
    pub inner_lr: f64,
    /// Gradient steps per adaptation (the same at meta-training and at test time).
    pub inner_steps: usize,
}

impl IgmlConfig {
    /// The first bad field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.inner_lr.is_finite() && self.inner_lr > 0.0 && self.inner_lr <= 10.0) {
            return Err(("inner_lr", format!("{} must be in (0, 10]", self.inner_lr)));
        }
        if self.inner_steps == 0 || self.inner_steps > 100 {
            return Err(("inner_steps", format!("{} must be in 1..=100", self.inner_steps)));
        }
        Ok(())
    }
}

impl Default for IgmlConfig {
    fn default() -> Self {
        Self { inner_lr: 0.1, inner_steps: 5 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub network: NetworkConfig,
    pub training: TrainingConfig,
    /// Used by `--method igml` only; the defaults when the section is absent.
    #[serde(default)]
    pub igml: IgmlConfig,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::from_toml_str(LIGHT_TOML, Path::new("<embedded config/model/light.toml>")).expect("embedded model config is valid")
    }
}

impl ModelConfig {
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ModelError> {
        let c: ModelConfig = toml::from_str(text).map_err(|e| ModelError::Config {
            path: path.to_owned(),
            field: "(parse)".into(),
            message: e.to_string(),
        })?;
        c.validate(path)?;
        Ok(c)
    }

    pub fn load(path: Option<&Path>) -> Result<Self, ModelError> {
        match path {
            None => Ok(Self::default()),
            Some(p) => {
                let text = condex_files::read_to_string(p, condex_files::CONFIG_MAX_BYTES)
                    .map_err(|source| ModelError::Io { path: p.to_owned(), source })?;
                Self::from_toml_str(&text, p)
            }
        }
    }

    pub fn validate(&self, path: &Path) -> Result<(), ModelError> {
        let err = |field: &str, message: String| ModelError::Config { path: path.to_owned(), field: field.into(), message };
        let n = &self.network;
        for (field, v) in [
            ("network.conv_filters", n.conv_filters),
            ("network.fc3", n.fc3),
            ("network.pose_fc", n.pose_fc),
            ("network.fc4", n.fc4),
            ("network.embedding_dim", n.embedding_dim),
            ("network.encoder_hidden", n.encoder_hidden),
        ] {
            if v == 0 || v > 8192 {
                return Err(err(field, format!("{v} must be in 1..=8192")));
            }
        }
        if n.attention_dim > 8192 {
            return Err(err("network.attention_dim", format!("{} must be in 0..=8192 (0: no attention)", n.attention_dim)));
        }
        let t = &self.training;
        if !(t.learning_rate.is_finite() && t.learning_rate > 0.0 && t.learning_rate < 1.0) {
            return Err(err("training.learning_rate", format!("{} must be in (0, 1)", t.learning_rate)));
        }
        if !(t.min_learning_rate.is_finite() && t.min_learning_rate >= 0.0 && t.min_learning_rate <= t.learning_rate) {
            return Err(err("training.min_learning_rate", format!("{} must be in [0, training.learning_rate]", t.min_learning_rate)));
        }
        // Decoupled decay multiplies the weights by 1 - lr * decay each step: beyond 1 / lr it
        // flips their sign.
        if !(t.weight_decay.is_finite() && (0.0..=1.0).contains(&t.weight_decay)) {
            return Err(err("training.weight_decay", format!("{} must be in [0, 1]", t.weight_decay)));
        }
        for (field, v) in [
            ("training.batch_objects", t.batch_objects),
            ("training.batch_samples", t.batch_samples),
            ("training.max_steps", t.max_steps),
            ("training.eval_every", t.eval_every),
            ("training.patience", t.patience),
        ] {
            if v == 0 {
                return Err(err(field, "must be at least 1".into()));
            }
        }
        // What a step allocates: a batch's crops and contexts.
        for (field, v, most) in [
            ("training.batch_objects", t.batch_objects, 4096),
            ("training.batch_samples", t.batch_samples, 65_536),
            ("training.max_context", t.max_context, 1024),
        ] {
            if v > most {
                return Err(err(field, format!("{v} must be at most {most}")));
            }
        }
        self.igml.validate().map_err(|(field, message)| err(&format!("igml.{field}"), message))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_configs_parse() {
        ModelConfig::default();
        ModelConfig::from_toml_str(FULL_TOML, Path::new("full.toml")).unwrap();
    }

    #[test]
    fn the_constant_rate_config_differs_from_light_only_in_its_schedule() {
        let constant =
            ModelConfig::from_toml_str(include_str!("../../../config/model/light-constant.toml"), Path::new("light-constant.toml"))
                .unwrap();
        let light = ModelConfig::default();
        assert_eq!(constant.network, light.network);
        assert_eq!(constant.training.lr_schedule, LrSchedule::Constant);
        assert_eq!(constant.training.learning_rate, light.training.learning_rate);
        assert_eq!(constant.training.batch_samples, light.training.batch_samples);
    }

    #[test]
    fn forward_work_per_grasp_counts_every_layer() {
        let light = ModelConfig::default().network;
        // conv1_1 1024*49*16 + conv1_2 1024*400*16 + conv2_1, conv2_2 256*144*16 each,
        // fc3 1024*128, pose 16, fc4 (128+16)*128, fc5 128*2.
        assert_eq!(light.forward_macs_per_grasp(false), 802_816 + 6_553_600 + 2 * 589_824 + 131_072 + 16 + 18_432 + 256);
        // ConDex: the 64-wide task embedding enters fc4.
        assert_eq!(light.forward_macs_per_grasp(true) - light.forward_macs_per_grasp(false), 64 * 128);
        // Paper width: about 132 M multiply-adds, four fifths of them in conv1_2.
        let full = ModelConfig::from_toml_str(FULL_TOML, Path::new("full.toml")).unwrap().network;
        let macs = full.forward_macs_per_grasp(false);
        assert!((131_000_000..134_000_000).contains(&macs), "{macs}");
    }

    #[test]
    fn bad_fields_are_named() {
        let e = ModelConfig::from_toml_str(&LIGHT_TOML.replace("fc3 = 128", "fc3 = 0"), Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("m.toml") && e.to_string().contains("network.fc3"), "{e}");
        let e =
            ModelConfig::from_toml_str(&LIGHT_TOML.replace("[training]", "[training]\nmomentum = 0.9"), Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("momentum"), "{e}");
        let e = ModelConfig::from_toml_str(&LIGHT_TOML.replace("inner_steps = 5", "inner_steps = 0"), Path::new("m.toml")).unwrap_err();
        assert!(e.to_string().contains("igml.inner_steps"), "{e}");
        let e = ModelConfig::from_toml_str(&LIGHT_TOML.replace("lr_schedule = \"cosine\"", "lr_schedule = \"step\""), Path::new("m.toml"))
            .unwrap_err();
        assert!(e.to_string().contains("lr_schedule") || e.to_string().contains("step"), "{e}");
        let e =
            ModelConfig::from_toml_str(&LIGHT_TOML.replace("min_learning_rate = 0.00001", "min_learning_rate = 0.5"), Path::new("m.toml"))
                .unwrap_err();
        assert!(e.to_string().contains("training.min_learning_rate"), "{e}");
    }

    #[test]
    fn cosine_schedule_runs_from_the_rate_to_the_floor() {
        let mut t = ModelConfig::default().training;
        t.lr_schedule = LrSchedule::Cosine;
        t.learning_rate = 1e-3;
        t.min_learning_rate = 1e-5;
        t.max_steps = 1000;
        assert!((t.learning_rate_at(1) - 1e-3).abs() < 1e-12);
        assert!((t.learning_rate_at(501) - 0.5 * (1e-3 + 1e-5)).abs() < 1e-9);
        assert!(t.learning_rate_at(1000) > 1e-5 && t.learning_rate_at(1000) < 1.1e-5);
        assert!((1..1000).all(|s| t.learning_rate_at(s + 1) <= t.learning_rate_at(s)));
        assert_eq!(t.learning_rate_at(5000), 1e-5);
        t.lr_schedule = LrSchedule::Constant;
        assert_eq!(t.learning_rate_at(900), 1e-3);
    }
}
