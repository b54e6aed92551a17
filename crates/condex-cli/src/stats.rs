//! `condex dataset stats`: the paper's statistics of a collected dataset, one figure a line,
//! as JSON, and as a PNG (per-category histograms of per-object positive rates, and the
//! physics sensitivity); and what one trial says about an object's other grasps by distance
//! (`condex_dataset::OutcomeLocality`): the most a planner can learn from one failure.

use anyhow::Result;
use condex_dataset::{Dataset, DatasetStats, LocalityBin, OutcomeLocality, compute_stats, outcome_locality};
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
    // Every shard read and checked first: the manifest's figures are then the rows'.
    let rows = dataset.rows()?;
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
            c.category,
            c.split.name(),
            c.positive_rate,
            c.trials,
            c.objects
        );
    }
    let locality = outcome_locality(&rows, &dataset.manifest.objects);
    for l in &locality {
        print_locality(l);
    }
    #[derive(serde::Serialize)]
    struct Report<'a> {
        #[serde(flatten)]
        stats: &'a DatasetStats,
        locality: &'a [OutcomeLocality],
    }
    let json_path = a.json.clone().unwrap_or_else(|| a.dir.join("stats.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&Report { stats: &stats, locality: &locality })? + "\n")
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", json_path.display()))?;
    let plot_path = a.plot.clone().unwrap_or_else(|| a.dir.join("stats.png"));
    condex_eval::plot::dataset_stats(&stats, &plot_path)?;
    println!("wrote {} and {}", json_path.display(), plot_path.display());
    Ok(stats)
}

fn print_locality(l: &OutcomeLocality) {
    let range = |b: &LocalityBin| match b.to_m {
        Some(to) => format!("{:.0}-{:.0} cm", b.from_m * 100.0, to * 100.0),
        None => format!("over {:.0} cm", b.from_m * 100.0),
    };
    let line = |what: &str, bins: &[LocalityBin], unit: &str| {
        let cells: Vec<String> =
            bins.iter().map(|b| format!("{} {:.3} ({:+.3}, {} {unit})", range(b), b.positive_rate, b.excess, b.count)).collect();
        println!("  {what}: {}", cells.join("; "));
    };
    println!(
        "outcome locality ({}, {} objects): positive rate of an object's other grasps by distance, and in brackets that minus the object's rate",
        l.split.name(),
        l.objects
    );
    line("from a failed grasp", &l.after_failure, "pairs");
    line("from a successful grasp", &l.after_success, "pairs");
    line("every grasp, from the object's mean grasp center", &l.from_center, "grasps");
}
