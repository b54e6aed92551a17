//! `condex eval`: the paper's error rate vs number of context trials, (FP + FN) / (P + N) at
//! threshold 0.5, for context counts 0..=20 on the IC or CC objects of a collected dataset,
//! for each checkpoint given. Writes `error-vs-context-<dataset>-<split>.json`, `.md` and `.png` into `--out`.
//!
//! `condex eval grasp` ([`crate::grasp`]) is the grasp accuracy in simulation; `condex eval
//! regrasp` ([`crate::regrasp`]) what one failed grasp teaches ConDex and DexNet.
//!
//! Every method is measured on the same objects and the same random context draws (one seed);
//! DexNet ignores the context, so its curve is flat by construction.

use anyhow::{Context, Result, bail};
use candle_core::Device;
use condex_dataset::{Dataset, Split};
use condex_model::{Method, Model, TrialTable};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use serde_json::json;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalSplit {
    Ic,
    Cc,
}

#[derive(clap::Subcommand)]
pub enum EvalCommand {
    /// Grasp accuracy in the physics simulator: every policy grasps the same objects in the
    /// same scenes (JSON + PNG).
    Grasp(crate::grasp::GraspEvalArgs),
    /// What one failed grasp teaches each planner: ConDex and DexNet regrasp in the same
    /// scene, every candidate's outcome known (JSON + Markdown + PNG).
    Regrasp(crate::regrasp::RegraspEvalArgs),
    /// Every target trial's label and predictions beside the hidden physics its grasp met
    /// (mass, center of mass, the friction under each finger), as CSV for
    /// `scripts/ceiling.py`.
    Ceiling(crate::ceiling::CeilingArgs),
    /// The same grasps in rapier and MuJoCo: label agreement, and each checkpoint's error
    /// vs context on both engines' labels (JSON + Markdown + PNG).
    Engines(crate::engines::EnginesEvalArgs),
}

pub(crate) fn split_of(split: EvalSplit) -> Split {
    match split {
        EvalSplit::Ic => Split::Ic,
        EvalSplit::Cc => Split::Cc,
    }
}

