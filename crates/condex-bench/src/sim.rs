//! `condex bench sim`: grasp trials per second per core for the full trial protocol (place,
//! close, lift, hold, shake), and the cost of the rest of collection (settling, rendering a
//! 640x480 depth frame, antipodal sampling), on each physics engine in one run, the same
//! objects and grasps on each. One thread; one figure a line; JSON beside.

use anyhow::Result;
use condex_sim::collect::Collector;
use condex_sim::engine::Settled;
use condex_sim::render::{Mesh, render_depth};
use condex_sim::{DatasetKind, Engine, GraspEngine, ObjectModel, SimConfig, objects};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct BenchSimArgs {
    /// Objects to run the protocol on (30 trials each), spread over the categories.
    #[arg(long, default_value_t = 20)]
    pub objects: u32,
    #[arg(long, default_value = "letters")]
    pub dataset: DatasetKind,
    /// The engines to measure, side by side (default: every engine this build has).
    #[arg(long, value_delimiter = ',')]
    pub engine: Vec<Engine>,
    /// Where to write the JSON.
    #[arg(long, default_value = "logs/bench-sim.json")]
    pub out: PathBuf,
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

pub fn run(a: &BenchSimArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let config = condex_sim::SimConfig::load(a.config.as_deref())?;
    let engines: Vec<Engine> = if a.engine.is_empty() { Engine::ALL.into_iter().filter(|e| e.built()).collect() } else { a.engine.clone() };
    for e in &engines {
        println!("{e}: {}", e.check()?);
    }
    let categories = match a.dataset {
        DatasetKind::Letters => config.letters.categories.len(),
        DatasetKind::Bottles => condex_sim::bottles::SHAPES.len(),
    };
    let per_category = a.objects.div_ceil(categories as u32).max(1);
    let mut set = objects::generate(a.dataset, false, Some(per_category), 7, &config);
    set.truncate(a.objects.max(1) as usize);
    let objects: Vec<ObjectModel> = set.into_iter().map(|(o, _)| o).collect();
    let mut out = serde_json::Map::new();
    for engine in engines {
        println!("{engine}, {} {} objects:", objects.len(), a.dataset.name());
        let figures = match engine {
            Engine::Rapier => {
                measure(&config, Collector::new(&config, condex_camera::CameraCalibration::sim_default().intrinsics), &objects)?
            }
            #[cfg(feature = "mujoco")]
            Engine::Mujoco => measure(
                &config,
                Collector::with_engine(
                    condex_sim::mujoco::MujocoSimulator::new(&config)?,
                    condex_camera::CameraCalibration::sim_default().intrinsics,
                ),
                &objects,
            )?,
            #[cfg(not(feature = "mujoco"))]
            Engine::Mujoco => unreachable!("Engine::check refuses an engine this build lacks"),
        };
        out.insert(engine.name().into(), serde_json::Value::Object(figures));
    }
    out.insert("dataset".into(), json!(a.dataset.name()));
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&out)? + "\n").map_err(|e| anyhow::anyhow!("writing {}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// The protocol on every object in one engine: its figures, printed and returned.
fn measure<E: GraspEngine>(
    config: &SimConfig,
    mut collector: Collector<E>,
    objects: &[ObjectModel],
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let calibration = condex_camera::CameraCalibration::sim_default();
    let (mut trial_s, mut settle_s, mut render_s, mut sample_s) = (vec![], vec![], vec![], vec![]);
    let (mut steps, mut successes) = (0u64, 0u64);
    let started = Instant::now();
    for object in objects {
        let pose = Collector::placement(object);
        let t = Instant::now();
        let settled = collector.simulator().settle_object(object, &pose)?;
        settle_s.push(t.elapsed().as_secs_f64());
        let mesh = Mesh::of_object(object).transformed(&settled.world_from_object());
        let world_from_camera = condex_camera::CameraCalibration::looking_down(0.6);
        let t = Instant::now();
        let depth = render_depth(&calibration.intrinsics, &world_from_camera, &[&mesh]);
        render_s.push(t.elapsed().as_secs_f64());
        let mut rng = condex_sim::seeds::rng_for(object.seed, &["bench"]);
        let t = Instant::now();
        let candidates =
            condex_grasp::sample_antipodal(&depth, &calibration.intrinsics, &config.sampler, Some(&config.gripper.footprint()), &mut rng);
        sample_s.push(t.elapsed().as_secs_f64());
        for g in candidates.iter().take(config.collection.trials_per_object as usize) {
            let w = g.to_world(&calibration.intrinsics, &world_from_camera);
            let t = Instant::now();
            let out = collector.simulator().trial(&settled, &w);
            trial_s.push(t.elapsed().as_secs_f64());
            steps += out.steps as u64;
            successes += out.success() as u64;
        }
    }
    let wall = started.elapsed().as_secs_f64();
    for v in [&mut trial_s, &mut settle_s, &mut render_s, &mut sample_s] {
        v.sort_by(f64::total_cmp);
    }
    let trials = trial_s.len() as f64;
    let trial_total: f64 = trial_s.iter().sum();
    let figures = [
        ("trial", trials / trial_total, "trials/s per core"),
        ("trial_p50", percentile(&trial_s, 0.5) * 1e3, "ms"),
        ("trial_p99", percentile(&trial_s, 0.99) * 1e3, "ms"),
        ("physics_step", trial_total / steps.max(1) as f64 * 1e6, "us per step"),
        ("settle_p50", percentile(&settle_s, 0.5) * 1e3, "ms per object"),
        ("render_640x480_p50", percentile(&render_s, 0.5) * 1e3, "ms"),
        ("render_640x480_p99", percentile(&render_s, 0.99) * 1e3, "ms"),
        ("sample_p50", percentile(&sample_s, 0.5) * 1e3, "ms per image"),
        ("collection", trials / wall, "trials/s per core (settle, render, sample, trials)"),
        ("positive_rate", successes as f64 / trials.max(1.0), "fraction"),
    ];
    let mut out = serde_json::Map::new();
    for (name, value, unit) in figures {
        println!("  {name}: {value:.3} {unit}");
        out.insert(name.into(), json!({ "value": value, "unit": unit }));
    }
    out.insert("trials".into(), json!(trials));
    out.insert("objects".into(), json!(objects.len()));
    Ok(out)
}
