//! The networks. The GQ-CNN follows gqcnn's `cfg/train_dex-net_2.0.yaml`: a 32x32x1 depth
//! crop through conv1_1 7x7, conv1_2 5x5 + LRN + max-pool 2, conv2_1 3x3, conv2_2 3x3 + LRN +
//! max-pool 2 (SAME padding, ReLU), fc3; a pose stream fc on the gripper depth z; fc4 over
//! both; fc5 to two logits (success is the last).
//!
//! ConDex adds a Conditional Neural Process. The encoder h(x, z, y) maps a context trial to r_i
//! (the trial's trunk features, pose features and label through a two-layer MLP). The mean of
//! the r_i is the task embedding r (any K, including 0, where r = 0). The decoder is the
//! GQ-CNN head with r concatenated at fc4.
//!
//! Optionally (`network.attention_dim` > 0, not in the paper) the decoder also reads an
//! attention-weighted r_i of the trials that look like the candidate (an attentive neural
//! process, Kim et al. 2019, with a distance kernel and a null slot; see `Attention`). The
//! mean is blind to which trial failed: `condex eval regrasp` measured the paper's ConDex
//! choosing the very grasp that had just failed, in the same scene, 23 times in 31.
//!
//! **The encoder and decoder share the conv trunk and fc3.** Each trial's image features are
//! computed once, whether it serves as context or target; in the cell, a trial's r_i is
//! computed once when its outcome arrives. The trunk learns from both losses; and sharing
//! halves the parameters, which matters for the CPU model.

use crate::config::{IgmlConfig, NetworkConfig};
use crate::conv::{ConvKernels, conv2d_same_relu};
use crate::fast_trunk::{FastTrunk, TrunkKernel, TrunkWeights};
use crate::igml::HeadParams;
use crate::lrn::{lrn, lrn_from_ops};
use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use serde::{Deserialize, Serialize};

/// Which network a checkpoint holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// GQ-CNN with the CNP encoder; scores depend on the object's context.
    Condex,
    /// GQ-CNN alone (DexNet 2.0); trained on heterogeneous or homogeneous data.
    Dexnet,
    /// GQ-CNN meta-trained with first-order MAML; adapts its head to an object's trials by
    /// a few gradient steps (`crate::igml`).
    Igml,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "condex" => Ok(Method::Condex),
            "dexnet" => Ok(Method::Dexnet),
            "igml" => Ok(Method::Igml),
            other => Err(format!("unknown method `{other}`: use condex, dexnet or igml")),
        }
    }
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Condex => "condex",
            Method::Dexnet => "dexnet",
            Method::Igml => "igml",
        }
    }

    /// Whether the method's scores depend on an object's context trials.
    pub fn uses_context(self) -> bool {
        matches!(self, Method::Condex | Method::Igml)
    }
}

/// Scalar input normalization from the training set (stored in checkpoints).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub im_mean: f32,
    pub im_std: f32,
    pub pose_mean: f32,
    pub pose_std: f32,
}

impl Normalization {
    /// Normalized crops [N, 1, 32, 32] and depths [N, 1].
    pub fn apply(&self, crops: &Tensor, depth_m: &Tensor) -> Result<(Tensor, Tensor)> {
        let x = crops.affine(1.0 / self.im_std as f64, -(self.im_mean / self.im_std) as f64)?;
        let z = depth_m.affine(1.0 / self.pose_std as f64, -(self.pose_mean / self.pose_std) as f64)?;
        Ok((x, z))
    }
}

const LRN: (usize, f64, f64, f64) = (2, 2e-5, 0.75, 1.0);

/// A SAME-padded conv layer (weights named as candle-nn's: `<name>.weight`, `<name>.bias`).
struct Conv {
    weight: Tensor,
    bias: Tensor,
    /// The kernels it runs on ([`GraspNet::set_training_kernels`]).
    kernels: ConvKernels,
}

impl Conv {
    fn new(in_c: usize, out_c: usize, k: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self { weight: vb.get((out_c, in_c, k, k), "weight")?, bias: vb.get(out_c, "bias")?, kernels: ConvKernels::Reference })
    }
    /// relu(conv(x) + bias), fused.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv2d_same_relu(x, &self.weight, &self.bias, self.kernels)
    }
}

/// Conv trunk + fc3 + pose stream: image and pose features of grasp candidates.
pub struct Trunk {
    conv1_1: Conv,
    conv1_2: Conv,
    conv2_1: Conv,
    conv2_2: Conv,
    fc3: Linear,
    pc1: Linear,
}