/// `condex eval --data DIR --split ic|cc --out DIR`: the error rate vs context count;
/// `condex eval grasp ...`: the grasp accuracy in simulation.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    /// A collected dataset (`condex collect`).
    #[arg(long, required = true)]
    pub data: Option<PathBuf>,
    #[arg(long, required = true)]
    pub split: Option<EvalSplit>,
    /// Where the JSON and the plot go.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Checkpoints to compare (`condex train --out`); one curve each. Default: the shipped
    /// ones for the dataset under models/ (ConDex, IGML, DexNet, DexNet pretrained).
    #[arg(long, num_args = 1..)]
    pub checkpoint: Vec<PathBuf>,
    /// Random context draws per object and count.
    #[arg(long, default_value_t = 5)]
    pub draws: usize,
    /// Largest context count (the paper: 20; training used at most 15).
    #[arg(long, default_value_t = 20)]
    pub max_context: usize,
    /// Evaluate only the first N objects of the split (0 = all).
    #[arg(long, default_value_t = 0)]
    pub objects: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(a: &EvalArgs) -> Result<()> {
    match &a.command {
        Some(EvalCommand::Grasp(g)) => return crate::grasp::run(g),
        Some(EvalCommand::Regrasp(r)) => return crate::regrasp::run(r),
        Some(EvalCommand::Ceiling(c)) => return crate::ceiling::run(c),
        Some(EvalCommand::Engines(e)) => return crate::engines::run(e),
        None => {}
    }
    let (Some(data), Some(split), Some(out)) = (&a.data, a.split, &a.out) else {
        bail!("condex eval needs --data, --split and --out (or `condex eval grasp`)");
    };
    let device = Device::Cpu;
    let dataset = Dataset::open(data)?;
    let table = TrialTable::load(&dataset, &device).with_context(|| format!("loading {}", data.display()))?;
    let split = split_of(split);
    let checkpoints = if a.checkpoint.is_empty() { crate::grasp::shipped(&dataset.manifest.run.dataset) } else { a.checkpoint.clone() };
    if checkpoints.is_empty() {
        bail!("no checkpoints: none given with --checkpoint and none shipped as models/{}-*.safetensors", dataset.manifest.run.dataset);
    }
    let mut objects: Vec<_> = table.objects.iter().filter(|o| o.split == split && o.len > a.max_context).collect();
    if a.objects > 0 {
        objects.truncate(a.objects);
    }
    if objects.is_empty() {
        bail!("{} has no {} objects with more than {} trials", data.display(), split.name(), a.max_context);
    }
    let ks: Vec<usize> = (0..=a.max_context).collect();
    let mut methods = Vec::new();
    for path in &checkpoints {
        let (model, meta) = Model::load(path, &device).with_context(|| format!("loading checkpoint {}", path.display()))?;
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_string();
        let bar = ProgressBar::new(objects.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{spinner} eval {msg} [{bar:40}] {pos}/{len} objects eta {eta}")
                .expect("template")
                .progress_chars("=> "),
        );
        bar.set_message(name.clone());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
        let curve =
            condex_model::train::error_curve(&model.net, &table, &objects, &ks, a.draws, &mut rng, &mut |n| bar.set_position(n as u64))?;
        bar.finish_and_clear();
        println!(
            "{name} ({}): error at 0 / 5 / 10 / 20 contexts: {}",
            model.net.method.name(),
            [0, 5, 10, 20].iter().filter_map(|&k| curve.get(k).map(|e| format!("{e:.3}"))).collect::<Vec<_>>().join(" / ")
        );
        methods.push(json!({
            "name": name,
            "method": model.net.method.name(),
            "checkpoint": path.display().to_string(),
            "training": meta.training,
            "error_rate": curve,
        }));
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let report = json!({
        "dataset": data.display().to_string(),
        "split": split.name(),
        "objects": objects.len(),
        "draws_per_object_and_count": a.draws,
        "context_counts": ks,
        "seed": a.seed,
        "methods": methods,
    });
    let json_path = out.join(format!("error-vs-context-{}-{}.json", dataset.manifest.run.dataset, split.name()));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", json_path.display()))?;
    let png_path = out.join(format!("error-vs-context-{}-{}.png", dataset.manifest.run.dataset, split.name()));
    let curves: Vec<(String, bool, Vec<f64>)> = report["methods"]
        .as_array()
        .expect("methods")
        .iter()
        .map(|m| {
            let curve = m["error_rate"].as_array().expect("curve").iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
            (m["name"].as_str().unwrap_or("").to_string(), m["method"] == Method::Dexnet.name(), curve)
        })
        .collect();
    let md_path = out.join(format!("error-vs-context-{}-{}.md", dataset.manifest.run.dataset, split.name()));
    let shown = [0usize, 1, 2, 5, 10, 15, 20];
    let mut md = format!(
        "Error rate (FP + FN) / (P + N) vs context trials, {} {} ({} objects, {} draws per object and count, seed {}):\n\n| method | {} |\n| --- |{}\n",
        dataset.manifest.run.dataset,
        split.name().to_uppercase(),
        objects.len(),
        a.draws,
        a.seed,
        shown.iter().filter(|&&k| k <= a.max_context).map(|k| k.to_string()).collect::<Vec<_>>().join(" | "),
        " --- |".repeat(shown.iter().filter(|&&k| k <= a.max_context).count()),
    );
    for (name, _, curve) in &curves {
        let cells: Vec<String> = shown.iter().filter_map(|&k| curve.get(k)).map(|e| format!("{e:.3}")).collect();
        md.push_str(&format!("| {name} | {} |\n", cells.join(" | ")));
    }
    std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
    crate::plot::error_vs_context(
        &format!(
            "error rate vs context trials, {} {} ({} objects)",
            dataset.manifest.run.dataset,
            split.name().to_uppercase(),
            objects.len()
        ),
        &curves,
        &png_path,
    )?;
    println!("wrote {} and {}", json_path.display(), png_path.display());
    Ok(())
}
