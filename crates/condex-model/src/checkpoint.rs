//! Checkpoints: every weight as safetensors, plus the method, network config, input
//! normalization and training summary as JSON under the header's `condex` metadata key.
//! Loading rebuilds the network from that config and checks every tensor's name and shape;
//! a mismatch names the tensor and both shapes.

use crate::ModelError;
use crate::config::{IgmlConfig, NetworkConfig};
use crate::net::{GraspNet, Method, Normalization};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

pub const CHECKPOINT_FORMAT: &str = "condex-checkpoint/1";

/// What a checkpoint says about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    pub method: Method,
    pub network: NetworkConfig,
    pub normalization: Normalization,
    /// IGML's inner loop (IGML checkpoints only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub igml: Option<IgmlConfig>,
    /// Free-form training record: dataset, steps, seed, validation error.
    pub training: serde_json::Value,
}

/// A network with its variables, for training and saving.
pub struct Model {
    pub net: GraspNet,
    pub vars: VarMap,
}

impl Model {
    /// A freshly initialized network; the same seed gives the same weights.
    pub fn new(
        method: Method,
        network: &NetworkConfig,
        normalization: Normalization,
        seed: u64,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, device);
        let net = GraspNet::new(method, network, normalization, vb)?;
        deterministic_init(&vars, seed)?;
        Ok(Self { net, vars })
    }

    /// The device the weights are on.
    pub fn device(&self) -> Device {
        self.vars.all_vars().first().map_or(Device::Cpu, |v| v.device().clone())
    }

    pub fn parameter_count(&self) -> usize {
        self.vars.all_vars().iter().map(|v| v.elem_count()).sum()
    }

    /// Writes the checkpoint atomically (a crash never leaves a half-written file).
    pub fn save(&self, path: &Path, training: serde_json::Value) -> Result<(), ModelError> {
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT.into(),
            method: self.net.method,
            network: self.net.network.clone(),
            normalization: self.net.normalization,
            igml: (self.net.method == Method::Igml).then(|| self.net.igml.clone()),
            training,
        };
        let data = self.vars.data().lock().expect("var map lock");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let tensors: Vec<(String, Tensor)> = names.iter().map(|n| ((*n).clone(), data[*n].as_tensor().clone())).collect();
        let info = HashMap::from([("condex".to_string(), serde_json::to_string(&meta).expect("meta serializes"))]);
        let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(info))
            .map_err(|e| ModelError::Checkpoint { path: path.to_owned(), message: e.to_string() })?;
        condex_dataset::write_atomic(path, &bytes).map_err(|e| ModelError::Checkpoint { path: path.to_owned(), message: e.to_string() })
    }

    /// Reads a checkpoint written by [`Model::save`].
    pub fn load(path: &Path, device: &Device) -> Result<(Self, CheckpointMeta), ModelError> {
        let ck = |message: String| ModelError::Checkpoint { path: path.to_owned(), message };
        let bytes =
            condex_files::read(path, condex_files::DATA_MAX_BYTES).map_err(|source| ModelError::Io { path: path.to_owned(), source })?;
        let (_, metadata) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| ck(format!("not a safetensors file: {e}")))?;
        let meta_text = metadata
            .metadata()
            .as_ref()
            .and_then(|m| m.get("condex"))
            .ok_or_else(|| ck("no `condex` metadata: not a condex checkpoint".into()))?;
        let meta: CheckpointMeta = serde_json::from_str(meta_text).map_err(|e| ck(format!("metadata: {e}")))?;
        if meta.format != CHECKPOINT_FORMAT {
            return Err(ck(format!("format `{}`, this build reads `{CHECKPOINT_FORMAT}`", meta.format)));
        }
        let mut model = Self::new(meta.method, &meta.network, meta.normalization, 0, device)?;
        if meta.method == Method::Igml {
            let igml = meta.igml.clone().ok_or_else(|| ck("an igml checkpoint without its `igml` inner-loop settings".into()))?;
            igml.validate().map_err(|(field, message)| ck(format!("metadata field `igml.{field}`: {message}")))?;
            model.net.igml = igml;
        }
        let file = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| ck(e.to_string()))?;
        let data = model.vars.data().lock().expect("var map lock");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort(); // the first mismatch reported is the same every run
        for name in names {
            let var = &data[name];
            let view = file.tensor(name).map_err(|_| ck(format!("tensor `{name}` is missing (the network expects {:?})", var.dims())))?;
            if view.shape() != var.dims() {
                return Err(ck(format!("tensor `{name}` has shape {:?}, the network expects {:?}", view.shape(), var.dims())));
            }
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(ck(format!("tensor `{name}` is {:?}, expected F32", view.dtype())));
            }
            let values: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            // A NaN or infinite weight scores every grasp NaN: refused here, not 30 times a
            // second in the planner.
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(ck(format!(
                    "tensor `{name}` holds {} at element {i} (and {} non-finite values in all): a diverged or damaged checkpoint; retrain it or use another",
                    values[i],
                    values.iter().filter(|v| !v.is_finite()).count()
                )));
            }
            var.set(&Tensor::from_vec(values, view.shape(), device)?)?;
        }
        let known: std::collections::HashSet<&String> = data.keys().collect();
        if let Some(extra) = file.names().into_iter().find(|n| !known.contains(&n.to_string())) {
            return Err(ck(format!("tensor `{extra}` is not part of a {} network of this width", meta.method.name())));
        }
        drop(data);
        Ok((model, meta))
    }
}