impl Trunk {
    fn new(cfg: &NetworkConfig, vb: VarBuilder) -> Result<Self> {
        let f = cfg.conv_filters;
        Ok(Self {
            conv1_1: Conv::new(1, f, 7, vb.pp("conv1_1"))?,
            conv1_2: Conv::new(f, f, 5, vb.pp("conv1_2"))?,
            conv2_1: Conv::new(f, f, 3, vb.pp("conv2_1"))?,
            conv2_2: Conv::new(f, f, 3, vb.pp("conv2_2"))?,
            fc3: linear(f * 8 * 8, cfg.fc3, vb.pp("fc3"))?,
            pc1: linear(1, cfg.pose_fc, vb.pp("pc1"))?,
        })
    }

    /// Normalized crops [N, 1, 32, 32] and depths [N, 1] -> ([N, fc3], [N, pose_fc]).
    pub fn forward(&self, x: &Tensor, z: &Tensor) -> Result<(Tensor, Tensor)> {
        let (r, a, b, k) = LRN;
        let normalize = |h: &Tensor| {
            if self.conv1_1.kernels == ConvKernels::CandleOps { lrn_from_ops(h, r, a, b, k) } else { lrn(h, r, a, b, k) }
        };
        let h = self.conv1_1.forward(x)?;
        let h = normalize(&self.conv1_2.forward(&h)?)?.max_pool2d(2)?;
        let h = self.conv2_1.forward(&h)?;
        let h = normalize(&self.conv2_2.forward(&h)?)?.max_pool2d(2)?;
        let h = self.fc3.forward(&h.flatten_from(1)?)?.relu()?;
        let p = self.pc1.forward(z)?.relu()?;
        Ok((h, p))
    }
}

/// The CNP encoder h: (image features, pose features, label) -> r_i.
pub struct Encoder {
    l1: Linear,
    l2: Linear,
}

impl Encoder {
    fn new(cfg: &NetworkConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            l1: linear(cfg.fc3 + cfg.pose_fc + 1, cfg.encoder_hidden, vb.pp("enc1"))?,
            l2: linear(cfg.encoder_hidden, cfg.embedding_dim, vb.pp("enc2"))?,
        })
    }

    /// Features [N, fc3], [N, pose_fc] and labels [N, 1] (0 or 1) -> r_i [N, embedding_dim].
    pub fn forward(&self, f: &Tensor, p: &Tensor, y: &Tensor) -> Result<Tensor> {
        let y = y.affine(2.0, -1.0)?; // labels as -1 / +1
        let h = self.l1.forward(&Tensor::cat(&[f, p, &y], 1)?)?.relu()?;
        self.l2.forward(&h)
    }
}

/// The decoder's attention over the context trials (`network.attention_dim` > 0). The trunk
/// and pose features of the candidate and of each trial are projected by one learned map
/// W, and the trial's weight is a softmax over minus the squared distance |W f - W f_i|^2:
/// the grasps that look like the candidate (the very same grasp most of all) are the ones it
/// reads, and what it reads is their r_i. A null slot with a learned logit and value 0 lets
/// it read nothing where no trial is alike: without it a softmax over one trial always reads
/// that trial, and one failed grasp would tell every candidate the same, as the mean does.
struct Attention {
    project: Linear,
    null_logit: Tensor,
    dim: usize,
}

impl Attention {
    fn new(cfg: &NetworkConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.attention_dim;
        Ok(Self { project: linear(cfg.fc3 + cfg.pose_fc, d, vb.pp("att_project"))?, null_logit: vb.get(1, "att_null_logit")?, dim: d })
    }
}

/// A GQ-CNN, with the ConDex encoder when `method` is ConDex.
pub struct GraspNet {
    pub method: Method,
    pub network: NetworkConfig,
    pub normalization: Normalization,
    /// IGML's inner loop (used only by `Method::Igml`; stored in its checkpoints).
    pub igml: IgmlConfig,
    trunk: Trunk,
    encoder: Option<Encoder>,
    attention: Option<Attention>,
    fc4: Linear,
    fc5: Linear,
    /// A snapshot of the trunk on a fast kernel for scoring ([`GraspNet::set_inference_kernel`]).
    fast: Option<FastTrunk>,
}

