//! `condex eval grasp`: the paper's grasp accuracy in the physics simulator. Each object is
//! grasped `--grasps` times; before every grasp it is placed anew (random yaw and offset),
//! rendered from a random camera height with sensor noise, and `--candidates` antipodal
//! candidates are sampled and cropped. Every policy sees the same scene and candidates and
//! executes one of them in the physics trial:
//! - **ConDex (accumulated)**: the highest-scoring candidate; the executed trial's outcome is
//!   added to its context before the next grasp (the paper's accumulated collection).
//! - **ConDex (random context)**: the highest-scoring candidate; its context is the trials the
//!   random policy executed on the same object so far (randomly collected context, as many as
//!   the accumulated variant has).
//! - **IGML**: the highest-scoring candidate after adapting on its own executed trials.
//! - **DexNet**, **DexNet (pretrained)**: the highest-scoring candidate; no context.
//! - **random**: a uniformly random candidate (the plots' dashed line).
//! - **oracle** (`--oracle`): succeeds when any of the grasp's candidates does in the physics
//!   trial; the ceiling of every policy that chooses among these candidates, so the room a
//!   learned policy has above DexNet is oracle minus DexNet.
//!
//! Grasp accuracy = successful grasps / grasps. Everything random is drawn from the seed, the
//! object and the grasp number, so results do not depend on threads or on which policies run.

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use condex_dataset::Split;
use condex_dataset::seeds::{derive_seed, rng_for};
use condex_grasp::{grasp_crop, sample_antipodal};
use condex_model::{AdaptationState, Method, Model};
use condex_sim::collect::Collector;
use condex_sim::objects::ObjectSet;
use indicatif::{ProgressBar, ProgressStyle};
use rand::RngExt;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum GraspSplit {
    Ic,
    Cc,
    /// IC and CC objects together (the paper's 50 objects "from intra- and cross-categories";
    /// the Bottles figure's every shape); IC and CC also get a figure each.
    Test,
}

