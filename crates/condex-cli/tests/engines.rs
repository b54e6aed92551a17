//! The engine seam through the real `condex` binary: `eval engines` relabels a collection
//! in another engine and reports agreement and transfer; a build without MuJoCo says how to
//! get it before any work starts; with the `mujoco` feature, a MuJoCo collection is
//! resumable and deterministic like a rapier one, and a file MuJoCo refuses is named.

mod common;
use common::{condex, text};
use std::path::Path;

fn generate(dir: &Path, dataset: &str, per_category: u32) {
    common::generate_objects(dir, dataset, per_category, 4);
}

fn collect(objects: &Path, out: &Path, engine: &str) -> std::process::Output {
    condex(&[
        "collect",
        "--objects",
        objects.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "1",
        "--trials-per-object",
        "10",
        "--sensitivity-every",
        "5",
        "--engine",
        engine,
    ])
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// `eval engines` on a small Letters collection, relabeled in `engine`: its report and the
/// relabeled dataset.
fn eval_engines(engine: &str) -> (serde_json::Value, String) {
    let tmp = tempfile::tempdir().unwrap();
    let objects = tmp.path().join("objects");
    generate(&objects, "letters", 2); // 20 objects, 4 of them CC
    let trials = tmp.path().join("trials");
    let out = collect(&objects, &trials, "rapier");
    assert!(out.status.success(), "{}", text(&out));
    let report_dir = tmp.path().join("report");
    let args = [
        "eval",
        "engines",
        "--data",
        trials.to_str().unwrap(),
        "--engine",
        engine,
        "--out",
        report_dir.to_str().unwrap(),
        "--max-context",
        "5",
        "--draws",
        "2",
        "--jobs",
        "1",
        "--checkpoint",
        "models/letters-condex.safetensors",
        "models/letters-dexnet.safetensors",
    ];
    let first = condex(&args);
    assert!(first.status.success(), "{}", text(&first));
    assert!(text(&first).contains("relabeled 200 trials"), "{}", text(&first));
    let relabeled = tmp.path().join(format!("trials-{engine}"));
    let run = json(&relabeled.join("run.json"));
    assert_eq!(run["engine"], engine);
    // Run again: the relabeled dataset is complete, so nothing runs again and the report is
    // the same.
    let report_path = report_dir.join("engines-letters-cc.json");
    let report = json(&report_path);
    let second = condex(&args);
    assert!(second.status.success() && !text(&second).contains("relabeled "), "{}", text(&second));
    assert_eq!(json(&report_path), report);
    let md = std::fs::read_to_string(report_dir.join("engines-letters-cc.md")).unwrap();
    let png = std::fs::read(report_dir.join("engines-letters-cc.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // The relabeled dataset is a dataset like any other.
    let stats = condex(&["dataset", "stats", relabeled.to_str().unwrap()]);
    assert!(stats.status.success(), "{}", text(&stats));
    (report, md)
}

#[test]
fn rapier_relabeling_its_own_collection_agrees_with_itself() {
    let (report, md) = eval_engines("rapier");
    let all = &report["agreement_all_objects"];
    assert_eq!(all["trials"], 200);
    // The stored grasps are f32: a replay can land a grasp a few nanometers off. Nearly every
    // label stays.
    let agreement = all["label_agreement"].as_f64().unwrap();
    assert!(agreement >= 0.95, "{agreement}");
    let rates = &all["positive_rate"];
    assert!(rates["rapier"].is_number() && rates["rapier-replayed"].is_number(), "{rates}");
    assert_eq!(report["rapier_with_itself_from_stored_grasps"]["trials"], 40);
    let methods = report["transfer"]["methods"].as_array().unwrap();
    assert_eq!(methods.len(), 2);
    assert_eq!(report["transfer"]["dexnet"], "letters-dexnet");
    let condex = &methods[0]["at"][0];
    for key in ["rapier", "gap", "gap_se", "gap_closed_vs_dexnet", "gap_closed_vs_dexnet_se"] {
        assert!(condex[key].is_number(), "{key}: {condex}");
    }
    assert!(md.contains("per-grasp label agreement") && md.contains("closed vs DexNet"), "{md}");
}

/// PyBullet runs the same Letters grasps through `scripts/pybullet/trials.py` (installed by
/// `scripts/pybullet/setup.sh` into `$CONDEX_PYBULLET_DIR`, default target/pybullet, as CI
/// does). Outside CI its absence skips the test (said on stderr); in CI it fails it.
#[test]
fn bench_sim_runs_the_same_grasps_in_pybullet() {
    let dir = std::env::var_os("CONDEX_PYBULLET_DIR").map(std::path::PathBuf::from).unwrap_or_else(|| common::repo("target/pybullet"));
    let python = dir.join("venv/bin/python");
    if !python.exists() {
        assert!(std::env::var_os("CI").is_none(), "PyBullet is not installed in {}: .ci/run runs scripts/pybullet/setup.sh", dir.display());
        eprintln!("SKIPPED: PyBullet is not installed in {} (run scripts/pybullet/setup.sh)", dir.display());
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bench.json");
    let run = condex(&[
        "bench",
        "sim",
        "--objects",
        "2",
        "--engine",
        "rapier",
        "--pybullet",
        python.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run));
    let j = json(&out);
    assert_eq!(j["pybullet"]["trials"], j["rapier"]["trials"], "{j}");
    assert!(j["pybullet"]["trial"]["value"].as_f64().unwrap() > 0.0, "{j}");
    let agree = j["label_agreement_rapier_pybullet"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&agree), "{j}");
    // Bottles are MJCF: PyBullet is refused for them, saying why.
    let refused = condex(&["bench", "sim", "--dataset", "bottles", "--pybullet", python.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!refused.status.success() && text(&refused).contains("Letters only"), "{}", text(&refused));
}

#[cfg(not(feature = "mujoco"))]
#[test]
fn a_build_without_mujoco_says_how_to_build_it_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let objects = tmp.path().join("objects");
    generate(&objects, "bottles", 1);
    let out_dir = tmp.path().join("trials");
    let out = collect(&objects, &out_dir, "mujoco");
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(t.contains("--features mujoco") && t.contains("MUJOCO_DYNAMIC_LINK_DIR"), "{t}");
    assert!(!out_dir.exists(), "nothing was written: {t}");
    let bench = condex(&["bench", "sim", "--engine", "mujoco", "--objects", "1", "--out", tmp.path().join("b.json").to_str().unwrap()]);
    assert!(!bench.status.success() && text(&bench).contains("MUJOCO_DYNAMIC_LINK_DIR"), "{}", text(&bench));
}

#[cfg(feature = "mujoco")]
mod mujoco {
    use super::*;

    #[test]
    fn a_mujoco_collection_is_deterministic_resumable_and_recorded() {
        let tmp = tempfile::tempdir().unwrap();
        let objects = tmp.path().join("objects");
        generate(&objects, "bottles", 3); // 24 objects: shards of 16 + 8
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let out = collect(&objects, &a, "mujoco");
        assert!(out.status.success(), "{}", text(&out));
        assert!(text(&out).contains("mujoco"), "{}", text(&out));
        // Another run, with its second shard removed and its first damaged: redone to the
        // same bytes.
        let out = collect(&objects, &b, "mujoco");
        assert!(out.status.success(), "{}", text(&out));
        std::fs::remove_file(b.join("shards/shard-00001.safetensors")).unwrap();
        let first = b.join("shards/shard-00000.safetensors");
        let good = std::fs::read(&first).unwrap();
        std::fs::write(&first, &good[..good.len() / 2]).unwrap();
        std::fs::remove_file(b.join("manifest.json")).unwrap();
        let out = collect(&objects, &b, "mujoco");
        assert!(out.status.success(), "{}", text(&out));
        for shard in ["shard-00000.safetensors", "shard-00001.safetensors"] {
            assert_eq!(
                std::fs::read(a.join("shards").join(shard)).unwrap(),
                std::fs::read(b.join("shards").join(shard)).unwrap(),
                "{shard}"
            );
        }
        let manifest = json(&b.join("manifest.json"));
        assert_eq!(manifest["run"]["engine"], "mujoco");
        assert_eq!(manifest["total_rows"], 240);
        let positives: u64 = manifest["objects"].as_array().unwrap().iter().map(|o| o["positives"].as_u64().unwrap()).sum();
        assert!(positives > 24 && positives < 216, "a MuJoCo bottle collection has successes and failures: {positives} of 240");
        // Resuming a MuJoCo run as a rapier one is refused, naming the engine.
        let refused = collect(&objects, &b, "rapier");
        assert!(!refused.status.success() && text(&refused).contains("engine"), "{}", text(&refused));
    }

    #[test]
    fn letters_collect_in_mujoco_from_their_urdf_checked_by_mujoco() {
        let tmp = tempfile::tempdir().unwrap();
        let objects = tmp.path().join("objects");
        generate(&objects, "letters", 1);
        let out_dir = tmp.path().join("trials");
        let out = collect(&objects, &out_dir, "mujoco");
        assert!(out.status.success(), "{}", text(&out));
        let manifest = json(&out_dir.join("manifest.json"));
        assert_eq!(manifest["run"]["engine"], "mujoco");
        assert_eq!(manifest["objects"].as_array().unwrap().len(), 10);
    }

    #[test]
    fn an_mjcf_mujoco_refuses_is_named_with_its_line() {
        let tmp = tempfile::tempdir().unwrap();
        let objects = tmp.path().join("objects");
        generate(&objects, "bottles", 1);
        let manifest = json(&objects.join("objects.json"));
        let file = objects.join(manifest["objects"][2]["file"].as_str().unwrap());
        let text_before = std::fs::read_to_string(&file).unwrap();
        // condex's own reader takes it (it reads what it needs); MuJoCo's schema does not.
        std::fs::write(&file, text_before.replacen("<freejoint name=\"root\"/>", "<freejoint name=\"root\" wobble=\"1\"/>", 1)).unwrap();
        let out_dir = tmp.path().join("trials");
        let out = collect(&objects, &out_dir, "mujoco");
        let t = text(&out);
        assert!(!out.status.success(), "{t}");
        assert!(t.contains(file.to_str().unwrap()) && t.contains("MuJoCo refused it") && t.contains("wobble") && t.contains("line"), "{t}");
    }

    #[test]
    fn mujoco_relabels_a_rapier_collection_and_the_report_compares_them() {
        let (report, md) = eval_engines("mujoco");
        let all = &report["agreement_all_objects"];
        assert_eq!(all["trials"], 200);
        let agreement = all["label_agreement"].as_f64().unwrap();
        assert!((0.5..=1.0).contains(&agreement), "{agreement}");
        assert!(report["engines"]["mujoco"].as_str().unwrap().contains("3.17.0"));
        assert!(md.contains("| mujoco positive rate |"), "{md}");
    }

    #[test]
    fn bench_sim_measures_both_engines_side_by_side() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("bench.json");
        let run = condex(&["bench", "sim", "--objects", "2", "--dataset", "bottles", "--out", out.to_str().unwrap()]);
        assert!(run.status.success(), "{}", text(&run));
        let j = json(&out);
        for engine in ["rapier", "mujoco"] {
            assert!(j[engine]["trial"]["value"].as_f64().unwrap() > 0.0, "{j}");
        }
    }
}
