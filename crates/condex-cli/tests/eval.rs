//! The paper's evaluation through the real `condex` binary, on a few objects with the shipped
//! checkpoints: the error rate vs context count for every method, and the grasp accuracy in
//! the physics simulator (every policy, the same scenes, deterministic), and clear errors.

mod common;
use common::{condex, text};
use serde_json::Value;
use std::path::Path;

const CHECKPOINTS: [&str; 4] = [
    "models/letters-condex.safetensors",
    "models/letters-igml.safetensors",
    "models/letters-dexnet.safetensors",
    "models/letters-dexnet-pretrained.safetensors",
];

fn run_ok(args: &[&str]) -> String {
    let out = condex(args);
    assert!(out.status.success(), "condex {args:?}: {}", text(&out));
    text(&out)
}

fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

#[test]
fn grasp_accuracy_runs_every_policy_on_the_same_scenes_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let objects = dir.path().join("objects");
    run_ok(&["objects", "generate", "--dataset", "letters", "--instances-per-category", "2", "--out", objects.to_str().unwrap()]);
    let eval = |out: &Path| {
        let mut args = vec![
            "eval",
            "grasp",
            "--objects",
            objects.to_str().unwrap(),
            "--split",
            "cc",
            "--count",
            "2",
            "--grasps",
            "3",
            "--out",
            out.to_str().unwrap(),
            "--checkpoint",
        ];
        args.extend(CHECKPOINTS);
        run_ok(&args)
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let printed = eval(&a);
    assert!(printed.contains("grasp accuracy"), "{printed}");
    eval(&b);
    let json = a.join("grasp-accuracy-letters-cc.json");
    assert_eq!(
        std::fs::read(&json).unwrap(),
        std::fs::read(b.join("grasp-accuracy-letters-cc.json")).unwrap(),
        "the same seed gives the same result"
    );
    assert!(a.join("grasp-accuracy-letters-cc.png").metadata().unwrap().len() > 1000, "the plot");
    let report = read_json(&json);
    let policies = report["policies"].as_array().unwrap();
    let names: Vec<&str> = policies.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "letters-condex (accumulated)",
            "letters-condex (random context)",
            "letters-igml",
            "letters-dexnet",
            "letters-dexnet-pretrained",
            "random"
        ]
    );
    // One object of each CC category, taken in turn.
    assert_eq!(report["objects"].as_array().unwrap().len(), 2);
    for p in policies {
        assert_eq!(p["grasps"], 6, "{p}");
        let acc = p["accuracy"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&acc), "{p}");
        assert_eq!(p["success_rate_by_grasp_number"].as_array().unwrap().len(), 3);
        let per_category = p["per_category"].as_object().unwrap();
        assert_eq!(per_category.keys().collect::<Vec<_>>(), ["G", "S"]);
        let successes: f64 = per_category.values().map(|c| c["accuracy"].as_f64().unwrap() * c["grasps"].as_f64().unwrap()).sum();
        assert!((successes - p["successes"].as_f64().unwrap()).abs() < 1e-9, "{p}");
    }

    // Bad input names what is wrong.
    let out = condex(&[
        "eval",
        "grasp",
        "--objects",
        objects.to_str().unwrap(),
        "--split",
        "cc",
        "--out",
        a.to_str().unwrap(),
        "--checkpoint",
        "models/no-such.safetensors",
    ]);
    assert!(!out.status.success() && text(&out).contains("models/no-such.safetensors"), "{}", text(&out));
    let out = condex(&[
        "eval",
        "grasp",
        "--objects",
        dir.path().join("nothing").to_str().unwrap(),
        "--split",
        "cc",
        "--out",
        a.to_str().unwrap(),
    ]);
    assert!(!out.status.success() && text(&out).contains("objects.json"), "{}", text(&out));
}

