//! `condex dataset stats`: the paper's statistics of a collected dataset, one figure a line,
//! as JSON, and as a PNG (per-category histograms of per-object positive rates, and the
//! physics sensitivity).

use anyhow::Result;
use condex_dataset::{Dataset, DatasetStats, compute_stats};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct StatsArgs {
    /// A collected dataset directory.
    pub dir: PathBuf,
    /// Where to write the plot (default: DIR/stats.png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Where to write the JSON (default: DIR/stats.json).
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(a: &StatsArgs) -> Result<DatasetStats> {
    let dataset = Dataset::open(&a.dir)?;
    let stats = compute_stats(&dataset.manifest);
    println!("dataset: {}", stats.dataset);
    println!("objects: {}", stats.objects);
    println!("trials: {}", stats.trials);
    println!("positive rate: {:.3}", stats.positive_rate);
    println!(
        "physics sensitivity (label flips on homogeneous twins): {:.3} ({} trials on {} objects)",
        stats.sensitivity_flip_rate, stats.sensitivity_trials, stats.sensitivity_objects
    );
    println!("positive rate of the homogeneous twins: {:.3}", stats.homogeneous_positive_rate);
    println!("objects with fewer trials than asked (few candidates): {}", stats.objects_with_fewer_trials);
    for c in &stats.categories {
        println!(
            "category {} ({}): positive rate {:.3} over {} trials on {} objects",
            c.category, c.split.name(), c.positive_rate, c.trials, c.objects
        );
    }
    let json_path = a.json.clone().unwrap_or_else(|| a.dir.join("stats.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&stats)? + "\n")
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", json_path.display()))?;
    let plot_path = a.plot.clone().unwrap_or_else(|| a.dir.join("stats.png"));
    crate::plot::dataset_stats(&stats, &plot_path)?;
    println!("wrote {} and {}", json_path.display(), plot_path.display());
    Ok(stats)
}
