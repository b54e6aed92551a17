//! Training (`condex train`) and the error-rate measure the evaluation uses.
//!
//! ConDex meta-training follows the paper. Each step samples `batch_objects` training
//! objects, draws K in 0..=max_context, splits each object's trials at random into K context
//! and the rest as targets, and minimizes the cross-entropy over the targets. IGML samples the
//! same episodes and meta-trains by first-order MAML (`crate::igml`). DexNet trains on
//! random batches of single trials. Both use AdamW, evaluate the validation error every
//! `eval_every` steps, keep the best checkpoint, and stop early after `patience` evaluations
//! without improvement. A NaN loss stops training with an error; the last good checkpoint
//! stays as it was.

use crate::ModelError;
use crate::checkpoint::Model;
use crate::config::ModelConfig;
use crate::conv::ConvKernels;
use crate::data::{ObjectSpan, TrialTable};
use crate::igml;
use crate::net::{GraspNet, Method};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use condex_dataset::Split;
use rand::seq::{IndexedRandom, SliceRandom};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::Instant;

/// One progress report.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    pub step: usize,
    pub max_steps: usize,
    pub loss: f32,
    /// Set on evaluation steps.
    pub val_error: Option<f64>,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainReport {
    pub method: Method,
    pub steps: usize,
    pub best_step: usize,
    pub best_val_error: f64,
    pub stopped_early: bool,
    pub parameters: usize,
    pub seconds: f64,
    pub train_objects: usize,
    pub val_objects: usize,
}

/// Training objects of the table, split into (train, validation): `fraction` of the
/// training-split objects, chosen by `seed`, validate.
pub fn split_validation(table: &TrialTable, seed: u64, fraction: f64) -> (Vec<&ObjectSpan>, Vec<&ObjectSpan>) {
    let mut train: Vec<&ObjectSpan> = table.objects.iter().filter(|o| o.split == Split::Train && o.len >= 2).collect();
    train.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_da7a));
    let n_val = ((train.len() as f64 * fraction).ceil() as usize).clamp(1, train.len().saturating_sub(1).max(1));
    let val = train.split_off(train.len() - n_val);
    (train, val)
}

fn row_tensor(rows: &[u32], device: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_slice(rows, rows.len(), device)
}

/// Image and pose features of `rows`, computed in chunks.
pub fn features_of(net: &GraspNet, table: &TrialTable, rows: &[u32]) -> candle_core::Result<(Tensor, Tensor)> {
    let device = table.crops.device();
    let (mut fs, mut ps) = (Vec::new(), Vec::new());
    for chunk in rows.chunks(512) {
        let idx = row_tensor(chunk, device)?;
        let (f, p) = net.features(&table.crops.index_select(&idx, 0)?, &table.depth_m.index_select(&idx, 0)?)?;
        fs.push(f);
        ps.push(p);
    }
    Ok((Tensor::cat(&fs, 0)?, Tensor::cat(&ps, 0)?))
}

/// Error rate (FP + FN) / (P + N) at threshold 0.5 on `objects`, with `k` context trials
/// drawn at random (`draws` times per object) and the object's other trials as targets.
/// DexNet ignores the context.
pub fn error_rate<R: Rng + ?Sized>(
    net: &GraspNet,
    table: &TrialTable,
    objects: &[&ObjectSpan],
    k: usize,
    draws: usize,
    rng: &mut R,
) -> Result<f64, ModelError> {
    Ok(error_curve(net, table, objects, &[k], draws, rng, &mut |_| {})?[0])
}

/// Error rate at each context count in `ks` (the paper's curve), with features computed once
/// per object: for every object and count k, `draws` random splits into k context trials and
/// the rest as targets. Objects with no more trials than the largest k are skipped, so every
/// count is measured on the same objects; every method consumes the random draws alike, so
/// for one seed all methods are scored on the same splits.
pub fn error_curve<R: Rng + ?Sized>(
    net: &GraspNet,
    table: &TrialTable,
    objects: &[&ObjectSpan],
    ks: &[usize],
    draws: usize,
    rng: &mut R,
    on_object: &mut dyn FnMut(usize),
) -> Result<Vec<f64>, ModelError> {
    let per_object = error_counts(net, table, objects, ks, draws, rng, on_object)?;
    Ok((0..ks.len())
        .map(|ki| {
            let (e, t) = per_object.iter().flatten().fold((0, 0), |(e, t), counts| (e + counts[ki].errors, t + counts[ki].targets));
            if t == 0 { f64::NAN } else { e as f64 / t as f64 }
        })
        .collect())
}

