//! The data pipeline through the real `condex` binary: object generation is deterministic,
//! a collection killed with SIGKILL resumes and ends byte-identical to an uninterrupted one,
//! damaged shards are redone, and bad input is a clear error with a non-zero exit.

mod common;
use common::{condex, text};
use std::path::Path;
use std::time::{Duration, Instant};

fn generate(dir: &Path, dataset: &str, per_category: u32, seed: u64) {
    common::generate_objects(dir, dataset, per_category, seed);
}

fn shards(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir.join("shards"))
        .unwrap()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn objects_generate_is_deterministic_for_both_datasets() {
    let tmp = tempfile::tempdir().unwrap();
    for dataset in ["letters", "bottles"] {
        let (a, b) = (tmp.path().join(format!("{dataset}-a")), tmp.path().join(format!("{dataset}-b")));
        generate(&a, dataset, 2, 9);
        generate(&b, dataset, 2, 9);
        let manifest = std::fs::read(a.join("objects.json")).unwrap();
        assert_eq!(manifest, std::fs::read(b.join("objects.json")).unwrap());
        let m: serde_json::Value = serde_json::from_slice(&manifest).unwrap();
        let objects = m["objects"].as_array().unwrap();
        assert_eq!(objects.len(), if dataset == "letters" { 20 } else { 16 });
        for o in objects {
            let file = o["file"].as_str().unwrap();
            assert_eq!(std::fs::read(a.join(file)).unwrap(), std::fs::read(b.join(file)).unwrap(), "{file}");
            assert!(o["parts"].as_array().unwrap().iter().all(|p| p["friction"].is_number() && p["mass_kg"].is_number()));
        }
    }
}

