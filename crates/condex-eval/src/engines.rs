//! `condex eval engines`: the same grasps on the same objects in two physics engines, and
//! whether ConDex's context absorbs the gap between them.
//!
//! 1. **Relabel.** Every trial of a rapier collection runs again in the other engine
//!    (MuJoCo unless `--engine` says): the same object, seed and placement, the same world
//!    grasp (as the dataset stores it). The result is a dataset of the same crops with the
//!    other engine's labels, written shard by shard (an interrupted run resumes), and usable
//!    like any collection (`condex eval --data`, `condex train --data`).
//! 2. **Agreement.** Per-grasp label agreement (and Cohen's kappa), each engine's positive
//!    rate, the correlation of the objects' positive rates, each engine's physics
//!    sensitivity (label flips on the homogeneous twins) and a table of the kinds of
//!    disagreement (which result each engine gave). A control replays the split's trials in
//!    rapier itself, from the stored grasps: the agreement one engine has with itself when
//!    a grasp is rounded to the dataset's f32.
//! 3. **Transfer.** Each checkpoint's error vs context on the split, on the rapier labels and
//!    on the other engine's, with one seed: the same objects, the same context draws and the
//!    same crops, only the labels differ. Paired over objects: each method's engine gap, and
//!    how much of DexNet's gap each context method closes, with standard errors.
//!
//! Writes `engines-<dataset>-<split>.json`, `.md` and `.png` into `--out`.

