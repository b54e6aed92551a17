//! `condex collect`: the paper's 30 random grasps per object, in parallel across cores,
//! written as shards of fixed object ranges so an interrupted run resumes exactly where it
//! stopped (finished shards are kept, unfinished ones redone, nothing duplicated). The trials
//! run on rapier or, in a build with the `mujoco` feature, on MuJoCo (`--engine`).

use anyhow::{Context, Result, bail};
use condex_dataset::{DatasetWriter, ObjectRecord, RUN_FORMAT, RunInfo, Sensitivity, ShardData, TrialRow, fnv_hex};
use condex_sim::collect::Collector;
use condex_sim::objects::ObjectSet;
use condex_sim::{Engine, GraspEngine};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Clone)]
pub struct CollectArgs {
    /// Object set from `condex objects generate`.
    #[arg(long)]
    pub objects: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 30)]
    pub trials_per_object: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Every Nth object also runs its grasps on its homogeneous twin (the physics
    /// sensitivity figure); 0 turns it off.
    #[arg(long, default_value_t = 10)]
    pub sensitivity_every: u32,
    /// Simulation config (default: the embedded config/sim.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Camera calibration TOML (default: the embedded simulation camera).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// The physics engine of the trials: rapier, or mujoco (a build with `--features mujoco`).
    #[arg(long, default_value_t = Engine::Rapier)]
    pub engine: Engine,
}

const OBJECTS_PER_SHARD: u32 = 16;

