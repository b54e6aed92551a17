//! `condex eval ceiling`: what the outcome of a grasp depends on that no network is shown,
//! trial by trial, beside what each network predicted. For every object of a split it draws
//! `--context` of its trials as context (one seeded draw) and writes a CSV row per trial
//! (`context` 1 for the context's): the label, the grasp's center and axis in the scene, each
//! checkpoint's success probability with that context (empty for context rows), and the hidden
//! physics the grasp met (`condex_sim::hidden`): the object's mass, its center of mass
//! relative to the grasp, and the friction and density of the part under each finger, whether
//! a context trial pressed on those parts too, and the object's success rate over its other
//! trials.
//!
//! The physics is recomputed by settling each object again as its collection did; a sample of
//! trials is re-run in the physics trial first, and the command stops unless they reproduce
//! their recorded outcomes. `scripts/ceiling.py` fits classifiers on these columns to measure
//! how much of the error each piece of hidden knowledge would remove (docs/results.md).

use anyhow::{Context, Result, bail};
use candle_core::Device;
use condex_dataset::seeds::rng_for;
use condex_dataset::{Dataset, GRASP_FIELDS, fnv_hex};
use condex_grasp::WorldGrasp;
use condex_model::train::ObjectScorer;
use condex_model::{Model, TrialTable};
use condex_sim::GraspSimulator;
use condex_sim::collect::Collector;
use condex_sim::hidden::grasp_physics;
use condex_sim::objects::ObjectSet;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Point3, Unit, Vector3};
use rand::RngExt;
use rand::seq::SliceRandom;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CeilingArgs {
    /// A collected dataset (`condex collect`).
    #[arg(long)]
    pub data: PathBuf,
    /// The object set it was collected on (`condex objects generate`).
    #[arg(long)]
    pub objects: PathBuf,
    #[arg(long, value_enum)]
    pub split: crate::error_curve::EvalSplit,
    /// Where `ceiling-<dataset>-<split>.csv` goes.
    #[arg(long)]
    pub out: PathBuf,
    /// Checkpoints whose predictions are written (default: the shipped ones).
    #[arg(long, num_args = 1..)]
    pub checkpoint: Vec<PathBuf>,
    /// Context trials drawn per object; the other trials are the rows.
    #[arg(long, default_value_t = 10)]
    pub context: usize,
    /// Re-run every trial of every N-th object in the physics trial to check the scene is
    /// rebuilt as it was collected (0: no check).
    #[arg(long, default_value_t = 10)]
    pub verify_every: usize,
    /// On those objects, re-run every trial with its grasp center moved this far in a random
    /// horizontal direction, and count the outcomes that change (how finely a grasp must be
    /// known to know its outcome); comma-separated distances in meters.
    /// The default's first distance, 1 micrometer, is the control: how often an outcome turns
    /// on nothing a sensor could tell apart.
    #[arg(long, value_delimiter = ',', default_values_t = [0.000001, 0.001, 0.003])]
    pub perturb_m: Vec<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The simulation config the trials were collected with (default: the embedded one).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(a: &CeilingArgs) -> Result<()> {
    if a.context == 0 {
        bail!("--context must be at least 1: the context's success rate and the center-of-mass estimate come from it");
    }
    if let Some(bad) = a.perturb_m.iter().find(|d| !(d.is_finite() && **d > 0.0 && **d < 0.05)) {
        bail!("--perturb-m: {bad} is not a distance in meters between 0 and 0.05");
    }
    let dataset = Dataset::open(&a.data)?;
    let run = &dataset.manifest.run;
    let set = ObjectSet::load(&a.objects)?;
    if fnv_hex(&set.manifest_bytes) != run.objects_manifest_hash {
        bail!(
            "{} was collected on another object set than {} (objects manifest hash {} against {}): pass the --objects it was collected on ({})",
            a.data.display(),
            a.objects.display(),
            run.objects_manifest_hash,
            fnv_hex(&set.manifest_bytes),
            run.objects_dir
        );
    }
    let mut config = condex_sim::SimConfig::load(a.config.as_deref())?;
    config.collection.trials_per_object = run.trials_per_object;
    let engine: condex_sim::Engine = run.engine.parse().map_err(|e| anyhow::anyhow!("{}: run.json's engine: {e}", a.data.display()))?;
    if engine != condex_sim::Engine::Rapier {
        bail!("{} was labeled in {engine}; the ceiling analysis replays trials in rapier: pass a rapier collection", a.data.display());
    }
    let config_hash = fnv_hex(config.run_toml(engine).as_bytes());
    if config_hash != run.sim_config_hash {
        bail!(
            "{} was collected with another simulation config (hash {} against {} here): pass the --config it was collected with",
            a.data.display(),
            run.sim_config_hash,
            config_hash
        );
    }
    let split = crate::error_curve::split_of(a.split);
    let device = Device::Cpu;
    let rows = dataset.rows()?;
    let table = TrialTable::from_rows(&dataset, &rows, &device).with_context(|| format!("loading {}", a.data.display()))?;
    let checkpoints = if a.checkpoint.is_empty() { crate::grasp::shipped(&run.dataset) } else { a.checkpoint.clone() };
    if checkpoints.is_empty() {
        bail!("no checkpoints: none given with --checkpoint and none shipped as models/{}-*.safetensors", run.dataset);
    }
    let mut models = Vec::new();
    let mut names = Vec::new();
    for path in &checkpoints {
        let (model, _) = Model::load(path, &device).with_context(|| format!("loading checkpoint {}", path.display()))?;
        names.push(path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").replace('-', "_"));
        models.push(model);
    }
    let objects: Vec<_> = table.objects.iter().filter(|o| o.split == split && o.len > a.context).collect();
    if objects.is_empty() {
        bail!("{} has no {} objects with more than {} trials", a.data.display(), split.name(), a.context);
    }
    let field = |name: &str| GRASP_FIELDS.iter().position(|f| *f == name).expect("a grasp field");
    let (cx, cy, cz, yaw, width) = (field("center_x_m"), field("center_y_m"), field("center_z_m"), field("axis_yaw_rad"), field("width_m"));
    let mut sim = GraspSimulator::new(&config);
    let mut csv = String::from("object,category,trial,context,label,context_rate,object_rate_others");
    for n in &names {
        write!(csv, ",p_{n}").expect("a String");
    }
    csv.push_str(",center_x_m,center_y_m,axis_yaw_rad,com_x_m,com_y_m,width_m,mass_kg,com_across_m,com_along_m,com_above_m,friction_1,friction_2,density_1,density_2,contact_distance_1_m,contact_distance_2_m,contact_parts_in_context\n");
    let (mut verified, mut reproduced) = (0usize, 0usize);
    // Per distance: trials re-run, and how many changed outcome against the unmoved re-run.
    let mut perturbed = vec![(0usize, 0usize); a.perturb_m.len()];
    let bar = ProgressBar::new(objects.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} ceiling [{bar:40}] {pos}/{len} objects eta {eta}").expect("template").progress_chars("=> "),
    );
    for (n, o) in objects.iter().enumerate() {
        bar.set_position(n as u64);
        let (object, _) = set
            .objects
            .get(o.index as usize)
            .with_context(|| format!("{}: object {} is not in {}", a.data.display(), o.index, a.objects.display()))?;
        let object = Collector::seeded(object, run.seed);
        let settled = sim.settle(&object, &Collector::placement(&object));
        let object_rows = &rows[o.start..o.start + o.len];
        let grasps: Vec<WorldGrasp> = object_rows
            .iter()
            .map(|r| {
                let g = &r.grasp;
                WorldGrasp {
                    center_in_world: Point3::new(g[cx] as f64, g[cy] as f64, g[cz] as f64),
                    axis_in_world: Unit::new_normalize(Vector3::new((g[yaw] as f64).cos(), (g[yaw] as f64).sin(), 0.0)),
                    width_m: g[width] as f64,
                }
            })
            .collect();
        if a.verify_every > 0 && n % a.verify_every == 0 {
            let mut rng = rng_for(a.seed, &["ceiling", "perturb", &o.index.to_string()]);
            for (g, row) in grasps.iter().zip(object_rows) {
                let unmoved = sim.run_trial(&settled, g).success();
                verified += 1;
                reproduced += (unmoved == (row.label == 1)) as usize;
                for (d, counts) in a.perturb_m.iter().zip(&mut perturbed) {
                    let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                    let moved =
                        WorldGrasp { center_in_world: g.center_in_world + Vector3::new(heading.cos(), heading.sin(), 0.0) * *d, ..*g };
                    counts.0 += 1;
                    counts.1 += (sim.run_trial(&settled, &moved).success() != unmoved) as usize;
                }
            }
        }
        let physics: Vec<_> = grasps.iter().map(|g| grasp_physics(&object, &settled, g)).collect();
        let mut order: Vec<u32> = (0..o.len as u32).collect();
        order.shuffle(&mut rng_for(a.seed, &["ceiling", &o.index.to_string()]));
        let (ctx, tgt) = order.split_at(a.context);
        let probabilities =
            models.iter().map(|m| ObjectScorer::new(&m.net, &table, o)?.probabilities(ctx, tgt)).collect::<Result<Vec<_>, _>>()?;
        let labels = &table.labels[o.start..o.start + o.len];
        let positives: usize = labels.iter().map(|&l| l as usize).sum();
        let context_rate =
            if ctx.is_empty() { f64::NAN } else { ctx.iter().map(|&c| labels[c as usize] as f64).sum::<f64>() / ctx.len() as f64 };
        let context_parts: Vec<usize> = ctx.iter().flat_map(|&c| physics[c as usize].contacts.map(|p| p.part)).collect();
        // Context rows first (their predictions empty: they are the context), then targets.
        let com = settled.center_of_mass_in_world();
        for (j, &t) in order.iter().enumerate() {
            let (t, h, g) = (t as usize, &physics[t as usize], &grasps[t as usize]);
            let is_context = j < a.context;
            let others = (positives - labels[t] as usize) as f64 / (o.len - 1) as f64;
            write!(csv, "{},{},{},{},{},{:.4},{:.4}", o.index, o.category, t, is_context as u8, labels[t], context_rate, others)
                .expect("a String");
            for p in &probabilities {
                if is_context {
                    csv.push(',');
                } else {
                    write!(csv, ",{:.5}", p[j - a.context]).expect("a String");
                }
            }
            let [c1, c2] = h.contacts;
            let seen = h.contacts.iter().filter(|c| context_parts.contains(&c.part)).count();
            let yaw = g.axis_in_world.y.atan2(g.axis_in_world.x);
            writeln!(
                csv,
                ",{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.1},{:.1},{:.5},{:.5},{seen}",
                g.center_in_world.x,
                g.center_in_world.y,
                yaw,
                com.x,
                com.y,
                g.width_m,
                h.mass_kg,
                h.com_across_m,
                h.com_along_m,
                h.com_above_m,
                c1.friction,
                c2.friction,
                c1.density_kg_m3,
                c2.density_kg_m3,
                c1.distance_m,
                c2.distance_m
            )
            .expect("a String");
        }
    }
    bar.finish_and_clear();
    // The recorded grasp is f32, the collection's was f64: a grasp on the edge of holding may
    // go the other way when re-run. More than one in ten means the scene is not the same.
    if reproduced * 10 < verified * 9 {
        bail!(
            "only {reproduced} of {verified} re-run trials reproduced their recorded outcome: the scene is not rebuilt as {} was collected (another simulation config or build?)",
            a.data.display()
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let path = a.out.join(format!("ceiling-{}-{}.csv", run.dataset, split.name()));
    std::fs::write(&path, csv).with_context(|| format!("writing {}", path.display()))?;
    println!("re-ran {verified} trials (every trial of every {}th object): {reproduced} reproduced their recorded outcome", a.verify_every);
    let mut moves = Vec::new();
    for (d, (n, flips)) in a.perturb_m.iter().zip(&perturbed) {
        if *n > 0 {
            println!("grasp center moved {:.3} mm: {flips} of {n} trials changed outcome ({:.3})", d * 1000.0, *flips as f64 / *n as f64);
            moves.push(serde_json::json!({"moved_m": d, "trials": n, "changed": flips}));
        }
    }
    let summary = serde_json::json!({
        "data": a.data.display().to_string(),
        "split": split.name(),
        "objects": objects.len(),
        "context": a.context,
        "seed": a.seed,
        "checkpoints": checkpoints.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "rerun": {"trials": verified, "reproduced": reproduced},
        "moved_grasps": moves,
    });
    let json_path = path.with_extension("json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&summary)?).with_context(|| format!("writing {}", json_path.display()))?;
    println!("wrote {} ({} objects, {} context trials each, checkpoints: {})", path.display(), objects.len(), a.context, names.join(", "));
    Ok(())
}