use crate::error_curve::{EvalSplit, split_of};
use anyhow::{Context, Result, anyhow, bail};
use candle_core::Device;
use condex_dataset::{Dataset, DatasetWriter, ObjectRecord, Sensitivity, ShardData, Split, TrialRow, fnv_hex};
use condex_grasp::WorldGrasp;
use condex_model::train::{ErrorCount, error_counts};
use condex_model::{Method, Model, TrialTable};
use condex_sim::collect::Collector;
use condex_sim::objects::ObjectSet;
use condex_sim::{Engine, GraspEngine, SimConfig, TrialOutcome, TrialResult};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rayon::prelude::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct EnginesEvalArgs {
    /// A rapier collection (`condex collect`).
    #[arg(long)]
    pub data: PathBuf,
    /// The object set it was collected on (default: the one its run.json names).
    #[arg(long)]
    pub objects: Option<PathBuf>,
    /// The engine to relabel in.
    #[arg(long, default_value_t = Engine::Mujoco)]
    pub engine: Engine,
    /// Where the relabeled dataset goes (default: `<data>-<engine>`); an existing one is
    /// resumed, or used as it is when complete.
    #[arg(long)]
    pub relabeled: Option<PathBuf>,
    /// The objects the agreement control and the transfer are measured on.
    #[arg(long, value_enum, default_value_t = EvalSplit::Cc)]
    pub split: EvalSplit,
    /// Where the JSON, Markdown and plot go.
    #[arg(long)]
    pub out: PathBuf,
    /// Checkpoints to compare (default: the shipped ones for the dataset).
    #[arg(long, num_args = 1..)]
    pub checkpoint: Vec<PathBuf>,
    #[arg(long, default_value_t = 5)]
    pub draws: usize,
    #[arg(long, default_value_t = 20)]
    pub max_context: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Simulation config the collection was made with (default: the embedded one).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The world grasp a dataset row stores.
pub fn row_grasp(row: &TrialRow) -> WorldGrasp {
    let g = row.grasp;
    let yaw = g[7] as f64;
    WorldGrasp {
        center_in_world: nalgebra::Point3::new(g[4] as f64, g[5] as f64, g[6] as f64),
        axis_in_world: nalgebra::Unit::new_normalize(nalgebra::Vector3::new(yaw.cos(), yaw.sin(), 0.0)),
        width_m: g[3] as f64,
    }
}

/// The rows of one object's trials, from its shard.
fn object_rows(shard: &ShardData, index: u32) -> Vec<&TrialRow> {
    shard.rows.iter().filter(|r| r.object == index).collect()
}

/// One object's stored grasps run again in `collector`'s engine, and, where the record has
/// a sensitivity figure, on the homogeneous twin too.
fn replay<E: GraspEngine>(
    collector: &mut Collector<E>,
    set: &ObjectSet,
    seed: u64,
    record: &ObjectRecord,
    rows: &[&TrialRow],
) -> Result<(Vec<TrialOutcome>, Option<Vec<TrialOutcome>>)> {
    let (object, _) = set.objects.get(record.index as usize).ok_or_else(|| anyhow!("the object set has no object {}", record.index))?;
    if object.name != record.name {
        bail!("object {} is `{}` in the object set, `{}` in the dataset", record.index, object.name, record.name);
    }
    let object = Collector::seeded(object, seed);
    let placement = Collector::placement(&object);
    let grasps: Vec<WorldGrasp> = rows.iter().map(|r| row_grasp(r)).collect();
    let outcomes = collector.rerun(&object, &placement, &grasps)?;
    let twin = match record.sensitivity {
        Some(_) => Some(collector.rerun(&object.homogenized(), &placement, &grasps)?),
        None => None,
    };
    Ok((outcomes, twin))
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!("{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} objects eta {{eta}}"))
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

/// Relabels `source` in `collector`'s engine into `out` (resuming what is there).
fn relabel<E: GraspEngine>(
    source: &Dataset,
    set: &ObjectSet,
    config: &SimConfig,
    engine: Engine,
    out: &Path,
    make: impl Fn() -> Result<Collector<E>, condex_sim::SimError> + Sync + Send,
) -> Result<Dataset> {
    let mut run = source.manifest.run.clone();
    run.engine = engine.name().into();
    run.sim_config_hash = fnv_hex(config.run_toml(engine).as_bytes());
    let writer = DatasetWriter::open(out, run)?;
    let missing = writer.missing_shards();
    if !missing.is_empty() {
        let todo: u64 = missing.iter().map(|&k| writer.shard_objects(k).len() as u64).sum();
        let bar = progress(todo, &format!("relabel in {engine}"));
        let started = Instant::now();
        let trials = std::sync::atomic::AtomicU64::new(0);
        missing.par_iter().try_for_each_init(make, |collector, &k| -> Result<()> {
            let collector = collector.as_mut().map_err(|e| anyhow!("starting a worker's physics engine: {e}"))?;
            let shard = source.shard(k as usize)?;
            let mut data = ShardData::default();
            for record in &shard.objects {
                let rows = object_rows(&shard, record.index);
                let (outcomes, twin) = replay(collector, set, source.manifest.run.seed, record, &rows)
                    .with_context(|| format!("object {} ({})", record.index, record.name))?;
                let mut record = record.clone();
                record.positives = outcomes.iter().filter(|o| o.success()).count() as u32;
                record.sensitivity = twin.map(|twin| Sensitivity {
                    trials: twin.len() as u32,
                    flips: twin.iter().zip(&outcomes).filter(|(h, o)| h.success() != o.success()).count() as u32,
                    homogeneous_positives: twin.iter().filter(|h| h.success()).count() as u32,
                });
                data.objects.push(record);
                for (row, outcome) in rows.into_iter().zip(&outcomes) {
                    data.rows.push(TrialRow { label: outcome.success() as u8, result: outcome.result.code(), ..row.clone() });
                }
                trials.fetch_add(outcomes.len() as u64, std::sync::atomic::Ordering::Relaxed);
                bar.inc(1);
                if bar.is_hidden() && bar.position().is_multiple_of(100) {
                    tracing::info!("relabel in {engine}: {} of {todo} objects", bar.position());
                }
            }
            writer.write(k, &data)?;
            Ok(())
        })?;
        bar.finish_and_clear();
        let n = trials.load(std::sync::atomic::Ordering::Relaxed);
        let s = started.elapsed().as_secs_f64();
        println!("relabeled {n} trials in {engine} in {s:.1} s ({:.0} trials/s on {} threads)", n as f64 / s, rayon::current_num_threads());
    }
    writer.finish()?;
    Ok(Dataset::open(out)?)
}

/// One object's (label, result code) of each trial, in order.
type Labels = Vec<(u8, u8)>;

/// The agreement of two labelings of the same trials.
#[derive(Debug, Default)]
struct Agreement {
    trials: usize,
    agree: usize,
    positives: [usize; 2],
    /// (result in the first, result in the second) of every trial whose labels differ.
    kinds: BTreeMap<(u8, u8), usize>,
    /// Each object's positive rate in both.
    object_rates: Vec<(f64, f64)>,
}

impl Agreement {
    fn add_object(&mut self, a: &[(u8, u8)], b: &[(u8, u8)]) {
        for (&(la, ra), &(lb, rb)) in a.iter().zip(b) {
            self.trials += 1;
            self.agree += (la == lb) as usize;
            self.positives[0] += la as usize;
            self.positives[1] += lb as usize;
            if la != lb {
                *self.kinds.entry((ra, rb)).or_default() += 1;
            }
        }
        let rate = |v: &[(u8, u8)]| v.iter().filter(|(l, _)| *l == 1).count() as f64 / v.len().max(1) as f64;
        self.object_rates.push((rate(a), rate(b)));
    }

    fn rate(&self) -> f64 {
        self.agree as f64 / self.trials.max(1) as f64
    }

    fn positive_rate(&self, k: usize) -> f64 {
        self.positives[k] as f64 / self.trials.max(1) as f64
    }

    /// Cohen's kappa: agreement beyond what the two positive rates give by chance.
    fn kappa(&self) -> f64 {
        let (p, q) = (self.positive_rate(0), self.positive_rate(1));
        let chance = p * q + (1.0 - p) * (1.0 - q);
        (self.rate() - chance) / (1.0 - chance)
    }

    /// Pearson's correlation of the objects' positive rates.
    fn object_correlation(&self) -> f64 {
        let n = self.object_rates.len() as f64;
        let (ma, mb) = self.object_rates.iter().fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in &self.object_rates {
            sab += (x - ma) * (y - mb);
            saa += (x - ma) * (x - ma);
            sbb += (y - mb) * (y - mb);
        }
        sab / (saa * sbb).sqrt()
    }

    fn to_json(&self, names: [&str; 2]) -> serde_json::Value {
        let kinds: Vec<_> =
            self.kinds.iter().map(|(&(a, b), &n)| json!({ names[0]: result_name(a), names[1]: result_name(b), "trials": n })).collect();
        json!({
            "trials": self.trials,
            "objects": self.object_rates.len(),
            "label_agreement": self.rate(),
            "kappa": self.kappa(),
            "positive_rate": { names[0]: self.positive_rate(0), names[1]: self.positive_rate(1) },
            "object_positive_rate_correlation": self.object_correlation(),
            "disagreements": kinds,
        })
    }
}

fn result_name(code: u8) -> &'static str {
    match TrialResult::from_code(code) {
        Some(TrialResult::Success) => "success",
        Some(TrialResult::ApproachCollision) => "approach collision",
        Some(TrialResult::Missed) => "missed",
        Some(TrialResult::Dropped) => "dropped (slipped out)",
        Some(TrialResult::Tilted) => "tilted (rotated in the hand)",
        None => "unknown",
    }
}