/// One object's errors at one context count, over its draws.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ErrorCount {
    pub errors: usize,
    pub targets: usize,
}

impl ErrorCount {
    pub fn rate(&self) -> f64 {
        if self.targets == 0 { f64::NAN } else { self.errors as f64 / self.targets as f64 }
    }
}

/// [`error_curve`]'s counts object by object (`None` for an object it skips), for paired
/// comparisons: two networks, or one network on two labelings of the same trials, scored
/// with one seed see the same splits.
pub fn error_counts<R: Rng + ?Sized>(
    net: &GraspNet,
    table: &TrialTable,
    objects: &[&ObjectSpan],
    ks: &[usize],
    draws: usize,
    rng: &mut R,
    on_object: &mut dyn FnMut(usize),
) -> Result<Vec<Option<Vec<ErrorCount>>>, ModelError> {
    let k_max = ks.iter().copied().max().unwrap_or(0);
    let mut out = Vec::with_capacity(objects.len());
    for (n, o) in objects.iter().enumerate() {
        on_object(n);
        if o.len <= k_max {
            out.push(None);
            continue;
        }
        let scorer = ObjectScorer::new(net, table, o)?;
        let mut counts = vec![ErrorCount::default(); ks.len()];
        for (ki, &k) in ks.iter().enumerate() {
            // The same draws for every method (DexNet's are cheap: its scores are computed once),
            // so all methods see the same context/target splits for one seed.
            let draws = if k == 0 { 1 } else { draws };
            for _ in 0..draws {
                let mut order: Vec<u32> = (0..o.len as u32).collect();
                order.shuffle(rng);
                let (ctx, tgt) = order.split_at(k);
                let prob = scorer.probabilities(ctx, tgt)?;
                for (q, &t) in prob.iter().zip(tgt) {
                    counts[ki].errors += ((*q >= 0.5) != (scorer.labels[t as usize] == 1)) as usize;
                    counts[ki].targets += 1;
                }
            }
        }
        out.push(Some(counts));
    }
    Ok(out)
}

/// One object's trials, their features computed once, scored by one network against any
/// split into context and target trials (indices into the object's trials).
pub struct ObjectScorer<'a> {
    net: &'a GraspNet,
    /// The object's labels, in its trial order.
    pub labels: &'a [u8],
    f: Tensor,
    p: Tensor,
    r_all: Option<Tensor>,
    keys_all: Option<Tensor>,
    /// DexNet's scores, and IGML's before adaptation: they do not depend on the split.
    context_free: Option<Vec<f32>>,
}

impl<'a> ObjectScorer<'a> {
    pub fn new(net: &'a GraspNet, table: &'a TrialTable, o: &ObjectSpan) -> Result<Self, ModelError> {
        let device = table.crops.device();
        let rows: Vec<u32> = (o.start as u32..(o.start + o.len) as u32).collect();
        let (f, p) = features_of(net, table, &rows)?;
        let labels = &table.labels[o.start..o.start + o.len];
        let y = Tensor::from_vec(labels.iter().map(|&l| l as f32).collect::<Vec<_>>(), (o.len, 1), device)?;
        let r_all = net.encode(&f, &p, &y)?;
        let keys_all = net.attention_keys(&f, &p)?;
        let context_free = match r_all {
            None => Some(GraspNet::success_probability(&net.head(&f, &p, None)?)?.to_vec1()?),
            Some(_) => None,
        };
        Ok(Self { net, labels, f, p, r_all, keys_all, context_free })
    }