#[test]
fn error_rate_vs_context_for_every_method() {
    let dir = tempfile::tempdir().unwrap();
    let objects = dir.path().join("objects");
    let data = dir.path().join("trials");
    run_ok(&["objects", "generate", "--dataset", "letters", "--instances-per-category", "2", "--out", objects.to_str().unwrap()]);
    run_ok(&["collect", "--objects", objects.to_str().unwrap(), "--out", data.to_str().unwrap()]);
    let out = dir.path().join("eval");
    let mut args =
        vec!["eval", "--data", data.to_str().unwrap(), "--split", "cc", "--out", out.to_str().unwrap(), "--draws", "2", "--checkpoint"];
    args.extend(CHECKPOINTS);
    run_ok(&args);
    let report = read_json(&out.join("error-vs-context-letters-cc.json"));
    let methods = report["methods"].as_array().unwrap();
    assert_eq!(methods.iter().map(|m| m["method"].as_str().unwrap()).collect::<Vec<_>>(), ["condex", "igml", "dexnet", "dexnet"]);
    for m in methods {
        let curve = m["error_rate"].as_array().unwrap();
        assert_eq!(curve.len(), 21, "context counts 0..=20");
        assert!(curve.iter().all(|e| (0.0..=1.0).contains(&e.as_f64().unwrap())), "{m}");
    }
    assert!(out.join("error-vs-context-letters-cc.png").exists());

    // The same trials beside the hidden physics each grasp met (`eval ceiling`).
    let ceiling = |seed: &str| {
        let out = dir.path().join(format!("ceiling-{seed}"));
        let args = [
            "eval",
            "ceiling",
            "--data",
            data.to_str().unwrap(),
            "--objects",
            objects.to_str().unwrap(),
            "--split",
            "cc",
            "--out",
            out.to_str().unwrap(),
            "--context",
            "5",
            "--verify-every",
            "1",
            "--perturb-m",
            "0.002",
            "--seed",
            seed,
            "--checkpoint",
            CHECKPOINTS[0],
            CHECKPOINTS[2],
        ];
        let printed = run_ok(&args);
        assert!(printed.contains("reproduced their recorded outcome") && printed.contains("grasp center moved 2.000 mm"), "{printed}");
        let csv = std::fs::read_to_string(out.join("ceiling-letters-cc.csv")).unwrap();
        let mut lines = csv.lines();
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        let rows: Vec<Vec<String>> = lines.map(|l| l.split(',').map(String::from).collect()).collect();
        (header, rows, read_json(&out.join("ceiling-letters-cc.json")))
    };
    let (header, rows, summary) = ceiling("0");
    let col = |name: &str| header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    let objects_n = summary["objects"].as_u64().unwrap() as usize;
    assert_eq!(objects_n, 4, "two S and two G: {summary}");
    assert_eq!(rows.len(), 4 * 30, "a row per trial");
    // Every trial re-run unmoved, and moved 2 mm.
    assert_eq!(summary["rerun"]["trials"], 4 * 30, "{summary}");
    assert_eq!(summary["moved_grasps"][0]["trials"], 4 * 30, "{summary}");
    let manifest = read_json(&objects.join("objects.json"));
    for object_rows in rows.chunks(30) {
        let labels: Vec<u32> = object_rows.iter().map(|r| r[col("label")].parse().unwrap()).collect();
        let positives: u32 = labels.iter().sum();
        let index: usize = object_rows[0][col("object")].parse().unwrap();
        let mass_kg = manifest["objects"][index]["total_mass_kg"].as_f64().unwrap();
        for (i, (r, &label)) in object_rows.iter().zip(&labels).enumerate() {
            assert_eq!(r.len(), header.len());
            // The 5 context rows come first and carry no prediction; the others one per checkpoint.
            let is_context = r[col("context")] == "1";
            assert_eq!(is_context, i < 5, "row {i} of object {index}");
            for p in ["p_letters_condex", "p_letters_dexnet"] {
                let v = &r[col(p)];
                assert!(if is_context { v.is_empty() } else { (0.0..=1.0).contains(&v.parse::<f64>().unwrap()) }, "{p} = {v:?}");
            }
            let others: f64 = r[col("object_rate_others")].parse().unwrap();
            assert!((others - (positives - label) as f64 / 29.0).abs() < 1e-3);
            // The settled object's mass is the object file's; each finger lands on or next to a
            // part whose friction the config's range holds.
            let m: f64 = r[col("mass_kg")].parse().unwrap();
            assert!((m - mass_kg).abs() < 2e-5 + 1e-3 * mass_kg, "{m} kg against objects.json's {mass_kg} kg");
            for f in ["friction_1", "friction_2"] {
                assert!((0.05..=1.5).contains(&r[col(f)].parse::<f64>().unwrap()), "{f} in {r:?}");
            }
            for d in ["contact_distance_1_m", "contact_distance_2_m"] {
                assert!(r[col(d)].parse::<f64>().unwrap() < 0.01, "{d} in {r:?}");
            }
        }
    }
    // Another seed draws other contexts, but DexNet ignores the context: its prediction for each
    // (object, trial) is the same, which it is only if every prediction sits on its own row.
    let (_, rows_1, _) = ceiling("1");
    let key = |r: &Vec<String>| (r[col("object")].clone(), r[col("trial")].clone());
    let dexnet_0: std::collections::HashMap<_, _> =
        rows.iter().filter(|r| r[col("context")] == "0").map(|r| (key(r), r[col("p_letters_dexnet")].clone())).collect();
    let mut compared = 0;
    for r in rows_1.iter().filter(|r| r[col("context")] == "0") {
        if let Some(p) = dexnet_0.get(&key(r)) {
            assert_eq!(p, &r[col("p_letters_dexnet")], "trial {:?}", key(r));
            compared += 1;
        }
    }
    assert!(compared > 0 && compared < 4 * 25, "the two seeds' contexts differ: {compared} target trials in common");
    let out = condex(&[
        "eval",
        "ceiling",
        "--data",
        data.to_str().unwrap(),
        "--objects",
        objects.to_str().unwrap(),
        "--split",
        "cc",
        "--out",
        dir.path().to_str().unwrap(),
        "--context",
        "0",
    ]);
    assert!(!out.status.success() && text(&out).contains("--context must be at least 1"), "{}", text(&out));
    // Another object set than the trials were collected on is named, not silently used.
    let others = dir.path().join("other-objects");
    run_ok(&[
        "objects",
        "generate",
        "--dataset",
        "letters",
        "--instances-per-category",
        "2",
        "--seed",
        "3",
        "--out",
        others.to_str().unwrap(),
    ]);
    let out = condex(&[
        "eval",
        "ceiling",
        "--data",
        data.to_str().unwrap(),
        "--objects",
        others.to_str().unwrap(),
        "--split",
        "cc",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success() && text(&out).contains("another object set") && text(&out).contains("other-objects"), "{}", text(&out));

    // Neither form of the command without its inputs.
    let out = condex(&["eval", "--split", "cc"]);
    assert!(!out.status.success() && text(&out).contains("--data"), "{}", text(&out));
}

#[test]
fn regrasp_eval_compares_condex_and_dexnet_in_the_same_scenes_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let objects = dir.path().join("objects");
    run_ok(&["objects", "generate", "--dataset", "letters", "--instances-per-category", "2", "--out", objects.to_str().unwrap()]);
    let eval = |out: &Path| {
        let args = [
            "eval",
            "regrasp",
            "--objects",
            objects.to_str().unwrap(),
            "--count",
            "2",
            "--scenes",
            "3",
            "--candidates",
            "40",
            "--out",
            out.to_str().unwrap(),
        ];
        run_ok(&args)
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let printed = eval(&a);
    assert!(printed.contains("within 3 attempts"), "{printed}");
    eval(&b);
    let json = a.join("regrasp-letters-cc.json");
    assert_eq!(
        std::fs::read(&json).unwrap(),
        std::fs::read(b.join("regrasp-letters-cc.json")).unwrap(),
        "the same seed gives the same result"
    );
    assert!(a.join("regrasp-letters-cc.png").metadata().unwrap().len() > 1000, "the plot");
    assert!(a.join("regrasp-letters-cc.md").exists());
    let report = read_json(&json);
    let checkpoints = report["checkpoints"].as_array().unwrap();
    assert_eq!(checkpoints.len(), 3, "the shipped ConDex checkpoints and DexNet: {checkpoints:?}");
    let planners = report["planners"].as_array().unwrap();
    let names: Vec<&str> = planners.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "letters-condex",
            "letters-condex-attentive",
            "letters-dexnet (regrasps away from its failures)",
            "letters-condex, regrasps away from its failures too (diagnostic)",
            "letters-condex-attentive, regrasps away from its failures too (diagnostic)",
        ]
    );
    for p in planners {
        let attempts = p["attempts"].as_array().unwrap();
        assert_eq!(attempts.len(), 3, "{p}");
        // Every scene has a first attempt; a later one only follows a failure.
        let tries: Vec<u64> = attempts.iter().map(|t| t["tries"].as_u64().unwrap()).collect();
        let successes: Vec<u64> = attempts.iter().map(|t| t["successes"].as_u64().unwrap()).collect();
        assert_eq!(tries[0], p["scenes"].as_u64().unwrap(), "{p}");
        assert!(tries[1] <= tries[0] - successes[0] && tries[2] <= tries[1] - successes[1], "{p}");
        assert_eq!(p["within_attempts"].as_u64().unwrap(), successes.iter().sum::<u64>(), "{p}");
    }
    // After a failure the attentive ConDex (the cell's default) never chooses the failed
    // grasp again; here it fails first in 2 of the 6 scenes (deterministic).
    let attentive = &planners[1]["after_first_failure"];
    assert!(attentive["scenes"].as_u64().unwrap() > 0, "{attentive}");
    assert_eq!(attentive["second_choice_repeats_failure"], 0, "{attentive}");
    // A ConDex and its diagnostic (the same network with DexNet's rule) choose the same first grasp.
    assert_eq!(planners[0]["attempts"][0], planners[3]["attempts"][0]);
    assert_eq!(planners[1]["attempts"][0], planners[4]["attempts"][0]);

    // A checkpoint of another method is an error that says what is wanted.
    let out = condex(&[
        "eval",
        "regrasp",
        "--objects",
        objects.to_str().unwrap(),
        "--out",
        a.to_str().unwrap(),
        "--checkpoint",
        "models/letters-dexnet.safetensors",
        "models/letters-igml.safetensors",
    ]);
    assert!(!out.status.success() && text(&out).contains("ConDex checkpoints with one DexNet"), "{}", text(&out));
}