impl GraspNet {
    pub fn new(method: Method, network: &NetworkConfig, normalization: Normalization, vb: VarBuilder) -> Result<Self> {
        let condex = method == Method::Condex;
        let extra = if condex { network.embedding_dim * (1 + (network.attention_dim > 0) as usize) } else { 0 };
        Ok(Self {
            method,
            network: network.clone(),
            normalization,
            igml: IgmlConfig::default(),
            trunk: Trunk::new(network, vb.clone())?,
            encoder: condex.then(|| Encoder::new(network, vb.clone())).transpose()?,
            attention: (condex && network.attention_dim > 0).then(|| Attention::new(network, vb.clone())).transpose()?,
            fc4: linear(network.fc3 + network.pose_fc + extra, network.fc4, vb.pp("fc4"))?,
            fc5: linear(network.fc4, 2, vb.pp("fc5"))?,
            fast: None,
        })
    }

    /// From now on, [`GraspNet::inference_features`] runs the trunk on `kernel`
    /// (`crate::fast_trunk`), on a snapshot of the weights as they are now: call it after
    /// loading a checkpoint, never during training. Returns whether it took: false where the
    /// CPU lacks the kernel's instructions or the widths do not fit it; the reference f32
    /// trunk then serves. [`TrunkKernel::Reference`] always takes.
    pub fn set_inference_kernel(&mut self, kernel: TrunkKernel) -> Result<bool> {
        if !self.trunk.conv1_1.weight.device().is_cpu() {
            // The fast trunks are CPU kernels: on a GPU the trunk stays on candle's ops.
            self.fast = None;
            return Ok(kernel == TrunkKernel::Reference);
        }
        let (r, a, b, k) = LRN;
        let t = &self.trunk;
        let weights = TrunkWeights {
            convs: [&t.conv1_1, &t.conv1_2, &t.conv2_1, &t.conv2_2].map(|c| (&c.weight, &c.bias)),
            fc3: &t.fc3,
            pc1: &t.pc1,
        };
        self.fast = FastTrunk::new(kernel, &weights, self.normalization, (r, a as f32, b as f32, k as f32))?;
        Ok(self.inference_kernel() == kernel)
    }

    /// The kernels the f32 trunk's convolutions run on from now on ([`ConvKernels`]):
    /// training's forward passes and gradients, and [`GraspNet::features`]. Where this CPU
    /// lacks them, the reference's. Returns the kernels that took. Scoring through
    /// [`GraspNet::inference_features`] with no fast trunk set runs on these too, so a
    /// trainer that changes them restores [`ConvKernels::Reference`] before scoring in the
    /// reference's arithmetic.
    pub fn set_training_kernels(&mut self, kernels: ConvKernels) -> ConvKernels {
        let kernels = if kernels.available() { kernels } else { ConvKernels::Reference };
        let t = &mut self.trunk;
        for c in [&mut t.conv1_1, &mut t.conv1_2, &mut t.conv2_1, &mut t.conv2_2] {
            c.kernels = kernels;
        }
        kernels
    }

    /// The kernel scoring runs on and how each layer runs on it, in words.
    pub fn inference_path(&self) -> String {
        let device = self.trunk.conv1_1.weight.device();
        if !device.is_cpu() {
            return format!("cuda ({device:?}): f32, candle's conv2d, LRN from candle ops, max-pool and fc layers in candle");
        }
        match &self.fast {
            Some(fast) => fast.path(),
            None => format!("{}: im2col and gemm's FMA kernels, LRN and max-pool in candle", TrunkKernel::Reference.name()),
        }
    }

    /// The kernel scoring runs on.
    pub fn inference_kernel(&self) -> TrunkKernel {
        self.fast.as_ref().map_or(TrunkKernel::Reference, FastTrunk::kernel)
    }

    /// [`GraspNet::features`] of raw crops [N * 32 * 32] (meters) and depths [N], for
    /// scoring: on the fast trunk where one is set, else the reference f32 trunk. No
    /// gradients.
    pub fn inference_features(&self, crops: &[f32], depth_m: &[f32], device: &candle_core::Device) -> Result<(Tensor, Tensor)> {
        let n = depth_m.len();
        match &self.fast {
            Some(fast) if device.is_cpu() => fast.features(crops, depth_m),
            _ => self.features(&Tensor::from_slice(crops, (n, 1, 32, 32), device)?, &Tensor::from_slice(depth_m, (n, 1), device)?),
        }
    }

    /// Image and pose features of raw crops [N, 1, 32, 32] (meters) and depths [N, 1].
    pub fn features(&self, crops: &Tensor, depth_m: &Tensor) -> Result<(Tensor, Tensor)> {
        let (x, z) = self.normalization.apply(crops, depth_m)?;
        self.trunk.forward(&x, &z)
    }

    /// r_i of context trials from their features and labels [N, 1]; `None` for DexNet.
    pub fn encode(&self, f: &Tensor, p: &Tensor, y: &Tensor) -> Result<Option<Tensor>> {
        self.encoder.as_ref().map(|e| e.forward(f, p, y)).transpose()
    }

