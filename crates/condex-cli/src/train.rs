//! `condex train`: trains ConDex, DexNet or IGML on a collected dataset, with a progress bar
//! (loss, validation error), early stopping, and the best checkpoint written to `--out`.

use anyhow::{Context, Result};
use condex_dataset::Dataset;
use condex_model::train::Start;
use condex_model::{Method, Model, ModelConfig, TrialTable};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// A collected dataset (`condex collect`).
    #[arg(long)]
    pub data: PathBuf,
    /// condex, dexnet or igml. (DexNet pretrained = dexnet on a homogeneous dataset.)
    #[arg(long)]
    pub method: Method,
    /// The checkpoint to write (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Model config (default: the embedded config/model/light.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue from the checkpoint at --out (weights and step; the optimizer restarts).
    #[arg(long)]
    pub resume: bool,
    /// Start from a trained checkpoint's weights (e.g. ConDex from DexNet): every tensor of the
    /// same name is copied, ConDex's extra fc4 inputs start at zero, and the checkpoint's input
    /// normalization is kept. The step count and optimizer start afresh.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Override training.max_steps.
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Where to train: cpu, or cuda / cuda:N (a build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

pub fn run(a: &TrainArgs) -> Result<()> {
    let mut config = ModelConfig::load(a.config.as_deref())?;
    if let Some(s) = a.max_steps {
        config.training.max_steps = s;
    }
    let device = condex_model::device(&a.device).context("option --device")?;
    let dataset = Dataset::open(&a.data)?;
    let table = TrialTable::load(&dataset, &device).with_context(|| format!("loading {}", a.data.display()))?;
    let start = if a.resume {
        let (model, meta) = Model::load(&a.out, &device)?;
        let step = meta.training["step"].as_u64().unwrap_or(0) as usize;
        tracing::info!("resuming {} from step {step}", a.out.display());
        Start::Resume { model, step }
    } else if let Some(init) = &a.init {
        let (model, _) = Model::load(init, &device)?;
        tracing::info!("warm start from {} ({})", init.display(), model.net.method.name());
        Start::WarmStart { model, from: init.display().to_string() }
    } else {
        Start::Fresh
    };
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    let bar = ProgressBar::new(config.training.max_steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} train [{bar:40}] {pos}/{len} steps {msg} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut last_val = f64::NAN;
    let note = serde_json::json!({
        "dir": a.data.display().to_string(),
        "dataset": dataset.manifest.run.dataset,
        "homogeneous": dataset.manifest.run.homogeneous,
        "rows": dataset.manifest.total_rows,
    });
    let report = condex_model::train::train(&table, a.method, &config, &a.out, start, note, &mut |p| {
        bar.set_position(p.step as u64);
        if let Some(v) = p.val_error {
            last_val = v;
            if bar.is_hidden() {
                tracing::info!("step {}/{}: loss {:.4}, validation error {v:.4}", p.step, p.max_steps, p.loss);
            }
        }
        bar.set_message(format!("loss {:.4} val err {last_val:.4}", p.loss));
    })?;
    bar.finish_and_clear();
    println!(
        "trained {} ({} parameters) for {} steps in {:.0} s on {} objects ({} validation): best validation error {:.4} at step {}{}; wrote {}",
        report.method.name(),
        report.parameters,
        report.steps,
        report.seconds,
        report.train_objects,
        report.val_objects,
        report.best_val_error,
        report.best_step,
        if report.stopped_early { " (stopped early)" } else { "" },
        a.out.display()
    );
    Ok(())
}