    /// Success probabilities of the `tgt` trials with the `ctx` trials as context.
    pub fn probabilities(&self, ctx: &[u32], tgt: &[u32]) -> Result<Vec<f32>, ModelError> {
        let (net, f, p) = (self.net, &self.f, &self.p);
        let device = f.device();
        let k = ctx.len();
        Ok(match (&self.r_all, &self.context_free) {
            (_, Some(_)) if net.method == Method::Igml && k > 0 => {
                let (ci, ti) = (row_tensor(ctx, device)?, row_tensor(tgt, device)?);
                let yc: Vec<u32> = ctx.iter().map(|&c| self.labels[c as usize] as u32).collect();
                let head = igml::adapt_head(
                    &net.head_params(),
                    &f.index_select(&ci, 0)?,
                    &p.index_select(&ci, 0)?,
                    &Tensor::from_vec(yc, k, device)?,
                    &net.igml,
                )?;
                GraspNet::success_probability(&head.logits(&f.index_select(&ti, 0)?, &p.index_select(&ti, 0)?)?)?.to_vec1()?
            }
            (_, Some(all)) => tgt.iter().map(|&t| all[t as usize]).collect(),
            (Some(r_all), None) => {
                let tgt_idx = row_tensor(tgt, device)?;
                let (ft, pt) = (f.index_select(&tgt_idx, 0)?, p.index_select(&tgt_idx, 0)?);
                let r = if k > 0 {
                    let ci = row_tensor(ctx, device)?;
                    let ri = r_all.index_select(&ci, 0)?.unsqueeze(0)?;
                    let keys = match &self.keys_all {
                        Some(keys) => Some(keys.index_select(&ci, 0)?.unsqueeze(0)?),
                        None => None,
                    };
                    Some(net.context_rows(&ft, &pt, 1, tgt.len(), &ri.mean(1)?, keys.as_ref().map(|keys| (keys, &ri)))?)
                } else {
                    None
                };
                GraspNet::success_probability(&net.head(&ft, &pt, r.as_ref())?)?.to_vec1()?
            }
            (None, None) => unreachable!("a network without an encoder scores without context"),
        })
    }
}

/// The largest context the validation error scores with.
const VALIDATION_CONTEXT: usize = 10;

/// The validation figure early stopping watches: mean error over K in {0, 5, 10} (ConDex)
/// or the plain error (DexNet).
fn validation_error(net: &GraspNet, table: &TrialTable, val: &[&ObjectSpan], seed: u64) -> Result<f64, ModelError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0a11_da7e);
    match net.method {
        Method::Dexnet => error_rate(net, table, val, 0, 1, &mut rng),
        Method::Condex | Method::Igml => {
            let ks = [0, 5, VALIDATION_CONTEXT];
            let mut sum = 0.0;
            for k in ks {
                sum += error_rate(net, table, val, k, 3, &mut rng)?;
            }
            Ok(sum / ks.len() as f64)
        }
    }
}

/// A NaN or infinite loss stops training; the last good checkpoint stays as it was.
fn check_loss(loss: f32, step: usize, best_step: usize, out: &Path) -> Result<(), ModelError> {
    if loss.is_finite() {
        return Ok(());
    }
    Err(ModelError::Training(format!(
        "the loss became {loss} at step {step}; stopped. The last good checkpoint (step {best_step}) is unchanged at {}; try a lower training.learning_rate",
        out.display()
    )))
}

/// One meta-training batch: `objects` objects with `tt` trials each, every object's rows
/// shuffled, the first `k` of each its context and the rest its targets. `f` and `p` are the
/// features of all rows, object by object.
struct Episode {
    objects: usize,
    tt: usize,
    k: usize,
    labels: Vec<u32>,
    f: Tensor,
    p: Tensor,
}