/// Every object's (label, result) pairs of a dataset, by object index.
fn labels_by_object(dataset: &Dataset) -> Result<BTreeMap<u32, Labels>> {
    let mut out: BTreeMap<u32, Labels> = BTreeMap::new();
    for row in dataset.rows()? {
        out.entry(row.object).or_default().push((row.label, row.result));
    }
    Ok(out)
}

/// The flip rate on the homogeneous twins over the objects with the figure.
fn sensitivity(dataset: &Dataset, split: Option<Split>) -> (usize, f64) {
    let (mut trials, mut flips) = (0, 0);
    for o in dataset.manifest.objects.iter().filter(|o| split.is_none_or(|s| o.split == s)) {
        if let Some(s) = o.sensitivity {
            trials += s.trials as usize;
            flips += s.flips as usize;
        }
    }
    (trials, flips as f64 / trials.max(1) as f64)
}

/// Mean and standard error of `values` (NaN-free).
fn mean_se(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, (var / n).sqrt())
}

struct MethodCurves {
    name: String,
    method: Method,
    /// Per object and count, on the rapier labels and on the other engine's.
    rapier: Vec<Vec<ErrorCount>>,
    other: Vec<Vec<ErrorCount>>,
}

fn pooled(counts: &[Vec<ErrorCount>], ki: usize) -> f64 {
    let (e, t) = counts.iter().fold((0, 0), |(e, t), c| (e + c[ki].errors, t + c[ki].targets));
    e as f64 / t.max(1) as f64
}