impl Model {
    /// The name of the first tensor (in name order) holding a NaN or infinite value, if any.
    pub fn non_finite_tensor(&self) -> Result<Option<String>, ModelError> {
        let data = self.vars.data().lock().expect("var map lock");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for name in names {
            let values: Vec<f32> = data[name].as_tensor().flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1()?;
            if values.iter().any(|v| !v.is_finite()) {
                return Ok(Some(name.clone()));
            }
        }
        Ok(None)
    }

    /// Copies `src`'s weights into this network wherever a tensor of the same name exists
    /// (a warm start: ConDex or IGML from a trained DexNet), and takes `src`'s input
    /// normalization, which those weights were trained with. Shapes must match, except
    /// `fc4.weight` of a ConDex network, whose extra input columns (the task embedding r)
    /// start at zero: with no context, the warm-started ConDex scores exactly as `src` does.
    /// Tensors `src` lacks (the encoder) keep their fresh initialization. Returns the names
    /// copied.
    pub fn warm_start_from(&mut self, src: &Model) -> Result<Vec<String>, ModelError> {
        let shape_error = |name: &str, from: &[usize], to: &[usize]| {
            ModelError::Training(format!(
                "warm start: tensor `{name}` has shape {from:?} in the source checkpoint, this network expects {to:?}"
            ))
        };
        let src_data = src.vars.data().lock().expect("var map lock");
        let data = self.vars.data().lock().expect("var map lock");
        let mut names: Vec<&String> = data.keys().filter(|n| src_data.contains_key(*n)).collect();
        names.sort();
        // Every shape is checked before anything is copied: an error leaves the network as it was.
        let padded = |name: &str, from: &[usize], to: &[usize]| {
            name == "fc4.weight"
                && self.net.method == Method::Condex
                && from.len() == 2
                && to.len() == 2
                && from[0] == to[0]
                && from[1] < to[1]
        };
        for name in &names {
            let (from, to) = (src_data[*name].dims(), data[*name].dims());
            if from != to && !padded(name, from, to) {
                return Err(shape_error(name, from, to));
            }
        }
        let mut copied = Vec::new();
        for name in names {
            let (from, var) = (&src_data[name], &data[name]);
            let (from_dims, to_dims) = (from.dims(), var.dims());
            if from_dims == to_dims {
                var.set(from.as_tensor())?;
            } else {
                let zeros = Tensor::zeros((to_dims[0], to_dims[1] - from_dims[1]), DType::F32, var.device())?;
                var.set(&Tensor::cat(&[from.as_tensor(), &zeros], 1)?)?;
            }
            copied.push(name.clone());
        }
        drop(data);
        self.net.normalization = src.net.normalization;
        Ok(copied)
    }
}

/// Re-initializes every variable from `seed` (uniform +-1/sqrt(fan_in), biases zero), so
/// training runs repeat bit for bit.
fn deterministic_init(vars: &VarMap, seed: u64) -> Result<(), ModelError> {
    use rand::{RngExt, SeedableRng};
    let data = vars.data().lock().expect("var map lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ condex_dataset::fnv64(name.as_bytes()));
        let values: Vec<f32> = if name.ends_with(".bias") {
            vec![0.0; var.elem_count()]
        } else {
            let fan_in: usize = dims[1..].iter().product::<usize>().max(1);
            let bound = (1.0 / fan_in as f64).sqrt() as f32 * 3f32.sqrt();
            (0..var.elem_count()).map(|_| rng.random_range(-bound..bound)).collect()
        };
        var.set(&Tensor::from_vec(values, dims.as_slice(), var.device())?)?;
    }
    Ok(())
}