impl Episode {
    fn sample(
        net: &GraspNet,
        table: &TrialTable,
        episodic: &[&ObjectSpan],
        batch_objects: usize,
        max_context: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, ModelError> {
        let b = batch_objects.min(episodic.len());
        let tt = episodic[0].len;
        let k = rng.random_range(0..=max_context.min(tt - 1));
        let mut idx: Vec<u32> = Vec::with_capacity(b * tt);
        for o in episodic.sample(rng, b) {
            let mut rows: Vec<u32> = (o.start as u32..(o.start + o.len) as u32).collect();
            rows.shuffle(rng);
            idx.extend_from_slice(&rows);
        }
        let ids = row_tensor(&idx, table.crops.device())?;
        let (f, p) = net.features(&table.crops.index_select(&ids, 0)?, &table.depth_m.index_select(&ids, 0)?)?;
        let labels = idx.iter().map(|&r| table.labels[r as usize] as u32).collect();
        Ok(Self { objects: b, tt, k, labels, f, p })
    }

    /// Rows [objects * k, D] of the context trials of a per-row tensor [objects * tt, D].
    fn context(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let d = x.dim(1)?;
        x.reshape((self.objects, self.tt, d))?.narrow(1, 0, self.k)?.reshape((self.objects * self.k, d))
    }

    /// Rows [objects * (tt - k), D] of the targets.
    fn target(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (d, m) = (x.dim(1)?, self.tt - self.k);
        x.reshape((self.objects, self.tt, d))?.narrow(1, self.k, m)?.reshape((self.objects * m, d))
    }

    fn pick(&self, context: bool) -> Vec<u32> {
        let range = if context { 0..self.k } else { self.k..self.tt };
        (0..self.objects).flat_map(|i| range.clone().map(move |j| i * self.tt + j)).map(|r| self.labels[r]).collect()
    }

    fn context_labels(&self, device: &Device) -> candle_core::Result<Tensor> {
        let y = self.pick(true);
        Tensor::from_vec(y, self.objects * self.k, device)
    }

    fn context_labels_f32(&self, device: &Device) -> candle_core::Result<Tensor> {
        let y: Vec<f32> = self.pick(true).into_iter().map(|v| v as f32).collect();
        Tensor::from_vec(y, (self.objects * self.k, 1), device)
    }

    /// Labels of every row, context and targets, object by object.
    fn all_labels(&self, device: &Device) -> candle_core::Result<Tensor> {
        Tensor::from_vec(self.labels.clone(), self.objects * self.tt, device)
    }

    fn target_labels(&self, device: &Device) -> candle_core::Result<Tensor> {
        let y = self.pick(false);
        Tensor::from_vec(y, self.objects * (self.tt - self.k), device)
    }
}

/// Where training starts.
pub enum Start {
    /// A fresh network with the normalization of the training objects.
    Fresh,
    /// Continue a checkpoint of the same method from its step (the optimizer restarts).
    Resume { model: Model, step: usize },
    /// A fresh network whose matching weights and normalization come from a trained
    /// checkpoint (`Model::warm_start_from`), e.g. ConDex from DexNet; `from` names it in the
    /// new checkpoint's training record.
    WarmStart { model: Model, from: String },
}

/// Trains `method` on `table` from `start`, writing the best checkpoint to `out`.
pub fn train(
    table: &TrialTable,
    method: Method,
    config: &ModelConfig,
    out: &Path,
    start: Start,
    dataset_note: serde_json::Value,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainReport, ModelError> {
    let t = &config.training;
    let device = table.crops.device().clone();
    let (train_objects, val_objects) = split_validation(table, t.seed, 0.05);
    if train_objects.is_empty() {
        return Err(ModelError::Training("the dataset has no training-split objects with trials".into()));
    }
    // The validation error must be a number: ConDex's and IGML's take contexts of up to
    // VALIDATION_CONTEXT trials and score the rest of each object.
    let needed = if method == Method::Dexnet { 1 } else { VALIDATION_CONTEXT + 1 };
    if val_objects.is_empty() {
        return Err(ModelError::Training("the dataset is too small to hold out validation objects (5 % of the training split)".into()));
    }
    // Objects with fewer trials are left out of the figure; at least one must take part.
    let most = val_objects.iter().map(|o| o.len).max().unwrap_or(0);
    if most < needed {
        return Err(ModelError::Training(format!(
            "no validation object has more than {most} trials; {} validation scores contexts of up to {VALIDATION_CONTEXT} trials and needs at least {needed} on an object: collect more trials per object",
            method.name()
        )));
    }
    let fresh = |norm| -> Result<Model, ModelError> {
        let mut model = Model::new(method, &config.network, norm, t.seed, &device)?;
        model.net.igml = config.igml.clone();
        Ok(model)
    };
    let mut warm_start = serde_json::Value::Null;
    let (mut model, start_step) = match start {
        Start::Resume { model, step } => (model, step),
        Start::Fresh => (fresh(table.normalization(&train_objects))?, 0),
        Start::WarmStart { model: src, from } => {
            let mut model = fresh(src.net.normalization)?;
            let copied = model.warm_start_from(&src)?;
            warm_start = serde_json::json!({ "from": from, "method": src.net.method, "tensors": copied });
            (model, 0)
        }
    };
    if model.net.method != method {
        return Err(ModelError::Training(format!(
            "the checkpoint to resume holds a {} network, not {}",
            model.net.method.name(),
            method.name()
        )));
    }
    if method == Method::Igml && model.net.igml != config.igml {
        return Err(ModelError::Training(format!(
            "the checkpoint to resume was meta-trained with {:?}, the config says {:?}: the inner loop cannot change mid-training",
            model.net.igml, config.igml
        )));
    }
    // The fastest kernels this CPU has for the precision asked; bf16 needs AMX. On a GPU,
    // candle's own (f32) ops, whatever the precision.
    let wanted = match t.precision {
        _ if !device.is_cpu() => ConvKernels::CandleOps,
        crate::config::Precision::Bf16 if ConvKernels::AmxBf16.available() => ConvKernels::AmxBf16,
        crate::config::Precision::F32Reference => ConvKernels::Reference,
        _ => ConvKernels::Avx2,
    };
    let kernels = model.net.set_training_kernels(wanted);
    if t.precision == crate::config::Precision::Bf16 && kernels == ConvKernels::CandleOps {
        tracing::warn!("training.precision = \"bf16\" is a CPU (AMX) precision: training on {device:?} in f32");
    } else if t.precision == crate::config::Precision::Bf16 && kernels != ConvKernels::AmxBf16 {
        tracing::warn!("training.precision = \"bf16\", but this CPU has no AMX: training in f32");
    }
    tracing::info!("training convolutions: {}", kernels.name());
    let mut opt =
        AdamW::new(model.vars.all_vars(), ParamsAdamW { lr: t.learning_rate, weight_decay: t.weight_decay, ..Default::default() })?;
    let mut rng = ChaCha8Rng::seed_from_u64(t.seed.wrapping_add(start_step as u64));
    // Episodes use objects with the full number of trials, so every batch is rectangular.
    let episode_len = train_objects.iter().map(|o| o.len).max().unwrap_or(0);
    let episodic: Vec<&ObjectSpan> = train_objects.iter().copied().filter(|o| o.len == episode_len).collect();
    let train_rows: Vec<u32> = train_objects.iter().flat_map(|o| o.start as u32..(o.start + o.len) as u32).collect();
    let started = Instant::now();
    let (mut best_error, mut best_step, mut stale) = (f64::INFINITY, start_step, 0usize);
    let mut step = start_step;
    let mut stopped_early = false;
    while step < t.max_steps {
        step += 1;
        opt.set_learning_rate(t.learning_rate_at(step));
        // Each method's loss; IGML also gives its adapted heads, whose gradients go to the
        // meta-head (first-order MAML).
        let (loss, igml_heads) = match method {
            Method::Condex => {
                let e = Episode::sample(&model.net, table, &episodic, t.batch_objects, t.max_context, &mut rng)?;
                let (b, k, dim) = (e.objects, e.k, config.network.embedding_dim);
                let (fc, pc) = (e.context(&e.f)?, e.context(&e.p)?);
                let (r, trials) = if k > 0 {
                    let ri = model.net.encode(&fc, &pc, &e.context_labels_f32(&device)?)?.expect("condex encodes").reshape((b, k, dim))?;
                    let keys = model.net.attention_keys(&fc, &pc)?.map(|keys| keys.reshape((b, k, ()))).transpose()?;
                    (ri.mean(1)?, keys.map(|keys| (keys, ri)))
                } else {
                    (Tensor::zeros((b, dim), DType::F32, &device)?, None)
                };
                // The targets: the object's other trials, or all of its trials (context too).
                let (f, p, y, m) = if t.targets_include_context {
                    (e.f.clone(), e.p.clone(), e.all_labels(&device)?, e.tt)
                } else {
                    (e.target(&e.f)?, e.target(&e.p)?, e.target_labels(&device)?, e.tt - e.k)
                };
                let rt = model.net.context_rows(&f, &p, b, m, &r, trials.as_ref().map(|(keys, ri)| (keys, ri)))?;
                let logits = model.net.head(&f, &p, Some(&rt))?;
                (candle_nn::loss::cross_entropy(&logits, &y)?, None)
            }
            Method::Igml => {
                // First-order MAML: each object's head is adapted on its context (features
                // detached); the target loss's gradients with respect to the adapted heads are
                // summed onto the meta-head, and the trunk gets the target loss's own gradient.
                let e = Episode::sample(&model.net, table, &episodic, t.batch_objects, t.max_context, &mut rng)?;
                let theta = model.net.head_params();
                let start = theta.detached();
                let (fc, pc) = (e.context(&e.f)?, e.context(&e.p)?);
                let (ft, pt) = (e.target(&e.f)?, e.target(&e.p)?);
                let yc = e.context_labels(&device)?;
                let (k, m) = (e.k, e.tt - e.k);
                let mut fast = Vec::with_capacity(e.objects);
                let mut logits = Vec::with_capacity(e.objects);
                for i in 0..e.objects {
                    let adapted = if k > 0 {
                        igml::adapt_head(
                            &start,
                            &fc.narrow(0, i * k, k)?,
                            &pc.narrow(0, i * k, k)?,
                            &yc.narrow(0, i * k, k)?,
                            &model.net.igml,
                        )?
                    } else {
                        start.clone()
                    };
                    let vars = adapted.to_vars()?;
                    logits.push(igml::HeadParams::from_vars(&vars).logits(&ft.narrow(0, i * m, m)?, &pt.narrow(0, i * m, m)?)?);
                    fast.push(vars);
                }
                (candle_nn::loss::cross_entropy(&Tensor::cat(&logits, 0)?, &e.target_labels(&device)?)?, Some((theta, fast)))
            }
            Method::Dexnet => {
                let idx: Vec<u32> = (0..t.batch_samples).map(|_| train_rows[rng.random_range(0..train_rows.len())]).collect();
                let ids = row_tensor(&idx, &device)?;
                let (f, p) = model.net.features(&table.crops.index_select(&ids, 0)?, &table.depth_m.index_select(&ids, 0)?)?;
                let y: Vec<u32> = idx.iter().map(|&r| table.labels[r as usize] as u32).collect();
                let logits = model.net.head(&f, &p, None)?;
                (candle_nn::loss::cross_entropy(&logits, &Tensor::from_vec(y, idx.len(), &device)?)?, None)
            }
        };
        let loss_value: f32 = loss.to_scalar()?;
        check_loss(loss_value, step, best_step, out)?;
        let mut grads = loss.backward()?;
        if let Some((theta, fast)) = igml_heads {
            // Each object's adapted-head gradient, summed onto the meta-head.
            for (j, meta) in theta.tensors().into_iter().enumerate() {
                let mut sum: Option<Tensor> = None;
                for vars in &fast {
                    if let Some(g) = grads.remove(vars[j].as_tensor()) {
                        sum = Some(match sum {
                            Some(s) => (s + g)?,
                            None => g,
                        });
                    }
                }
                if let Some(g) = sum {
                    grads.insert(meta, g);
                }
            }
        }
        opt.step(&grads)?;
        let mut val_error = None;
        if step % t.eval_every == 0 || step == t.max_steps {
            let e = validation_error(&model.net, table, &val_objects, t.seed)?;
            if !e.is_finite() {
                return Err(ModelError::Training(format!(
                    "the validation error is {e} at step {step}; the best checkpoint so far (step {best_step}) is unchanged at {}",
                    out.display()
                )));
            }
            val_error = Some(e);
            if e < best_error {
                // A step can make the weights NaN while its loss was still finite (NaN scores
                // count as "fails" in the error): such weights are never saved.
                if let Some(name) = model.non_finite_tensor()? {
                    return Err(ModelError::Training(format!(
                        "tensor `{name}` became NaN or infinite at step {step}; the best checkpoint so far (step {best_step}) is unchanged at {}; try a lower training.learning_rate",
                        out.display()
                    )));
                }
                best_error = e;
                best_step = step;
                stale = 0;
                model.save(
                    out,
                    serde_json::json!({
                        "dataset": dataset_note, "step": step, "seed": t.seed, "val_error": e,
                        "train_objects": train_objects.len(), "val_objects": val_objects.len(),
                        "config": config, "warm_start": warm_start, "convolutions": kernels.name(),
                    }),
                )?;
            } else {
                stale += 1;
            }
        }
        on_progress(Progress { step, max_steps: t.max_steps, loss: loss_value, val_error });
        if stale >= t.patience {
            stopped_early = true;
            break;
        }
    }
    if !best_error.is_finite() {
        return Err(ModelError::Training(format!(
            "nothing was trained or saved: the run starts at step {start_step} and training.max_steps is {} ({} is unchanged)",
            t.max_steps,
            out.display()
        )));
    }
    Ok(TrainReport {
        method,
        steps: step,
        best_step,
        best_val_error: best_error,
        stopped_early,
        parameters: model.parameter_count(),
        seconds: started.elapsed().as_secs_f64(),
        train_objects: train_objects.len(),
        val_objects: val_objects.len(),
    })
}