pub fn run(a: &EnginesEvalArgs) -> Result<()> {
    if a.engine == Engine::Rapier {
        tracing::warn!("--engine rapier relabels a rapier collection in rapier: a control, not a comparison");
    }
    let version = a.engine.check()?;
    let source = Dataset::open(&a.data)?;
    let run = source.manifest.run.clone();
    if run.engine != Engine::Rapier.name() {
        bail!("{} was labeled in {}: pass a rapier collection", a.data.display(), run.engine);
    }
    let objects_dir = a.objects.clone().unwrap_or_else(|| PathBuf::from(&run.objects_dir));
    let set = ObjectSet::load(&objects_dir).with_context(|| format!("the object set of {} (--objects)", a.data.display()))?;
    if fnv_hex(&set.manifest_bytes) != run.objects_manifest_hash {
        bail!(
            "{} was collected on another object set than {}: pass the --objects it was collected on",
            a.data.display(),
            objects_dir.display()
        );
    }
    let mut config = SimConfig::load(a.config.as_deref())?;
    config.collection.trials_per_object = run.trials_per_object;
    if fnv_hex(config.run_toml(Engine::Rapier).as_bytes()) != run.sim_config_hash {
        bail!(
            "{} was collected with another simulation config (hash {} against {} here): pass the --config it was collected with",
            a.data.display(),
            run.sim_config_hash,
            fnv_hex(config.run_toml(Engine::Rapier).as_bytes())
        );
    }
    let relabeled_dir = a.relabeled.clone().unwrap_or_else(|| {
        let mut p = a.data.clone().into_os_string();
        p.push(format!("-{}", a.engine));
        PathBuf::from(p)
    });
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build().context("starting the worker threads")?;
    let intrinsics = condex_camera::CameraCalibration::sim_default().intrinsics;
    println!("relabeling {} in {version} into {}", a.data.display(), relabeled_dir.display());
    let relabeled = pool.install(|| match a.engine {
        Engine::Rapier => relabel(&source, &set, &config, a.engine, &relabeled_dir, || Ok(Collector::new(&config, intrinsics))),
        #[cfg(feature = "mujoco")]
        Engine::Mujoco => relabel(&source, &set, &config, a.engine, &relabeled_dir, || {
            Ok(Collector::with_engine(condex_sim::mujoco::MujocoSimulator::new(&config)?, intrinsics))
        }),
        #[cfg(not(feature = "mujoco"))]
        Engine::Mujoco => unreachable!("Engine::check refuses an engine this build lacks"),
    })?;
    // The two labelings must be of the same trials, object for object.
    let device = Device::Cpu;
    let tables = [TrialTable::load(&source, &device)?, TrialTable::load(&relabeled, &device)?];
    let same = |x: &condex_model::ObjectSpan, y: &condex_model::ObjectSpan| (x.index, x.start, x.len) == (y.index, y.start, y.len);
    if tables[0].objects.len() != tables[1].objects.len() || !tables[0].objects.iter().zip(&tables[1].objects).all(|(x, y)| same(x, y)) {
        bail!("{} does not hold the same trials as {}: relabel it again (remove it)", relabeled_dir.display(), a.data.display());
    }
    let split = split_of(a.split);
    // The second labeling's name in the report: the engine's, or, for the control of
    // rapier against itself, another one.
    let other_name = if a.engine == Engine::Rapier { "rapier-replayed" } else { a.engine.name() };
    let names = [Engine::Rapier.name(), other_name];

    // 2. Agreement, over every object and over the split; the control on the split.
    let (ours, theirs) = (labels_by_object(&source)?, labels_by_object(&relabeled)?);
    let mut all = Agreement::default();
    let mut in_split = Agreement::default();
    // An object the sampler found no grasp on has no trials in either.
    for record in source.manifest.objects.iter().filter(|o| o.trials > 0) {
        let (Some(x), Some(y)) = (ours.get(&record.index), theirs.get(&record.index)) else {
            bail!("object {} has trials in one dataset only", record.index);
        };
        all.add_object(x, y);
        if record.split == split {
            in_split.add_object(x, y);
        }
    }
    let split_records: Vec<&ObjectRecord> = source.manifest.objects.iter().filter(|o| o.split == split && o.trials > 0).collect();
    let bar = progress(split_records.len() as u64, "rapier control");
    let mut shards: Vec<u32> = split_records.iter().map(|r| r.index / run.objects_per_shard).collect();
    shards.dedup();
    let control: Vec<Vec<(Labels, Labels)>> = pool.install(|| {
        shards
            .par_iter()
            .map_init(
                || Collector::new(&config, intrinsics),
                |collector, &k| -> Result<_> {
                    let shard = source.shard(k as usize)?;
                    let mut out = Vec::new();
                    for record in shard.objects.iter().filter(|o| o.split == split && o.trials > 0) {
                        let rows = object_rows(&shard, record.index);
                        let quiet = ObjectRecord { sensitivity: None, ..record.clone() };
                        let (outcomes, _) = replay(collector, &set, run.seed, &quiet, &rows)?;
                        bar.inc(1);
                        out.push((
                            rows.iter().map(|r| (r.label, r.result)).collect(),
                            outcomes.iter().map(|o| (o.success() as u8, o.result.code())).collect(),
                        ));
                    }
                    Ok(out)
                },
            )
            .collect::<Result<_>>()
    })?;
    bar.finish_and_clear();
    let mut self_agreement = Agreement::default();
    for (x, y) in control.iter().flatten() {
        self_agreement.add_object(x, y);
    }
    let sens = [sensitivity(&source, Some(split)), sensitivity(&relabeled, Some(split))];
    let sens_all = [sensitivity(&source, None), sensitivity(&relabeled, None)];
    println!(
        "{} {}: labels agree on {:.3} of {} trials (kappa {:.3}; rapier with itself from the stored grasps: {:.3}); positive rate {} {:.3}, {} {:.3}; objects' positive rates correlate at r = {:.3}",
        run.dataset,
        split.name(),
        in_split.rate(),
        in_split.trials,
        in_split.kappa(),
        self_agreement.rate(),
        names[0],
        in_split.positive_rate(0),
        names[1],
        in_split.positive_rate(1),
        in_split.object_correlation()
    );

    // 3. Transfer.
    let spans: Vec<_> = tables[0].objects.iter().filter(|o| o.split == split && o.len > a.max_context).collect();
    if spans.is_empty() {
        bail!("{} has no {} objects with more than {} trials", a.data.display(), split.name(), a.max_context);
    }
    let ks: Vec<usize> = (0..=a.max_context).collect();
    let checkpoints = if a.checkpoint.is_empty() { crate::grasp::shipped(&run.dataset) } else { a.checkpoint.clone() };
    if checkpoints.is_empty() {
        bail!("no checkpoints: none given with --checkpoint and none shipped as models/{}-*.safetensors", run.dataset);
    }
    let mut methods = Vec::new();
    for path in &checkpoints {
        let (model, _) = Model::load(path, &device).with_context(|| format!("loading checkpoint {}", path.display()))?;
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_string();
        let mut curves = Vec::new();
        for (table, labels) in tables.iter().zip(names) {
            let bar = progress(spans.len() as u64, &format!("{name} on {labels} labels"));
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
            let counts = error_counts(&model.net, table, &spans, &ks, a.draws, &mut rng, &mut |n| bar.set_position(n as u64))?;
            bar.finish_and_clear();
            curves.push(counts.into_iter().map(|c| c.expect("every span has more trials than the largest count")).collect::<Vec<_>>());
        }
        let other = curves.pop().expect("two curves");
        let rapier = curves.pop().expect("two curves");
        methods.push(MethodCurves { name, method: model.net.method, rapier, other });
    }
    let report = transfer_report(&methods, &ks, names);

    let out_json = json!({
        "dataset": a.data.display().to_string(),
        "relabeled": relabeled_dir.display().to_string(),
        "engines": { names[0]: Engine::Rapier.check()?, names[1]: version },
        "split": split.name(),
        "seed": a.seed,
        "draws_per_object_and_count": a.draws,
        "agreement_all_objects": all.to_json(names),
        "agreement_split": in_split.to_json(names),
        "rapier_with_itself_from_stored_grasps": self_agreement.to_json(["recorded", "replayed"]),
        "sensitivity_split": { names[0]: { "trials": sens[0].0, "flip_rate": sens[0].1 }, names[1]: { "trials": sens[1].0, "flip_rate": sens[1].1 } },
        "sensitivity_all_objects": { names[0]: { "trials": sens_all[0].0, "flip_rate": sens_all[0].1 }, names[1]: { "trials": sens_all[1].0, "flip_rate": sens_all[1].1 } },
        "transfer": report,
    });
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let stem = format!("engines-{}-{}", run.dataset, split.name());
    let json_path = a.out.join(format!("{stem}.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&out_json)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    let md_path = a.out.join(format!("{stem}.md"));
    std::fs::write(&md_path, markdown(&out_json, &run.dataset, split, names)).with_context(|| format!("writing {}", md_path.display()))?;
    let png_path = a.out.join(format!("{stem}.png"));
    let mut plotted = Vec::new();
    for m in &methods {
        for (counts, labels) in [(&m.rapier, names[0]), (&m.other, names[1])] {
            plotted.push((
                format!("{} on {labels} labels", m.name),
                m.method == Method::Dexnet,
                (0..ks.len()).map(|ki| pooled(counts, ki)).collect(),
            ));
        }
    }
    crate::plot::error_vs_context(
        &format!(
            "error vs context, {} {}: {} labels and {} labels ({} objects)",
            run.dataset,
            split.name().to_uppercase(),
            names[0],
            names[1],
            spans.len()
        ),
        &plotted,
        &png_path,
    )?;
    println!("wrote {}, {} and {}", json_path.display(), md_path.display(), png_path.display());
    Ok(())
}

/// Each method's curves on both labelings and the paired figures against the DexNet named
/// `dexnet` (or the first DexNet).
fn transfer_report(methods: &[MethodCurves], ks: &[usize], names: [&str; 2]) -> serde_json::Value {
    let dexnet = methods.iter().find(|m| m.name.ends_with("-dexnet")).or_else(|| methods.iter().find(|m| m.method == Method::Dexnet));
    let shown: Vec<usize> = [0usize, 1, 2, 5, 10, 15, 20].into_iter().filter(|k| ks.contains(k)).collect();
    let per_object = |counts: &[Vec<ErrorCount>], ki: usize| counts.iter().map(|c| c[ki].rate()).collect::<Vec<f64>>();
    let mut out = Vec::new();
    for m in methods {
        let mut at = Vec::new();
        for &k in &shown {
            let ki = ks.iter().position(|&x| x == k).expect("shown counts are counts");
            let (r, o) = (per_object(&m.rapier, ki), per_object(&m.other, ki));
            let gap: Vec<f64> = o.iter().zip(&r).map(|(o, r)| o - r).collect();
            let (gap_mean, gap_se) = mean_se(&gap);
            let mut entry = json!({
                "context": k,
                names[0]: pooled(&m.rapier, ki),
                names[1]: pooled(&m.other, ki),
                "gap": gap_mean,
                "gap_se": gap_se,
            });
            if let Some(d) = dexnet.filter(|d| d.name != m.name) {
                let (dr, dox) = (per_object(&d.rapier, ki), per_object(&d.other, ki));
                let closed: Vec<f64> = (0..gap.len()).map(|i| (dox[i] - dr[i]) - gap[i]).collect();
                let vs: Vec<f64> = (0..gap.len()).map(|i| o[i] - dox[i]).collect();
                let (c, c_se) = mean_se(&closed);
                let (v, v_se) = mean_se(&vs);
                entry["gap_closed_vs_dexnet"] = json!(c);
                entry["gap_closed_vs_dexnet_se"] = json!(c_se);
                entry[format!("minus_dexnet_on_{}", names[1])] = json!(v);
                entry[format!("minus_dexnet_on_{}_se", names[1])] = json!(v_se);
            }
            at.push(entry);
        }
        out.push(json!({ "name": m.name, "method": m.method.name(), "objects": m.rapier.len(), "at": at }));
    }
    json!({
        "dexnet": dexnet.map(|d| d.name.clone()),
        "note": "the engine columns are pooled over every target trial; gap, closed and minus_dexnet are means over objects of per-object differences, with paired standard errors",
        "methods": out,
    })
}

fn markdown(report: &serde_json::Value, dataset: &str, split: Split, names: [&str; 2]) -> String {
    let f = |v: &serde_json::Value| v.as_f64().map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
    let ag = &report["agreement_split"];
    let all = &report["agreement_all_objects"];
    let ctl = &report["rapier_with_itself_from_stored_grasps"];
    let sens = &report["sensitivity_split"];
    let sens_all = &report["sensitivity_all_objects"];
    let mut md = format!(
        "Agreement of {a} and {b} on the same grasps, {dataset} (`condex eval engines`, {} vs {}):\n\n\
         | figure | {s} objects | all objects |\n| --- | --- | --- |\n\
         | trials | {} | {} |\n| per-grasp label agreement | {} | {} |\n| Cohen's kappa | {} | {} |\n\
         | {a} positive rate | {} | {} |\n| {b} positive rate | {} | {} |\n\
         | correlation of the objects' positive rates | {} | {} |\n\
         | {a} flips on the homogeneous twins | {} | {} |\n| {b} flips on the homogeneous twins | {} | {} |\n\
         | {a} with itself (the stored grasps replayed) | {} | |\n\n",
        report["engines"][names[0]].as_str().unwrap_or(""),
        report["engines"][names[1]].as_str().unwrap_or(""),
        ag["trials"],
        all["trials"],
        f(&ag["label_agreement"]),
        f(&all["label_agreement"]),
        f(&ag["kappa"]),
        f(&all["kappa"]),
        f(&ag["positive_rate"][names[0]]),
        f(&all["positive_rate"][names[0]]),
        f(&ag["positive_rate"][names[1]]),
        f(&all["positive_rate"][names[1]]),
        f(&ag["object_positive_rate_correlation"]),
        f(&all["object_positive_rate_correlation"]),
        f(&sens[names[0]]["flip_rate"]),
        f(&sens_all[names[0]]["flip_rate"]),
        f(&sens[names[1]]["flip_rate"]),
        f(&sens_all[names[1]]["flip_rate"]),
        f(&ctl["label_agreement"]),
        a = names[0],
        b = names[1],
        s = split.name().to_uppercase(),
    );
    md.push_str(&format!(
        "Kinds of disagreement, all objects (trials whose labels differ):\n\n| {} | {} | trials |\n| --- | --- | --- |\n",
        names[0], names[1]
    ));
    if let Some(kinds) = all["disagreements"].as_array() {
        let mut kinds = kinds.clone();
        kinds.sort_by_key(|k| std::cmp::Reverse(k["trials"].as_u64().unwrap_or(0)));
        for k in kinds {
            md.push_str(&format!(
                "| {} | {} | {} |\n",
                k[names[0]].as_str().unwrap_or(""),
                k[names[1]].as_str().unwrap_or(""),
                k["trials"]
            ));
        }
    }
    let t = &report["transfer"];
    md.push_str(&format!(
        "\nError rate vs context trials on {} objects, {a} labels / {b} labels, and the {b} gap ({b} minus {a}, mean over objects \u{b1} paired standard error); \
         `closed` is how much smaller the method's gap is than {}'s:\n\n| method | context | {a} | {b} | gap | closed vs DexNet |\n| --- | --- | --- | --- | --- | --- |\n",
        split.name().to_uppercase(),
        t["dexnet"].as_str().unwrap_or("DexNet"),
        a = names[0],
        b = names[1],
    ));
    for m in t["methods"].as_array().into_iter().flatten() {
        for e in m["at"].as_array().into_iter().flatten() {
            let closed = match (e["gap_closed_vs_dexnet"].as_f64(), e["gap_closed_vs_dexnet_se"].as_f64()) {
                (Some(c), Some(se)) => format!("{c:+.3} \u{b1} {se:.3}"),
                _ => "-".into(),
            };
            md.push_str(&format!(
                "| {} | {} | {} | {} | {:+.3} \u{b1} {:.3} | {closed} |\n",
                m["name"].as_str().unwrap_or(""),
                e["context"],
                f(&e[names[0]]),
                f(&e[names[1]]),
                e["gap"].as_f64().unwrap_or(f64::NAN),
                e["gap_se"].as_f64().unwrap_or(f64::NAN),
            ));
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agreement_counts_kinds_kappa_and_correlation() {
        let mut a = Agreement::default();
        // Object 1: 3 of 4 agree; the fourth: success in one, dropped in the other.
        a.add_object(&[(1, 0), (0, 3), (1, 0), (1, 0)], &[(1, 0), (0, 3), (1, 0), (0, 3)]);
        a.add_object(&[(0, 1), (0, 1)], &[(0, 1), (0, 1)]);
        a.add_object(&[(1, 0), (1, 0)], &[(1, 0), (1, 0)]);
        assert_eq!((a.trials, a.agree), (8, 7));
        assert_eq!(a.kinds.get(&(0, 3)), Some(&1));
        assert_eq!(a.positives, [5, 4]);
        let (p, q) = (5.0 / 8.0, 4.0 / 8.0);
        let chance = p * q + (1.0 - p) * (1.0 - q);
        assert!((a.kappa() - (7.0 / 8.0 - chance) / (1.0 - chance)).abs() < 1e-12);
        assert!(a.object_correlation() > 0.9);
    }

    #[test]
    fn a_rows_grasp_is_its_stored_world_grasp() {
        let row = TrialRow {
            crop: vec![],
            depth_m: 0.6,
            label: 1,
            object: 0,
            result: 0,
            grasp: [320.0, 240.0, 0.3, 0.04, 0.01, -0.02, 0.015, 0.5],
        };
        let g = row_grasp(&row);
        assert!((g.center_in_world.x - 0.01).abs() < 1e-7 && (g.center_in_world.z - 0.015).abs() < 1e-7);
        assert!((g.axis_in_world.y.atan2(g.axis_in_world.x) - 0.5).abs() < 1e-6);
        assert!((g.width_m - 0.04).abs() < 1e-7);
    }

    #[test]
    fn mean_and_standard_error() {
        let (m, se) = mean_se(&[1.0, 2.0, 3.0, 4.0]);
        assert!((m - 2.5).abs() < 1e-12);
        assert!((se - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-12);
    }
}