#[test]
fn a_killed_collection_resumes_to_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let objects = tmp.path().join("objects");
    generate(&objects, "letters", 2, 4); // 20 objects: shards of 16 + 4
    let (whole, killed) = (tmp.path().join("whole"), tmp.path().join("killed"));
    let args = |out: &Path| {
        vec![
            "collect".to_string(),
            "--objects".into(),
            objects.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--jobs".into(),
            "1".into(),
            "--trials-per-object".into(),
            "10".into(),
            "--sensitivity-every".into(),
            "5".into(),
        ]
    };
    let out = common::command().args(args(&whole)).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));

    // Kill -9 once the first shard is on disk, then resume.
    let mut child = common::command().args(args(&killed)).spawn().unwrap();
    let first = killed.join("shards/shard-00000.safetensors");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !first.exists() && Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill(); // SIGKILL
    child.wait().unwrap();
    assert!(first.exists(), "the first shard was written before the kill");
    assert!(!killed.join("manifest.json").exists() || shards(&killed).len() == 2);
    let resumed = common::command().args(args(&killed)).env("RUST_LOG", "info").output().unwrap();
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert_eq!(shards(&whole), shards(&killed), "resumed collection differs from an uninterrupted one");
    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(killed.join("manifest.json")).unwrap()).unwrap();
    let indices: Vec<u64> = manifest["objects"].as_array().unwrap().iter().map(|o| o["index"].as_u64().unwrap()).collect();
    assert_eq!(indices, (0..20).collect::<Vec<_>>(), "every object once, nothing duplicated or lost");
    assert_eq!(manifest["total_rows"], 200);

    // A damaged shard is collected again on the next run, to the same bytes.
    let second = killed.join("shards/shard-00001.safetensors");
    let good = std::fs::read(&second).unwrap();
    std::fs::write(&second, &good[..good.len() / 3]).unwrap();
    let again = common::command().args(args(&killed)).output().unwrap();
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(std::fs::read(&second).unwrap(), good);
    // One flipped bit in a finished shard: `dataset stats` refuses it, naming the file, and
    // the next collection redoes it (saying why) to the same bytes.
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    std::fs::write(&second, &flipped).unwrap();
    let refused = condex(&["dataset", "stats", killed.to_str().unwrap()]);
    assert!(!refused.status.success() && text(&refused).contains("shard-00001"), "{}", text(&refused));
    let again = common::command().args(args(&killed)).env("RUST_LOG", "info").output().unwrap();
    assert!(again.status.success(), "{}", text(&again));
    assert!(text(&again).contains("shard-00001") && text(&again).contains("collecting that shard again"), "{}", text(&again));
    assert_eq!(std::fs::read(&second).unwrap(), good);

    // Stats: the figures, one a line, plus JSON and a PNG.
    let stats = condex(&["dataset", "stats", killed.to_str().unwrap()]);
    let s = text(&stats);
    assert!(stats.status.success(), "{s}");
    assert!(s.contains("positive rate: 0.") && s.contains("physics sensitivity"), "{s}");
    let png = std::fs::read(killed.join("stats.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(killed.join("stats.json")).unwrap()).unwrap();
    assert_eq!(json["trials"], 200);
    assert_eq!(json["sensitivity_objects"], 4);
    // What one trial says about the object's other grasps, by distance: every ordered pair of
    // an object's trials once, after a failure or after a success.
    assert!(s.contains("outcome locality (") && s.contains("from a failed grasp: 0-1 cm "), "{s}");
    let pairs: u64 = json["locality"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|l| {
            ["after_failure", "after_success"].map(|k| l[k].as_array().unwrap().iter().map(|b| b["count"].as_u64().unwrap()).sum::<u64>())
        })
        .sum();
    assert_eq!(json["objects_with_fewer_trials"], 0);
    assert_eq!(pairs, 200 * 9, "20 objects of 10 trials: 10 x 9 ordered pairs each");

    // Resuming into the same directory with other parameters is refused.
    let mut other = args(&killed);
    other[8] = "12".into();
    let refused = common::command().args(&other).output().unwrap();
    assert!(!refused.status.success());
    assert!(text(&refused).contains("trials_per_object"), "{}", text(&refused));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let objects = tmp.path().join("objects");
    generate(&objects, "letters", 1, 1);
    let out_dir = tmp.path().join("trials");
    let collect =
        |objects: &Path| condex(&["collect", "--objects", objects.to_str().unwrap(), "--out", out_dir.to_str().unwrap(), "--jobs", "1"]);
    // A damaged URDF: the file, element and field are named.
    let urdf = objects.join("L/letters-L-0000.urdf");
    let good = std::fs::read_to_string(&urdf).unwrap();
    std::fs::write(&urdf, good.replacen("<mass value=\"", "<mass value=\"heavy", 1)).unwrap();
    let out = collect(&objects);
    let msg = text(&out);
    assert!(!out.status.success());
    assert!(msg.contains("letters-L-0000.urdf") && msg.contains("<mass>") && msg.contains("value"), "{msg}");
    std::fs::write(&urdf, good).unwrap();

    // No object set at all.
    let out = collect(&tmp.path().join("nothing-here"));
    assert!(!out.status.success());
    assert!(text(&out).contains("objects.json") && text(&out).contains("condex objects generate"), "{}", text(&out));

    // A config with a bad value or an unknown field names it.
    let cfg = tmp.path().join("sim.toml");
    let base = std::fs::read_to_string(common::repo("config/sim.toml")).unwrap();
    std::fs::write(&cfg, base.replace("rate_hz = 240.0", "rate_hz = -1.0")).unwrap();
    let out = condex(&[
        "objects",
        "generate",
        "--dataset",
        "letters",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(text(&out).contains("sim.toml") && text(&out).contains("physics.rate_hz"), "{}", text(&out));
    std::fs::write(&cfg, base.replace("[gripper]", "[gripper]\nfinger_colour = \"red\"")).unwrap();
    let out = condex(&[
        "objects",
        "generate",
        "--dataset",
        "letters",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(text(&out).contains("finger_colour"), "{}", text(&out));

    // A bad calibration file names the field.
    let cal = tmp.path().join("camera.toml");
    std::fs::write(
        &cal,
        std::fs::read_to_string(common::repo("calibration/sim_camera.toml")).unwrap().replace("fx = 615.0", "fx = -615.0"),
    )
    .unwrap();
    let out = condex(&[
        "collect",
        "--objects",
        objects.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(text(&out).contains("camera.toml") && text(&out).contains("intrinsics.fx"), "{}", text(&out));

    // Stats of something that is not a finished collection.
    let out = condex(&["dataset", "stats", tmp.path().to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("manifest.json"), "{}", text(&out));
}
