//! Online adaptation: the task embedding of one object, updated trial by trial. Adding a
//! trial costs one encoder pass and a vector add (the running sum and count of r_i);
//! scoring N candidates uses the current mean (and, for a ConDex with attention, each
//! candidate's read of the kept trials' keys and r_i). The meta-parameters stay fixed. This is the
//! API the grasp planner calls; `reset` starts a new object.
//!
//! The same state serves IGML: it keeps the trials' features (one trunk pass each) and adapts
//! the head on them once per new trial, at the first score after it. DexNet ignores trials.

use crate::igml::{HeadParams, adapt_head};
use crate::net::{GraspNet, Method};
use candle_core::{DType, Device, Result, Tensor};

/// The context of one object.
pub struct AdaptationState {
    sum: Tensor,
    count: usize,
    /// ConDex with attention: the trials' keys [1, d] and r_i [1, R], in order, and their
    /// concatenation once a score needs it.
    attended: Vec<(Tensor, Tensor)>,
    attended_cat: Option<(Tensor, Tensor)>,
    /// IGML: the trials' features, pose features and labels, and the head adapted to them.
    igml_trials: Vec<(Tensor, Tensor, u32)>,
    igml_head: Option<HeadParams>,
}

impl AdaptationState {
    pub fn new(net: &GraspNet, device: &Device) -> Result<Self> {
        Ok(Self {
            sum: Tensor::zeros(net.network.embedding_dim, DType::F32, device)?,
            count: 0,
            attended: Vec::new(),
            attended_cat: None,
            igml_trials: Vec::new(),
            igml_head: None,
        })
    }

    /// Forget every trial (a new object).
    pub fn reset(&mut self) -> Result<()> {
        self.sum = self.sum.zeros_like()?;
        self.count = 0;
        self.attended.clear();
        self.attended_cat = None;
        self.igml_trials.clear();
        self.igml_head = None;
        Ok(())
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// Adds one executed trial: its crop [32, 32] (meters), gripper depth and outcome.
    pub fn add_trial(&mut self, net: &GraspNet, crop: &[f32], depth_m: f32, success: bool) -> Result<()> {
        self.add_trials(net, crop, &[depth_m], &[success])
    }

    /// Adds several trials at once (same result as adding them one by one).
    pub fn add_trials(&mut self, net: &GraspNet, crops: &[f32], depth_m: &[f32], success: &[bool]) -> Result<()> {
        let n = depth_m.len();
        if success.len() != n || crops.len() != n * 1024 {
            candle_core::bail!(
                "add_trials: {} crops of 32x32 values, {} depths and {} outcomes must agree",
                crops.len() as f64 / 1024.0,
                n,
                success.len()
            );
        }
        if net.method == Method::Dexnet || n == 0 {
            return Ok(());
        }
        let (f, p) = net.inference_features(crops, depth_m, self.sum.device())?;
        self.add_features(net, &f, &p, success)
    }

    /// Adds trials by their trunk features ([`GraspNet::features`] of their crops and depths),
    /// for a caller that has them already (scoring computed them).
    pub fn add_features(&mut self, net: &GraspNet, f: &Tensor, p: &Tensor, success: &[bool]) -> Result<()> {
        let n = success.len();
        if f.dim(0)? != n || p.dim(0)? != n {
            candle_core::bail!("add_features: {} feature rows, {} pose rows and {n} outcomes must agree", f.dim(0)?, p.dim(0)?);
        }
        if net.method == Method::Dexnet || n == 0 {
            return Ok(());
        }
        if net.method == Method::Igml {
            // Copies of the rows: a row of a caller's batch would keep the whole batch alive.
            for (i, &s) in success.iter().enumerate() {
                self.igml_trials.push((f.narrow(0, i, 1)?.detach().copy()?, p.narrow(0, i, 1)?.detach().copy()?, s as u32));
            }
            self.igml_head = None;
            self.count += n;
            return Ok(());
        }
        let y: Vec<f32> = success.iter().map(|&s| s as u8 as f32).collect();
        let y = Tensor::from_slice(&y, (n, 1), f.device())?;
        let r = net.encode(f, p, &y)?.expect("condex has an encoder");
        // Detached: the network's weights are variables, so r carries the autograd graph of
        // the features it came from (for a row of a scored batch, the whole batch's).
        self.sum = (&self.sum + r.sum(0)?)?.detach();
        self.count += n;
        if let Some(keys) = net.attention_keys(f, p)? {
            for i in 0..n {
                self.attended.push((keys.narrow(0, i, 1)?.detach().copy()?, r.narrow(0, i, 1)?.detach().copy()?));
            }
            self.attended_cat = None;
        }
        Ok(())
    }

    /// The task embedding r (zeros before any trial).
    pub fn embedding(&self) -> Result<Tensor> {
        if self.count == 0 { Ok(self.sum.clone()) } else { self.sum.affine(1.0 / self.count as f64, 0.0) }
    }

    /// Success probability of each candidate: crops [N * 32 * 32] and depths [N].
    pub fn score(&mut self, net: &GraspNet, crops: &[f32], depth_m: &[f32]) -> Result<Vec<f32>> {
        let n = depth_m.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let (f, p) = net.inference_features(crops, depth_m, self.sum.device())?;
        self.score_features(net, &f, &p)
    }

    /// Success probability of candidates given their trunk features ([`GraspNet::features`]):
    /// several policies of one network can share one trunk pass.
    pub fn score_features(&mut self, net: &GraspNet, f: &Tensor, p: &Tensor) -> Result<Vec<f32>> {
        let n = f.dim(0)?;
        if n == 0 {
            return Ok(Vec::new());
        }
        if net.method == Method::Igml && self.count > 0 {
            if self.igml_head.is_none() {
                let device = self.sum.device();
                let fc = Tensor::cat(&self.igml_trials.iter().map(|t| &t.0).collect::<Vec<_>>(), 0)?;
                let pc = Tensor::cat(&self.igml_trials.iter().map(|t| &t.1).collect::<Vec<_>>(), 0)?;
                let yc = Tensor::from_vec(self.igml_trials.iter().map(|t| t.2).collect::<Vec<_>>(), self.igml_trials.len(), device)?;
                self.igml_head = Some(adapt_head(&net.head_params(), &fc, &pc, &yc, &net.igml)?);
            }
            let head = self.igml_head.as_ref().expect("adapted above");
            return GraspNet::success_probability(&head.logits(f, p)?)?.to_vec1();
        }
        if self.attended_cat.is_none() && !self.attended.is_empty() {
            let keys = Tensor::cat(&self.attended.iter().map(|t| &t.0).collect::<Vec<_>>(), 0)?.unsqueeze(0)?;
            let values = Tensor::cat(&self.attended.iter().map(|t| &t.1).collect::<Vec<_>>(), 0)?.unsqueeze(0)?;
            self.attended_cat = Some((keys, values));
        }
        let trials = self.attended_cat.as_ref().map(|(k, v)| (k, v));
        let r = net.context_rows(f, p, 1, n, &self.embedding()?.unsqueeze(0)?, trials)?;
        GraspNet::success_probability(&net.head(f, p, Some(&r))?)?.to_vec1()
    }
}
