//! `condex eval regrasp`: what one failed grasp teaches each planner, measured where the answer
//! is known. The object stays where it lies after a failure (the trial starts from the same
//! settled scene), every candidate of the scene is executed once in the physics trial, and each
//! planner regrasps the way the cell's planner does: ConDex with the failure in its context,
//! DexNet with its best candidate at least `--exclusion-m` from every failed grasp.
//!
//! Because every candidate's outcome is known, the report also says how the failure moved
//! ConDex's ranking: the ROC AUC of its scores against the outcomes with no context and with
//! the failure as context, over the candidates near the failed grasp and over those farther
//! away, and the mean change of its scores near and far. The cell (`condex cell up`) measures
//! the same attempts with the object moved by the failure and every process in the loop; this
//! is the planner's decision alone, repeatable bit for bit.

use crate::grasp::{Paired, choose_objects};
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use condex_dataset::Split;
use condex_dataset::seeds::{derive_seed, rng_for};
use condex_grasp::{grasp_crop, sample_antipodal};
use condex_model::{AdaptationState, Method, Model};
use condex_sim::collect::Collector;
use condex_sim::objects::ObjectSet;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Point3;
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RegraspEvalArgs {
    /// An object set (`condex objects generate`).
    #[arg(long)]
    pub objects: PathBuf,
    #[arg(long, value_enum, default_value_t = crate::grasp::GraspSplit::Cc)]
    pub split: crate::grasp::GraspSplit,
    /// Where the JSON, the Markdown table and the plot go.
    #[arg(long)]
    pub out: PathBuf,
    /// ConDex checkpoints and one DexNet checkpoint (default: the shipped
    /// `models/<dataset>-condex*.safetensors` and `models/<dataset>-dexnet.safetensors`).
    #[arg(long, num_args = 2..)]
    pub checkpoint: Vec<PathBuf>,
    /// Objects, taken in turn from each category of the split (seeded order, as `eval grasp`).
    #[arg(long, default_value_t = 50)]
    pub count: usize,
    /// Scenes per object (a placement, a camera height, a candidate set each).
    #[arg(long, default_value_t = 4)]
    pub scenes: usize,
    /// Attempts per scene (the cell's default: 3).
    #[arg(long, default_value_t = 3)]
    pub attempts: usize,
    /// Antipodal candidates per scene (the cell's default: 100).
    #[arg(long, default_value_t = 100)]
    pub candidates: usize,
    /// DexNet's regrasp keeps its grasp center this far from every failed one (the cell's
    /// `grasp_planner.dexnet_exclusion_m`); also the radius of "near the failed grasp".
    #[arg(long, default_value_t = 0.02)]
    pub exclusion_m: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulation config (default: the embedded config/sim.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// A planner of the comparison: a network and whether it keeps its regrasps away from its
/// failed grasps (DexNet's rule).
struct Planner {
    name: String,
    model: usize,
    excludes: bool,
}

/// One scene: every planner's attempts and, after each ConDex's first failure, how it re-ranked.
struct SceneResult {
    /// outcomes[planner][attempt]; shorter than `attempts` after a success.
    outcomes: Vec<Vec<bool>>,
    /// Candidates of the scene that succeed in the trial, and how many there were.
    successes: usize,
    candidates: usize,
    /// Per planner: set for a ConDex without the rule whose first attempt failed.
    after_failure: Vec<Option<Reranking>>,
}

/// ConDex's scores before and after its first failed grasp became its context.
struct Reranking {
    near: Subset,
    far: Subset,
    /// ConDex's second choice repeats the failed candidate itself / lies within the radius.
    repeated: bool,
    second_near: bool,
}

#[derive(Default, Clone, Copy)]
struct Subset {
    count: usize,
    successes: usize,
    auc_before: Option<f64>,
    auc_after: Option<f64>,
    /// Mean over the subset of (score after - score before).
    mean_change: f64,
}

pub fn run(a: &RegraspEvalArgs) -> Result<()> {
    if a.count == 0 || a.scenes == 0 || a.attempts == 0 || a.candidates == 0 {
        bail!("--count, --scenes, --attempts and --candidates must be at least 1");
    }
    if !(a.exclusion_m.is_finite() && a.exclusion_m >= 0.0) {
        bail!("--exclusion-m must be a distance in meters, at least 0 (got {})", a.exclusion_m);
    }
    let config = condex_sim::SimConfig::load(a.config.as_deref())?;
    let calibration = condex_camera::CameraCalibration::sim_default();
    let set = ObjectSet::load(&a.objects)?;
    let dataset = set.manifest.dataset.name().to_string();
    let paths: Vec<PathBuf> = if a.checkpoint.is_empty() {
        crate::grasp::shipped(&dataset)
            .into_iter()
            .filter(|p| {
                p.file_stem()
                    .and_then(|s| s.to_str())
                    .is_some_and(|s| s.starts_with(&format!("{dataset}-condex")) || s == format!("{dataset}-dexnet"))
            })
            .collect()
    } else {
        a.checkpoint.clone()
    };
    let device = Device::Cpu;
    let mut models = Vec::new();
    let mut names = Vec::new();
    let mut dexnet = None;
    for path in &paths {
        let (model, _) = Model::load(path, &device).with_context(|| format!("loading checkpoint {}", path.display()))?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_string();
        if names.contains(&stem) {
            bail!("two checkpoints are named {stem}: the results are told apart by file name");
        }
        match model.net.method {
            Method::Condex => {}
            Method::Dexnet if dexnet.is_none() => dexnet = Some(models.len()),
            m => bail!(
                "{}: a {} checkpoint; `eval regrasp` compares ConDex checkpoints with one DexNet checkpoint",
                path.display(),
                m.name()
            ),
        }
        models.push(model);
        names.push(stem);
    }
    let Some(dexnet) = dexnet.filter(|_| models.len() > 1) else {
        bail!(
            "`eval regrasp` needs at least one ConDex and one DexNet checkpoint (got {})",
            paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    };
    // Each ConDex as it is, DexNet with its rule, then each ConDex with DexNet's rule too: a
    // diagnostic that tells the ranking of the other candidates from the locality of a failure.
    let condex: Vec<usize> = (0..models.len()).filter(|&m| m != dexnet).collect();
    let mut planners: Vec<Planner> = condex.iter().map(|&m| Planner { name: names[m].clone(), model: m, excludes: false }).collect();
    planners.push(Planner { name: format!("{} (regrasps away from its failures)", names[dexnet]), model: dexnet, excludes: true });
    planners.extend(condex.iter().map(|&m| Planner {
        name: format!("{}, regrasps away from its failures too (diagnostic)", names[m]),
        model: m,
        excludes: true,
    }));
    let reference = condex.len();

    let wanted = |s: Split| match a.split {
        crate::grasp::GraspSplit::Ic => s == Split::Ic,
        crate::grasp::GraspSplit::Cc => s == Split::Cc,
        crate::grasp::GraspSplit::Test => s != Split::Train,
    };
    let chosen = choose_objects(&set, wanted, a.count, a.seed);
    if chosen.is_empty() {
        bail!("{} has no objects in the {:?} split", a.objects.display(), a.split);
    }
    let mut sim_config = config.clone();
    sim_config.sampler.max_candidates = a.candidates;
    let intrinsics = calibration.intrinsics;
    let fingers = sim_config.gripper.footprint();
    let jobs: Vec<(usize, usize)> = chosen.iter().flat_map(|&o| (0..a.scenes).map(move |s| (o, s))).collect();
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} regrasp eval [{bar:40}] {pos}/{len} scenes eta {eta}")
            .expect("template")
            .progress_chars("=> "),
    );

    let results: Vec<Result<Option<SceneResult>>> = jobs
        .par_iter()
        .map_init(
            || Collector::new(&sim_config, intrinsics),
            |collector, &(index, s)| -> Result<Option<SceneResult>> {
                let (object, _) = &set.objects[index];
                let placed = Collector::seeded(object, derive_seed(a.seed, &["eval-regrasp", &index.to_string(), &s.to_string()]));
                let scene = collector.scene(&placed, &Collector::placement(&placed))?;
                let mut rng = rng_for(placed.seed, &["grasps"]);
                let candidates = sample_antipodal(&scene.depth, &intrinsics, &sim_config.sampler, Some(&fingers), &mut rng);
                bar.inc(1);
                if bar.is_hidden() && bar.position().is_multiple_of(20) {
                    tracing::info!("regrasp eval: {} of {} scenes done", bar.position(), jobs.len());
                }
                if candidates.is_empty() {
                    return Ok(None);
                }
                let n = candidates.len();
                let world: Vec<_> = candidates.iter().map(|c| c.to_world(&intrinsics, &scene.world_from_camera)).collect();
                let truth: Vec<bool> = world.iter().map(|w| collector.simulator().run_trial(&scene.settled, w).success()).collect();
                let centers: Vec<Point3<f64>> = world.iter().map(|w| w.center_in_world).collect();
                let flat: Vec<f32> = candidates.iter().flat_map(|c| grasp_crop(&scene.depth, c)).collect();
                let depths: Vec<f32> = candidates.iter().map(|c| c.depth_m as f32).collect();
                let x = Tensor::from_slice(&flat, (n, 1, 32, 32), &device)?;
                let z = Tensor::from_slice(&depths, (n, 1), &device)?;
                // One trunk pass per network; detached, so no autograd graph stays alive.
                let features: Vec<(Tensor, Tensor)> = models
                    .iter()
                    .map(|m| m.net.features(&x, &z).map(|(f, p)| (f.detach(), p.detach())))
                    .collect::<candle_core::Result<_>>()?;
                let near = |i: usize, failed: &[usize]| failed.iter().any(|&f| (centers[i] - centers[f]).norm() < a.exclusion_m);

                let mut outcomes = vec![Vec::new(); planners.len()];
                let mut after_failure: Vec<Option<Reranking>> = (0..planners.len()).map(|_| None).collect();
                for (p, planner) in planners.iter().enumerate() {
                    let net = &models[planner.model].net;
                    let (f, pose) = &features[planner.model];
                    let mut state = AdaptationState::new(net, &device)?;
                    let mut failed: Vec<usize> = Vec::new();
                    let mut first_scores: Option<Vec<f32>> = None;
                    for attempt in 0..a.attempts {
                        // DexNet ignores the state's trials: its scores stay those of the first attempt.
                        let scores = state.score_features(net, f, pose)?;
                        if let Some(bad) = scores.iter().find(|q| !q.is_finite()) {
                            bail!(
                                "{} scored a candidate {bad} on object {}: the checkpoint gives non-finite scores",
                                planner.name,
                                object.name
                            );
                        }
                        let Some(pick) = best(&scores, |i| !(planner.excludes && near(i, &failed))) else {
                            // Every candidate excluded: the attempt fails, as the cell's planner gives up.
                            outcomes[p].push(false);
                            break;
                        };
                        if !planner.excludes && attempt == 1 {
                            let before = first_scores.as_ref().expect("the first attempt's scores");
                            let f = failed[0];
                            let subset = |want_near: bool| {
                                let idx: Vec<usize> = (0..n).filter(|&i| i != f && near(i, &failed) == want_near).collect();
                                let pairs = |sc: &[f32]| idx.iter().map(|&i| (sc[i], truth[i])).collect::<Vec<_>>();
                                Subset {
                                    count: idx.len(),
                                    successes: idx.iter().filter(|&&i| truth[i]).count(),
                                    auc_before: auc(&pairs(before)),
                                    auc_after: auc(&pairs(&scores)),
                                    mean_change: idx.iter().map(|&i| (scores[i] - before[i]) as f64).sum::<f64>() / idx.len().max(1) as f64,
                                }
                            };
                            after_failure[p] = Some(Reranking {
                                near: subset(true),
                                far: subset(false),
                                repeated: pick == f,
                                second_near: near(pick, &failed),
                            });
                        }
                        if attempt == 0 {
                            first_scores = Some(scores);
                        }
                        let success = truth[pick];
                        outcomes[p].push(success);
                        if success {
                            break;
                        }
                        failed.push(pick);
                        state.add_features(net, &f.narrow(0, pick, 1)?, &pose.narrow(0, pick, 1)?, &[false])?;
                    }
                }
                Ok(Some(SceneResult { outcomes, successes: truth.iter().filter(|&&t| t).count(), candidates: n, after_failure }))
            },
        )
        .collect();
    bar.finish_and_clear();
    let mut scenes = Vec::new();
    let mut per_object: Vec<Vec<usize>> = vec![vec![0; planners.len()]; chosen.len()];
    let mut empty = 0;
    for ((o, _), r) in jobs.iter().zip(results) {
        match r? {
            Some(sc) => {
                let k = chosen.iter().position(|c| c == o).expect("a chosen object");
                for (p, out) in sc.outcomes.iter().enumerate() {
                    per_object[k][p] += out.iter().any(|&x| x) as usize;
                }
                scenes.push(sc);
            }
            None => empty += 1,
        }
    }
    if scenes.is_empty() {
        bail!("no scene had a grasp candidate ({} scenes)", jobs.len());
    }
    let attempts_rate = |p: usize, k: usize| -> (usize, usize) {
        let reached: Vec<&SceneResult> = scenes.iter().filter(|sc| sc.outcomes[p].len() > k).collect();
        (reached.iter().filter(|sc| sc.outcomes[p][k]).count(), reached.len())
    };
    let within = |p: usize| scenes.iter().filter(|sc| sc.outcomes[p].iter().any(|&x| x)).count();
    let total = scenes.len() as f64;
    let rate = |(s, n): (usize, usize)| format!("{:.3} ({s} of {n})", s as f64 / n.max(1) as f64);
    let mut report_planners = Vec::new();
    let mut bars = Vec::new();
    let mut md = format!(
        "Regrasping in the same scene, {dataset} {:?} ({} objects x {} scenes, {} with no candidate; {} candidates, up to {} attempts, exclusion {} m, seed {}):\n\n| planner | {} | within {} attempts | within {}, paired by object against {} (points) |\n| --- |{} --- | --- |\n",
        a.split,
        chosen.len(),
        a.scenes,
        empty,
        a.candidates,
        a.attempts,
        a.exclusion_m,
        a.seed,
        (1..=a.attempts).map(|k| format!("attempt {k}")).collect::<Vec<_>>().join(" | "),
        a.attempts,
        a.attempts,
        names[dexnet],
        " --- |".repeat(a.attempts),
    );
    let base: Vec<usize> = per_object.iter().map(|o| o[reference]).collect();
    // What each ConDex's first failure did to its ranking, after the table.
    let mut reranking_md = String::new();
    for (p, planner) in planners.iter().enumerate() {
        let per_attempt: Vec<(usize, usize)> = (0..a.attempts).map(|k| attempts_rate(p, k)).collect();
        let w = within(p);
        let d = Paired::of(&per_object.iter().map(|o| o[p]).collect::<Vec<_>>(), &base, a.scenes);
        let paired = if p == reference {
            "".to_string()
        } else {
            format!(
                "{:+.1} ± {:.1} (better on {}, level {}, worse {})",
                100.0 * d.mean,
                100.0 * d.standard_error,
                d.better,
                d.level,
                d.worse
            )
        };
        println!(
            "{}: {}; within {} attempts {:.3}",
            planner.name,
            per_attempt.iter().enumerate().map(|(k, &r)| format!("attempt {} {}", k + 1, rate(r))).collect::<Vec<_>>().join(", "),
            a.attempts,
            w as f64 / total
        );
        md.push_str(&format!(
            "| {} | {} | {:.3} | {paired} |\n",
            planner.name,
            per_attempt.iter().map(|&r| rate(r)).collect::<Vec<_>>().join(" | "),
            w as f64 / total
        ));
        let mut v: Vec<f64> = per_attempt.iter().map(|(s, n)| *s as f64 / (*n).max(1) as f64).collect();
        v.push(w as f64 / total);
        bars.push((planner.name.clone(), v));
        let mut entry = json!({
            "name": planner.name,
            "checkpoint": paths[planner.model].display().to_string(),
            "method": models[planner.model].net.method.name(),
            "regrasps_away_from_failures": planner.excludes,
            "attempts": per_attempt.iter().map(|(s, n)| json!({ "successes": s, "tries": n })).collect::<Vec<_>>(),
            "within_attempts": w,
            "scenes": scenes.len(),
        });
        if p != reference {
            entry["within_attempts_vs_dexnet"] = json!({ "mean_difference": d.mean, "standard_error": d.standard_error, "objects_better": d.better, "objects_level": d.level, "objects_worse": d.worse });
        }
        if !planner.excludes {
            entry["after_first_failure"] = reranking_report(&scenes, p, a.exclusion_m, &mut reranking_md, &planner.name);
        }
        report_planners.push(entry);
    }
    md.push_str(&reranking_md);
    let oracle = scenes.iter().filter(|sc| sc.successes > 0).count();
    md.push_str(&format!(
        "\nCandidates that succeed: {:.3} of all; scenes with at least one: {oracle} of {}.\n",
        scenes.iter().map(|sc| sc.successes).sum::<usize>() as f64 / scenes.iter().map(|sc| sc.candidates).sum::<usize>() as f64,
        scenes.len()
    ));
    print!("{}", md.split_once("\n\n").map(|(_, rest)| rest).unwrap_or(&md));

    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let split = format!("{:?}", a.split).to_lowercase();
    let stem = format!("regrasp-{dataset}-{split}");
    let report = json!({
        "objects_dir": a.objects.display().to_string(),
        "dataset": dataset,
        "split": split,
        "objects": chosen.iter().map(|&i| set.objects[i].0.name.clone()).collect::<Vec<_>>(),
        "checkpoints": paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "scenes_per_object": a.scenes,
        "scenes_without_candidates": empty,
        "candidates": a.candidates,
        "attempts": a.attempts,
        "exclusion_m": a.exclusion_m,
        "seed": a.seed,
        "planners": report_planners,
        "scenes_with_a_successful_candidate": oracle,
    });
    let json_path = a.out.join(format!("{stem}.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", json_path.display()))?;
    let md_path = a.out.join(format!("{stem}.md"));
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    let png_path = a.out.join(format!("{stem}.png"));
    let mut groups: Vec<String> = (1..=a.attempts).map(|k| format!("attempt {k}")).collect();
    groups.push(format!("within {}", a.attempts));
    crate::plot::grasp_accuracy(
        &format!("regrasping in the same scene, {dataset} {} ({} scenes)", split.to_uppercase(), scenes.len()),
        &groups,
        &bars,
        &png_path,
    )?;
    println!("wrote {}, {} and {}", json_path.display(), md_path.display(), png_path.display());
    Ok(())
}

/// How planner `p`'s first failure moved its ranking, over the scenes where it failed first:
/// the Markdown rows go onto `md`, the figures are returned as JSON.
fn reranking_report(scenes: &[SceneResult], p: usize, radius_m: f64, md: &mut String, name: &str) -> serde_json::Value {
    let reranked: Vec<&Reranking> = scenes.iter().filter_map(|sc| sc.after_failure[p].as_ref()).collect();
    let mean_of = |f: &dyn Fn(&Reranking) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = reranked.iter().filter_map(|r| f(r)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let side = |s: fn(&Reranking) -> Subset| {
        let (count, successes) = reranked.iter().map(|r| s(r)).fold((0, 0), |(c, k), x| (c + x.count, k + x.successes));
        json!({
            "candidates": count,
            "success_rate": (count > 0).then(|| successes as f64 / count as f64),
            // Means over the scenes that have the figure; null where none has.
            "auc_before": mean_of(&|r| s(r).auc_before),
            "auc_after": mean_of(&|r| s(r).auc_after),
            "mean_score_change": mean_of(&|r| (s(r).count > 0).then_some(s(r).mean_change)),
        })
    };
    let (near, far) = (side(|r| r.near), side(|r| r.far));
    let repeated = reranked.iter().filter(|r| r.repeated).count();
    let second_near = reranked.iter().filter(|r| r.second_near).count();
    let figure = |v: &serde_json::Value, signed: bool| match v.as_f64() {
        Some(x) if signed => format!("{x:+.3}"),
        Some(x) => format!("{x:.3}"),
        None => "n/a".into(),
    };
    md.push_str(&format!(
        "\n{name}, after its first failure ({} scenes): its scores of the scene's other candidates with no context and with the failure as context (ROC AUC against the trial outcomes, a mean over the scenes with both outcomes; the score's change, a mean). Its second choice was the failed grasp itself in {repeated} scenes and within {radius_m} m of it in {second_near}.\n\n| candidates | count | succeed | AUC before | AUC after | score change |\n| --- | --- | --- | --- | --- | --- |\n",
        reranked.len()
    ));
    for (label, row) in [("within", &near), ("farther than", &far)] {
        md.push_str(&format!(
            "| {label} {radius_m} m of the failed grasp | {} | {} | {} | {} | {} |\n",
            row["candidates"],
            figure(&row["success_rate"], false),
            figure(&row["auc_before"], false),
            figure(&row["auc_after"], false),
            figure(&row["mean_score_change"], true)
        ));
    }
    json!({ "scenes": reranked.len(), "near": near, "far": far, "second_choice_repeats_failure": repeated, "second_choice_near_failure": second_near })
}

/// The highest-scoring allowed candidate (the lower index on a tie), if any is allowed.
fn best(scores: &[f32], allowed: impl Fn(usize) -> bool) -> Option<usize> {
    scores.iter().enumerate().filter(|(i, _)| allowed(*i)).max_by(|x, y| x.1.total_cmp(y.1).then(y.0.cmp(&x.0))).map(|(i, _)| i)
}

/// ROC AUC of scores against outcomes (ties count a half); `None` without both outcomes.
fn auc(pairs: &[(f32, bool)]) -> Option<f64> {
    let positives: Vec<f32> = pairs.iter().filter(|p| p.1).map(|p| p.0).collect();
    let negatives: Vec<f32> = pairs.iter().filter(|p| !p.1).map(|p| p.0).collect();
    if positives.is_empty() || negatives.is_empty() {
        return None;
    }
    let mut wins = 0.0;
    for &p in &positives {
        for &q in &negatives {
            wins += if p > q {
                1.0
            } else if p == q {
                0.5
            } else {
                0.0
            };
        }
    }
    Some(wins / (positives.len() * negatives.len()) as f64)
}

#[cfg(test)]
mod tests {
    use super::{auc, best};

    #[test]
    fn auc_counts_ordered_pairs_and_ties_as_halves() {
        assert_eq!(auc(&[(0.9, true), (0.1, false)]), Some(1.0));
        assert_eq!(auc(&[(0.1, true), (0.9, false)]), Some(0.0));
        // 2 positives x 2 negatives: (0.8 > 0.5, 0.8 > 0.3, 0.5 = 0.5, 0.5 > 0.3) = 3.5 of 4.
        assert_eq!(auc(&[(0.8, true), (0.5, true), (0.5, false), (0.3, false)]), Some(0.875));
        assert_eq!(auc(&[(0.8, true), (0.5, true)]), None);
        assert_eq!(auc(&[]), None);
    }

    #[test]
    fn best_takes_the_highest_allowed_score_and_the_lower_index_on_a_tie() {
        let s = [0.2, 0.9, 0.9, 0.5];
        assert_eq!(best(&s, |_| true), Some(1));
        assert_eq!(best(&s, |i| i != 1), Some(2));
        assert_eq!(best(&s, |i| i == 0 || i == 3), Some(3));
        assert_eq!(best(&s, |_| false), None);
    }
}
