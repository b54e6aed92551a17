//! `condex demo`: the data pipeline on embedded defaults, small enough to run in a minute:
//! Letters objects, collection, statistics, and pictures of the result.

use anyhow::Result;
use condex_sim::DatasetKind;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemoArgs {
    #[arg(long, default_value = "logs/demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 4)]
    pub instances_per_category: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub jobs: Option<usize>,
}

pub fn run(a: &DemoArgs) -> Result<()> {
    let objects = a.out.join("objects");
    let trials = a.out.join("trials");
    println!("1/4 generating Letters objects into {}", objects.display());
    crate::generate_objects(DatasetKind::Letters, Some(a.instances_per_category), a.seed, &objects, None)?;
    println!("2/4 collecting 30 physics-simulated grasps per object into {}", trials.display());
    // A previous demo with other parameters cannot be resumed: start it afresh.
    if condex_dataset::Dataset::open(&trials).is_err() || !trials.join("run.json").exists() {
        let _ = std::fs::remove_dir_all(&trials);
    }
    let collect_args = crate::collect::CollectArgs {
        objects: objects.clone(),
        out: trials.clone(),
        trials_per_object: 30,
        seed: a.seed,
        jobs: a.jobs,
        sensitivity_every: 2,
        config: None,
        calibration: None,
        engine: condex_sim::Engine::Rapier,
    };
    if let Err(e) = crate::collect::run(&collect_args) {
        tracing::warn!("{e:#}: starting the demo's collection afresh");
        std::fs::remove_dir_all(&trials)?;
        crate::collect::run(&collect_args)?;
    }
    println!("3/4 dataset statistics");
    let stats = crate::stats::run(&crate::stats::StatsArgs { dir: trials.clone(), plot: None, json: None })?;
    println!("4/4 a look at one object");
    let picture = a.out.join("grasps.png");
    condex_eval::plot::object_grasps(&objects, 0, a.seed, &picture)?;
    println!("wrote {}", picture.display());
    println!(
        "demo done: positive rate {:.3}, physics sensitivity {:.3}; see {} and {}",
        stats.positive_rate,
        stats.sensitivity_flip_rate,
        trials.join("stats.png").display(),
        picture.display()
    );
    Ok(())
}