#[derive(clap::Args)]
pub struct GraspEvalArgs {
    /// An object set (`condex objects generate`).
    #[arg(long)]
    pub objects: PathBuf,
    #[arg(long)]
    pub split: GraspSplit,
    /// Where the JSON and the plot go.
    #[arg(long)]
    pub out: PathBuf,
    /// Checkpoints (default: the shipped ones for the object set's dataset under models/).
    /// A ConDex checkpoint runs twice: with accumulated and with random context.
    #[arg(long, num_args = 1..)]
    pub checkpoint: Vec<PathBuf>,
    /// Objects evaluated, taken in turn from each category of the split (seeded order).
    #[arg(long = "count", default_value_t = 50)]
    pub count: usize,
    /// Grasps per object (the paper: 30).
    #[arg(long, default_value_t = 30)]
    pub grasps: usize,
    /// Antipodal candidates sampled per grasp (the cell's default: 100).
    #[arg(long, default_value_t = 100)]
    pub candidates: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulation config (default: the embedded config/sim.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also run the oracle: each grasp succeeds if any candidate does (up to `--candidates`
    /// physics trials a grasp; it stops at the first success).
    #[arg(long)]
    pub oracle: bool,
}

/// How a policy uses context.
#[derive(Clone, Copy, Debug, PartialEq)]
enum ContextSource {
    None,
    /// Its own executed trials.
    Accumulated,
    /// The random policy's trials on the same object.
    Random,
}

struct PolicySpec {
    name: String,
    /// Index into the loaded models; `None` = random grasping or the oracle.
    model: Option<usize>,
    context: ContextSource,
    /// Tries every candidate (succeeds if any does) instead of choosing one.
    oracle: bool,
}

/// Default checkpoints of a dataset: those of `models/<dataset>-*.safetensors` that exist.
pub fn shipped(dataset: &str) -> Vec<PathBuf> {
    ["condex", "condex-attentive", "igml", "dexnet", "dexnet-pretrained"]
        .iter()
        .map(|m| PathBuf::from(format!("models/{dataset}-{m}.safetensors")))
        .filter(|p| p.exists())
        .collect()
}

pub fn run(a: &GraspEvalArgs) -> Result<()> {
    if a.grasps == 0 || a.count == 0 || a.candidates == 0 {
        bail!("--count, --grasps and --candidates must be at least 1");
    }
    let config = condex_sim::SimConfig::load(a.config.as_deref())?;
    let calibration = condex_camera::CameraCalibration::sim_default();
    let set = ObjectSet::load(&a.objects)?;
    let dataset = set.manifest.dataset.name().to_string();
    let paths = if a.checkpoint.is_empty() { shipped(&dataset) } else { a.checkpoint.clone() };
    if paths.is_empty() {
        bail!("no checkpoints: none given with --checkpoint and none shipped as models/{dataset}-*.safetensors");
    }
    let device = Device::Cpu;
    let mut models = Vec::new();
    let mut specs = Vec::new();
    for path in &paths {
        let (model, _) = Model::load(path, &device).with_context(|| format!("loading checkpoint {}", path.display()))?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_string();
        if paths.iter().filter(|p| p.file_stem() == path.file_stem()).count() > 1 {
            bail!("two checkpoints are named {stem}: the results are told apart by file name");
        }
        let i = models.len();
        match model.net.method {
            Method::Condex => {
                specs.push(PolicySpec {
                    name: format!("{stem} (accumulated)"),
                    model: Some(i),
                    context: ContextSource::Accumulated,
                    oracle: false,
                });
                specs.push(PolicySpec {
                    name: format!("{stem} (random context)"),
                    model: Some(i),
                    context: ContextSource::Random,
                    oracle: false,
                });
            }
            Method::Igml => specs.push(PolicySpec { name: stem, model: Some(i), context: ContextSource::Accumulated, oracle: false }),
            Method::Dexnet => specs.push(PolicySpec { name: stem, model: Some(i), context: ContextSource::None, oracle: false }),
        }
        models.push(model);
    }
    if a.oracle {
        specs.push(PolicySpec { name: "oracle".into(), model: None, context: ContextSource::None, oracle: true });
    }
    // Random last: its trial is the random-context policies' context.
    specs.push(PolicySpec { name: "random".into(), model: None, context: ContextSource::None, oracle: false });

    let wanted = |s: Split| match a.split {
        GraspSplit::Ic => s == Split::Ic,
        GraspSplit::Cc => s == Split::Cc,
        GraspSplit::Test => s != Split::Train,
    };
    let chosen = choose_objects(&set, wanted, a.count, a.seed);
    if chosen.is_empty() {
        bail!("{} has no objects in the {:?} split", a.objects.display(), a.split);
    }

    let bar = ProgressBar::new(chosen.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} grasp eval [{bar:40}] {pos}/{len} objects eta {eta}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut sim_config = config.clone();
    sim_config.sampler.max_candidates = a.candidates;
    let intrinsics = calibration.intrinsics;
    let fingers = sim_config.gripper.footprint();
    let random_index = specs.len() - 1;
    // outcomes[object][policy][grasp]
    let outcomes: Vec<Result<Vec<Vec<bool>>>> = chosen
        .par_iter()
        .map_init(
            || Collector::new(&sim_config, intrinsics),
            |collector, &index| -> Result<Vec<Vec<bool>>> {
                let (object, _) = &set.objects[index];
                let mut states: Vec<Option<AdaptationState>> = specs
                    .iter()
                    .map(|s| s.model.map(|m| AdaptationState::new(&models[m].net, &device)).transpose())
                    .collect::<candle_core::Result<_>>()?;
                let mut results = vec![Vec::with_capacity(a.grasps); specs.len()];
                for g in 0..a.grasps {
                    let placed = Collector::seeded(object, derive_seed(a.seed, &["eval-grasp", &index.to_string(), &g.to_string()]));
                    let scene = collector.scene(&placed, &Collector::placement(&placed))?;
                    let mut rng = rng_for(placed.seed, &["grasps"]);
                    let candidates = sample_antipodal(&scene.depth, &intrinsics, &sim_config.sampler, Some(&fingers), &mut rng);
                    if candidates.is_empty() {
                        // No grasp to execute counts as a failure for every policy alike.
                        for r in results.iter_mut() {
                            r.push(false);
                        }
                        continue;
                    }
                    let crops: Vec<[f32; 1024]> = candidates.iter().map(|c| grasp_crop(&scene.depth, c)).collect();
                    let flat: Vec<f32> = crops.iter().flat_map(|c| c.iter().copied()).collect();
                    let depths: Vec<f32> = candidates.iter().map(|c| c.depth_m as f32).collect();
                    let random_pick = rng.random_range(0..candidates.len());
                    // The random policy first: its trial is the random-context policies' context.
                    let mut picks = vec![random_pick; specs.len()];
                    // One trunk pass per network for every policy that uses it (ConDex's two
                    // context sources share one); executed trials reuse their rows.
                    let mut features: BTreeMap<usize, (Tensor, Tensor)> = BTreeMap::new();
                    for m in specs.iter().filter_map(|s| s.model) {
                        if let std::collections::btree_map::Entry::Vacant(v) = features.entry(m) {
                            let n = depths.len();
                            let x = Tensor::from_slice(&flat, (n, 1, 32, 32), &device)?;
                            let z = Tensor::from_slice(&depths, (n, 1), &device)?;
                            // Detached: no autograd graph of the batch stays alive.
                            let (f, p) = models[m].net.features(&x, &z)?;
                            v.insert((f.detach(), p.detach()));
                        }
                    }
                    let row = |m: usize, i: usize| -> candle_core::Result<(Tensor, Tensor)> {
                        let (f, p) = &features[&m];
                        Ok((f.narrow(0, i, 1)?, p.narrow(0, i, 1)?))
                    };
                    for (p, spec) in specs.iter().enumerate() {
                        if let (Some(m), Some(state)) = (spec.model, states[p].as_mut()) {
                            let (f, pose) = &features[&m];
                            let scores = state.score_features(&models[m].net, f, pose)?;
                            if let Some(bad) = scores.iter().find(|q| !q.is_finite()) {
                                bail!(
                                    "{} scored a candidate {bad} on object {} grasp {g}: the checkpoint {} gives non-finite scores",
                                    spec.name,
                                    object.name,
                                    paths[m].display()
                                );
                            }
                            picks[p] = scores
                                .iter()
                                .enumerate()
                                .max_by(|x, y| x.1.total_cmp(y.1).then(y.0.cmp(&x.0)))
                                .map(|(i, _)| i)
                                .expect("candidates are not empty");
                        }
                    }
                    // Policies that pick the same candidate share its (deterministic) trial.
                    let mut done: BTreeMap<usize, bool> = BTreeMap::new();
                    let mut trial = |i: usize, done: &mut BTreeMap<usize, bool>| -> bool {
                        *done.entry(i).or_insert_with(|| {
                            let world = candidates[i].to_world(&intrinsics, &scene.world_from_camera);
                            collector.simulator().run_trial(&scene.settled, &world).success()
                        })
                    };
                    for (p, spec) in specs.iter().enumerate() {
                        if spec.oracle {
                            // The trials run so far first (free), then the rest in order.
                            let known = done.values().any(|&s| s);
                            let success = known || (0..candidates.len()).any(|i| trial(i, &mut done));
                            results[p].push(success);
                            continue;
                        }
                        let pick = picks[p];
                        let success = trial(pick, &mut done);
                        results[p].push(success);
                        if spec.context == ContextSource::Accumulated
                            && let (Some(m), Some(state)) = (spec.model, states[p].as_mut())
                        {
                            let (f, pose) = row(m, pick)?;
                            state.add_features(&models[m].net, &f, &pose, &[success])?;
                        }
                    }
                    let random_success = results[random_index][g];
                    for (p, spec) in specs.iter().enumerate() {
                        if spec.context == ContextSource::Random
                            && let (Some(m), Some(state)) = (spec.model, states[p].as_mut())
                        {
                            let (f, pose) = row(m, random_pick)?;
                            state.add_features(&models[m].net, &f, &pose, &[random_success])?;
                        }
                    }
                }
                bar.inc(1);
                if bar.is_hidden() {
                    tracing::info!("grasp eval: {} of {} objects done ({})", bar.position(), chosen.len(), object.name);
                }
                Ok(results)
            },
        )
        .collect();
    bar.finish_and_clear();
    let outcomes: Vec<Vec<Vec<bool>>> = outcomes.into_iter().collect::<Result<_>>()?;

    let categories: Vec<String> = {
        let mut c: Vec<String> = chosen.iter().map(|&i| set.objects[i].0.category.clone()).collect();
        c.sort();
        c.dedup();
        c
    };
    // With both IC and CC objects, each also gets its own figure.
    let splits: Vec<Split> = [Split::Ic, Split::Cc].into_iter().filter(|sp| chosen.iter().any(|&i| set.objects[i].1 == *sp)).collect();
    let splits: Vec<Split> = if splits.len() > 1 { splits } else { Vec::new() };
    // Successes of policy p on each object, in object order.
    let per_object = |p: usize| -> Vec<usize> { outcomes.iter().map(|o| o[p].iter().filter(|&&x| x).count()).collect() };
    let mut policies = Vec::new();
    for (p, spec) in specs.iter().enumerate() {
        let mut per_category = serde_json::Map::new();
        for c in &categories {
            let (s, n) = tally(chosen.iter().zip(&outcomes).filter(|(i, _)| &set.objects[**i].0.category == c).map(|(_, o)| &o[p]));
            per_category.insert(c.clone(), json!({ "accuracy": s as f64 / n.max(1) as f64, "grasps": n }));
        }
        let mut per_split = serde_json::Map::new();
        for sp in &splits {
            let (s, n) = tally(chosen.iter().zip(&outcomes).filter(|(i, _)| set.objects[**i].1 == *sp).map(|(_, o)| &o[p]));
            per_split.insert(sp.name().to_string(), json!({ "accuracy": s as f64 / n.max(1) as f64, "grasps": n }));
        }
        let (s, n) = tally(outcomes.iter().map(|o| &o[p]));
        let per_grasp: Vec<f64> =
            (0..a.grasps).map(|g| outcomes.iter().filter(|o| o[p][g]).count() as f64 / outcomes.len() as f64).collect();
        let accuracy = s as f64 / n.max(1) as f64;
        let (after_s, after_n) = after_failure(outcomes.iter().map(|o| &o[p]));
        println!("{}: grasp accuracy {accuracy:.3} ({s} of {n}); after a failure {after_s} of {after_n}", spec.name);
        policies.push(json!({
            "name": spec.name,
            "checkpoint": spec.model.map(|m| paths[m].display().to_string()),
            "method": spec.model.map(|m| models[m].net.method.name()).unwrap_or(if spec.oracle { "oracle" } else { "random" }),
            "context": format!("{:?}", spec.context).to_lowercase(),
            "accuracy": accuracy,
            "successes": s,
            "grasps": n,
            "per_category": per_category,
            "per_split": per_split,
            "successes_per_object": per_object(p),
            // The next grasp on the same object after a failed one (placed anew): whether
            // the policy learns from a failure shows here first.
            "after_a_failure": { "successes": after_s, "grasps": after_n, "accuracy": after_s as f64 / after_n.max(1) as f64 },
            "success_rate_by_grasp_number": per_grasp,
        }));
    }
    // Every policy against the first DexNet, paired by object (same objects, same scenes):
    // objects differ far more than grasps do, so this is the honest standard error.
    let reference =
        specs.iter().position(|s| s.model.is_some_and(|m| models[m].net.method == Method::Dexnet) && s.context == ContextSource::None);
    let mut paired_rows = Vec::new();
    if let Some(r) = reference {
        let base = per_object(r);
        for (p, spec) in specs.iter().enumerate() {
            if p == r {
                continue;
            }
            let d = Paired::of(&per_object(p), &base, a.grasps);
            policies[p]["paired_vs_reference"] = json!({
                "reference": specs[r].name,
                "mean_difference": d.mean,
                "standard_error": d.standard_error,
                "objects_better": d.better,
                "objects_level": d.level,
                "objects_worse": d.worse,
            });
            paired_rows.push(format!(
                "| {} | {:+.1} | {:.1} | {} / {} / {} |\n",
                spec.name,
                100.0 * d.mean,
                100.0 * d.standard_error,
                d.better,
                d.level,
                d.worse
            ));
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let split = format!("{:?}", a.split).to_lowercase();
    let report = json!({
        "objects_dir": a.objects.display().to_string(),
        "dataset": dataset,
        "split": split,
        "objects": chosen.iter().map(|&i| set.objects[i].0.name.clone()).collect::<Vec<_>>(),
        "grasps_per_object": a.grasps,
        "candidates": a.candidates,
        "seed": a.seed,
        "policies": policies,
    });
    let stem = format!("grasp-accuracy-{dataset}-{split}");
    let json_path = a.out.join(format!("{stem}.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", json_path.display()))?;
    let png_path = a.out.join(format!("{stem}.png"));
    let bars: Vec<(String, Vec<f64>)> = report["policies"]
        .as_array()
        .expect("policies")
        .iter()
        .map(|p| {
            let mut v: Vec<f64> = categories.iter().map(|c| p["per_category"][c]["accuracy"].as_f64().unwrap_or(0.0)).collect();
            v.extend(splits.iter().map(|sp| p["per_split"][sp.name()]["accuracy"].as_f64().unwrap_or(0.0)));
            v.push(p["accuracy"].as_f64().unwrap_or(0.0));
            (p["name"].as_str().unwrap_or("").to_string(), v)
        })
        .collect();
    let md_path = a.out.join(format!("{stem}.md"));
    let mut md = format!(
        "Grasp accuracy in simulation, {dataset} {} ({} objects x {} grasps, {} candidates a grasp, seed {}):\n\n| policy | {} | all |\n| --- |{} --- |\n",
        split.to_uppercase(),
        chosen.len(),
        a.grasps,
        a.candidates,
        a.seed,
        categories
            .iter()
            .cloned()
            .chain(splits.iter().map(|sp| format!("all {}", sp.name().to_uppercase())))
            .collect::<Vec<_>>()
            .join(" | "),
        " --- |".repeat(categories.len() + splits.len()),
    );
    for (name, values) in &bars {
        md.push_str(&format!("| {name} | {} |\n", values.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(" | ")));
    }
    if let Some(r) = reference {
        md.push_str(&format!(
            "\nPaired by object against {} (accuracy difference and its standard error over the {} objects, in points):\n\n| policy | difference | standard error | objects better / level / worse |\n| --- | --- | --- | --- |\n",
            specs[r].name,
            chosen.len()
        ));
        md.extend(paired_rows);
    }
    md.push_str("\nThe grasp after a failed one on the same object (placed anew), against all grasps:\n\n| policy | after a failure | all grasps |\n| --- | --- | --- |\n");
    for p in report["policies"].as_array().expect("policies") {
        let after = &p["after_a_failure"];
        let cell = match after["grasps"].as_u64().unwrap_or(0) {
            0 => "no failure".to_string(),
            n => format!("{:.3} ({} of {n})", after["accuracy"].as_f64().unwrap_or(0.0), after["successes"]),
        };
        md.push_str(&format!("| {} | {cell} | {:.3} |\n", p["name"].as_str().unwrap_or(""), p["accuracy"].as_f64().unwrap_or(0.0)));
    }
    std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
    let mut groups = categories.clone();
    groups.extend(splits.iter().map(|sp| format!("all {}", sp.name().to_uppercase())));
    groups.push("all".into());
    crate::plot::grasp_accuracy(
        &format!("grasp accuracy, {dataset} {} ({} objects x {} grasps)", split.to_uppercase(), chosen.len(), a.grasps),
        &groups,
        &bars,
        &png_path,
    )?;
    println!("wrote {} and {}", json_path.display(), png_path.display());
    Ok(())
}

/// Up to `count` objects of the wanted splits, balanced: the splits take turns, and within a
/// split its categories take turns, each category's objects in a seeded order. (The Letters
/// IC+CC set of 50 is then 25 IC objects, 3-4 of each of the 8 IC letters, and 25 CC
/// objects, 12-13 each of S and G.)
pub(crate) fn choose_objects(set: &ObjectSet, wanted: impl Fn(Split) -> bool, count: usize, seed: u64) -> Vec<usize> {
    let mut by_split: BTreeMap<&'static str, BTreeMap<String, Vec<usize>>> = BTreeMap::new();
    for (i, (o, split)) in set.objects.iter().enumerate() {
        if wanted(*split) {
            by_split.entry(split.name()).or_default().entry(o.category.clone()).or_default().push(i);
        }
    }
    // Each split's sequence: its categories in turn.
    let mut sequences: Vec<Vec<usize>> = Vec::new();
    for categories in by_split.values_mut() {
        for (c, list) in categories.iter_mut() {
            list.shuffle(&mut rng_for(seed, &["eval-grasp", c]));
        }
        let longest = categories.values().map(|l| l.len()).max().unwrap_or(0);
        sequences.push((0..longest).flat_map(|r| categories.values().filter_map(move |l| l.get(r).copied())).collect());
    }
    let longest = sequences.iter().map(|q| q.len()).max().unwrap_or(0);
    (0..longest).flat_map(|r| sequences.iter().filter_map(move |q| q.get(r).copied())).take(count).collect()
}

/// A policy's accuracy against a reference's, object by object.
#[derive(Debug, PartialEq)]
pub(crate) struct Paired {
    /// Mean over objects of (successes - reference successes) / grasps.
    pub mean: f64,
    /// Standard error of that mean (sample standard deviation / sqrt(objects)); 0 for one object.
    pub standard_error: f64,
    pub better: usize,
    pub level: usize,
    pub worse: usize,
}

impl Paired {
    pub(crate) fn of(successes: &[usize], reference: &[usize], grasps: usize) -> Paired {
        let d: Vec<f64> = successes.iter().zip(reference).map(|(&s, &r)| (s as f64 - r as f64) / grasps as f64).collect();
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n.max(1.0);
        let variance = if d.len() > 1 { d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
        let count = |f: fn(f64) -> bool| d.iter().filter(|&&x| f(x)).count();
        Paired {
            mean,
            standard_error: (variance / n.max(1.0)).sqrt(),
            better: count(|x| x > 0.0),
            level: count(|x| x == 0.0),
            worse: count(|x| x < 0.0),
        }
    }
}

/// (successes, grasps) of the grasps that follow a failed grasp on the same object.
fn after_failure<'a>(lists: impl Iterator<Item = &'a Vec<bool>>) -> (usize, usize) {
    lists.flat_map(|l| l.windows(2)).filter(|w| !w[0]).fold((0, 0), |(s, n), w| (s + w[1] as usize, n + 1))
}

/// (successes, grasps) over some outcome lists.
fn tally<'a>(lists: impl Iterator<Item = &'a Vec<bool>>) -> (usize, usize) {
    lists.fold((0, 0), |(s, n), l| (s + l.iter().filter(|&&x| x).count(), n + l.len()))
}

#[cfg(test)]
mod tests {
    use super::{Paired, after_failure};

    #[test]
    fn after_a_failure_counts_the_grasp_after_each_failure_on_the_same_object() {
        // Object 1: F S F F S -> after failures: S, F, S. Object 2: S F (last grasp failed,
        // nothing follows it). The lists are never joined across objects.
        let a = vec![false, true, false, false, true];
        let b = vec![true, false];
        assert_eq!(after_failure([&a, &b].into_iter()), (2, 3));
        assert_eq!(after_failure([&vec![true, true]].into_iter()), (0, 0));
    }

    #[test]
    fn paired_difference_and_its_standard_error() {
        // Differences of 3, 0, -3 and 6 grasps in 30: +0.1, 0, -0.1, +0.2.
        let d = Paired::of(&[23, 20, 17, 26], &[20, 20, 20, 20], 30);
        assert!((d.mean - 0.05).abs() < 1e-12, "{d:?}");
        // Sample variance of (0.05, -0.05, -0.15, 0.15): 0.05 / 3; SE = sqrt(0.05 / 3 / 4).
        assert!((d.standard_error - (0.05f64 / 12.0).sqrt()).abs() < 1e-12, "{d:?}");
        assert_eq!((d.better, d.level, d.worse), (2, 1, 1));
        assert_eq!(Paired::of(&[5], &[3], 10), Paired { mean: 0.2, standard_error: 0.0, better: 1, level: 0, worse: 0 });
    }
}