pub fn run(a: &CollectArgs) -> Result<()> {
    let mut config = condex_sim::SimConfig::load(a.config.as_deref())?;
    if a.trials_per_object == 0 {
        bail!("--trials-per-object must be at least 1");
    }
    config.collection.trials_per_object = a.trials_per_object;
    let calibration = match a.calibration.as_deref() {
        None => condex_camera::CameraCalibration::sim_default(),
        Some(p) => condex_camera::CameraCalibration::load(p).context("loading the camera calibration")?,
    };
    let version = a.engine.check()?;
    let set = ObjectSet::load(&a.objects)?;
    check_object_files(a.engine, &set)?;
    let config_text = config.run_toml(a.engine);
    let run_info = RunInfo {
        format: RUN_FORMAT.into(),
        dataset: set.manifest.dataset.name().into(),
        homogeneous: set.manifest.homogeneous,
        objects_dir: a.objects.display().to_string(),
        objects_manifest_hash: fnv_hex(&set.manifest_bytes),
        seed: a.seed,
        trials_per_object: a.trials_per_object,
        objects_per_shard: OBJECTS_PER_SHARD,
        sim_config_hash: fnv_hex(config_text.as_bytes()),
        object_count: set.objects.len() as u32,
        sensitivity_every: a.sensitivity_every,
        engine: a.engine.name().into(),
    };
    let writer = DatasetWriter::open(&a.out, run_info)?;
    let missing = writer.missing_shards();
    for &k in &missing {
        if let Some(why) = writer.damaged(k) {
            tracing::warn!("{why}: collecting that shard again");
        }
    }
    let todo_objects: u64 = missing.iter().map(|&k| writer.shard_objects(k).len() as u64).sum();
    if missing.len() < writer.shard_count() as usize {
        tracing::info!(
            "resuming {}: {} of {} shards already done, {} objects to go",
            a.out.display(),
            writer.shard_count() as usize - missing.len(),
            writer.shard_count(),
            todo_objects
        );
    }
    tracing::info!("collecting on {version}");
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .thread_name(|i| format!("collect-{i}"))
        .build()
        .context("starting the worker threads")?;
    let bar = ProgressBar::new(todo_objects);
    bar.set_style(
        ProgressStyle::with_template("{spinner} collect [{bar:40}] {pos}/{len} objects {msg} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let started = Instant::now();
    let trials_done = std::sync::atomic::AtomicU64::new(0);
    let work = Work { a, set: &set, writer: &writer, bar: &bar, started, trials_done: &trials_done, todo_objects };
    let result: Result<()> = pool.install(|| match a.engine {
        Engine::Rapier => work.shards(&missing, || Ok(Collector::new(&config, calibration.intrinsics))),
        #[cfg(feature = "mujoco")]
        Engine::Mujoco => {
            work.shards(&missing, || Ok(Collector::with_engine(condex_sim::mujoco::MujocoSimulator::new(&config)?, calibration.intrinsics)))
        }
        #[cfg(not(feature = "mujoco"))]
        Engine::Mujoco => unreachable!("Engine::check refuses an engine this build lacks"),
    });
    bar.finish_and_clear();
    result?;
    let manifest = writer.finish()?;
    let seconds = started.elapsed().as_secs_f64();
    let positives: u64 = manifest.objects.iter().map(|o| o.positives as u64).sum();
    let new_trials = trials_done.load(std::sync::atomic::Ordering::Relaxed);
    println!(
        "collected {} trials on {} objects into {} ({} new trials in {:.1} s, {:.0} trials/s on {} threads, {}); positive rate {:.3}",
        manifest.total_rows,
        manifest.objects.len(),
        a.out.display(),
        new_trials,
        seconds,
        new_trials as f64 / seconds.max(1e-9),
        jobs,
        a.engine,
        positives as f64 / manifest.total_rows.max(1) as f64
    );
    Ok(())
}

/// MuJoCo compiles each object's own file (the Bottles' MJCF, the Letters' URDF) before any
/// trial: a file it refuses stops the run with its error, element and line.
#[cfg(feature = "mujoco")]
fn check_object_files(engine: Engine, set: &ObjectSet) -> Result<()> {
    if engine == Engine::Mujoco {
        for e in &set.manifest.objects {
            condex_sim::mujoco::check_object_file(&set.dir.join(&e.file))?;
        }
    }
    Ok(())
}

/// A build without MuJoCo has no MuJoCo runs (`Engine::check` refused them).
#[cfg(not(feature = "mujoco"))]
fn check_object_files(_: Engine, _: &ObjectSet) -> Result<()> {
    Ok(())
}

/// One collection's shared state, for the worker threads.
struct Work<'a> {
    a: &'a CollectArgs,
    set: &'a ObjectSet,
    writer: &'a DatasetWriter,
    bar: &'a ProgressBar,
    started: Instant,
    trials_done: &'a std::sync::atomic::AtomicU64,
    todo_objects: u64,
}

impl Work<'_> {
    /// Collects the `missing` shards, each worker with a collector from `make`.
    fn shards<E: GraspEngine>(
        &self,
        missing: &[u32],
        make: impl Fn() -> Result<Collector<E>, condex_sim::SimError> + Sync + Send,
    ) -> Result<()>
    where
        E::Settled: Send,
    {
        missing.par_iter().try_for_each_init(make, |collector, &k| -> Result<()> {
            let collector = collector.as_mut().map_err(|e| anyhow::anyhow!("starting a worker's physics engine: {e}"))?;
            self.shard(collector, k)
        })
    }

    fn shard<E: GraspEngine>(&self, collector: &mut Collector<E>, k: u32) -> Result<()> {
        let (writer, bar, sensitivity_every, seed) = (self.writer, self.bar, self.a.sensitivity_every, self.a.seed);
        let mut shard = ShardData::default();
        for index in writer.shard_objects(k) {
            let (object, split) = &self.set.objects[index as usize];
            let object = Collector::seeded(object, seed);
            let trials = collector.collect(&object).with_context(|| format!("object {index} ({})", object.name))?;
            let sensitivity = if sensitivity_every > 0 && index % sensitivity_every == 0 {
                let twin = collector.rerun_homogeneous(&object, &trials)?;
                Some(Sensitivity {
                    trials: twin.len() as u32,
                    flips: twin.iter().zip(&trials.trials).filter(|(h, t)| h.success() != t.outcome.success()).count() as u32,
                    homogeneous_positives: twin.iter().filter(|h| h.success()).count() as u32,
                })
            } else {
                None
            };
            let positives = trials.trials.iter().filter(|t| t.outcome.success()).count() as u32;
            shard.objects.push(ObjectRecord {
                index,
                name: object.name.clone(),
                category: object.category.clone(),
                split: *split,
                candidates: trials.candidates as u32,
                trials: trials.trials.len() as u32,
                positives,
                camera_height_m: trials.camera_height_m,
                sensitivity,
            });
            for t in &trials.trials {
                let g = &t.grasp_in_world;
                shard.rows.push(TrialRow {
                    crop: t.crop.to_vec(),
                    depth_m: t.grasp.depth_m as f32,
                    label: t.outcome.success() as u8,
                    object: index,
                    result: t.outcome.result.code(),
                    grasp: [
                        t.grasp.center_px[0] as f32,
                        t.grasp.center_px[1] as f32,
                        t.grasp.angle_rad as f32,
                        t.grasp.width_m as f32,
                        g.center_in_world.x as f32,
                        g.center_in_world.y as f32,
                        g.center_in_world.z as f32,
                        g.axis_in_world.y.atan2(g.axis_in_world.x) as f32,
                    ],
                });
            }
            let done =
                self.trials_done.fetch_add(trials.trials.len() as u64, std::sync::atomic::Ordering::Relaxed) + trials.trials.len() as u64;
            bar.inc(1);
            let rate = done as f64 / self.started.elapsed().as_secs_f64();
            bar.set_message(format!("{rate:.0} trials/s"));
            // Without a terminal the bar is hidden: log every tenth of the way.
            let (objects_done, todo) = (bar.position(), self.todo_objects.max(1));
            if bar.is_hidden() && (objects_done * 10 / todo) != ((objects_done - 1) * 10 / todo) {
                tracing::info!("collect: {objects_done}/{} objects, {rate:.0} trials/s", self.todo_objects);
            }
        }
        writer.write(k, &shard)?;
        Ok(())
    }
}