    /// Columns of the decoder's context input ([`GraspNet::context_rows`]): r, and with
    /// attention each candidate's attended r.
    pub fn context_width(&self) -> usize {
        self.network.embedding_dim * (1 + self.attention.is_some() as usize)
    }

    /// Attention keys [N, attention_dim] of context trials from their features; `None`
    /// where the network has no attention.
    pub fn attention_keys(&self, f: &Tensor, p: &Tensor) -> Result<Option<Tensor>> {
        self.attention.as_ref().map(|a| a.project.forward(&Tensor::cat(&[f, p], 1)?)).transpose()
    }

    /// The decoder's context input [b * m, context_width] for `m` targets (features `ft`,
    /// `pt`, object by object) of each of `b` objects: each object's mean r [b, R] and, with
    /// attention, each target's attention-weighted read of its object's trials, given as
    /// their keys [b, k, attention_dim] and r_i [b, k, R] (`None` or k = 0: no trial).
    pub fn context_rows(
        &self,
        ft: &Tensor,
        pt: &Tensor,
        b: usize,
        m: usize,
        mean_r: &Tensor,
        trials: Option<(&Tensor, &Tensor)>,
    ) -> Result<Tensor> {
        let dim = self.network.embedding_dim;
        let rows = mean_r.unsqueeze(1)?.broadcast_as((b, m, dim))?.reshape((b * m, dim))?;
        let Some(att) = &self.attention else { return Ok(rows) };
        let read = match trials {
            Some((keys, values)) if keys.dim(1)? > 0 => {
                let k = keys.dim(1)?;
                let q = att.project.forward(&Tensor::cat(&[ft, pt], 1)?)?.reshape((b, m, att.dim))?;
                // -|q - k_i|^2 = 2 q.k_i - |q|^2 - |k_i|^2, [b, m, k]
                let qk = q.matmul(&keys.transpose(1, 2)?.contiguous()?)?;
                let qq = q.sqr()?.sum_keepdim(2)?; // [b, m, 1]
                let kk = keys.sqr()?.sum_keepdim(2)?.transpose(1, 2)?; // [b, 1, k]
                let logits = qk.affine(2.0, 0.0)?.broadcast_sub(&qq)?.broadcast_sub(&kk)?;
                let null = att.null_logit.reshape((1, 1, 1))?.broadcast_as((b, m, 1))?;
                let weights = candle_nn::ops::softmax(&Tensor::cat(&[&null, &logits], 2)?, D::Minus1)?; // [b, m, k + 1]
                // The null slot reads 0: drop its weight instead of multiplying a zero row.
                weights.narrow(2, 1, k)?.contiguous()?.matmul(&values.contiguous()?)?.reshape((b * m, dim))?
            }
            _ => Tensor::zeros((b * m, dim), DType::F32, ft.device())?,
        };
        Tensor::cat(&[&rows, &read], 1)
    }

    /// Logits [N, 2] from features and, for ConDex, the context input per row
    /// [N, context_width] ([`GraspNet::context_rows`]; `None`: no context).
    pub fn head(&self, f: &Tensor, p: &Tensor, r: Option<&Tensor>) -> Result<Tensor> {
        let input = match (self.method, r) {
            (Method::Condex, Some(r)) => Tensor::cat(&[f, p, r], 1)?,
            (Method::Condex, None) => {
                let zeros = Tensor::zeros((f.dim(0)?, self.context_width()), DType::F32, f.device())?;
                Tensor::cat(&[f, p, &zeros], 1)?
            }
            (Method::Dexnet | Method::Igml, _) => Tensor::cat(&[f, p], 1)?,
        };
        self.fc5.forward(&self.fc4.forward(&input)?.relu()?)
    }

    /// The head's weights (fc4, fc5) as they are: the meta-parameters IGML adapts from.
    /// Gradients reach the network's variables through them.
    pub fn head_params(&self) -> HeadParams {
        HeadParams {
            w4: self.fc4.weight().clone(),
            b4: self.fc4.bias().expect("fc4 has a bias").clone(),
            w5: self.fc5.weight().clone(),
            b5: self.fc5.bias().expect("fc5 has a bias").clone(),
        }
    }

    /// Success probabilities [N] from logits [N, 2].
    pub fn success_probability(logits: &Tensor) -> Result<Tensor> {
        candle_nn::ops::softmax(logits, D::Minus1)?.narrow(1, 1, 1)?.squeeze(1)
    }
}
