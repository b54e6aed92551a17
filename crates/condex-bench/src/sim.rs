//! `condex bench sim`: grasp trials per second per core for the full trial protocol (place,
//! close, lift, hold, shake), and the cost of the rest of collection (settling, rendering a
//! 640x480 depth frame, antipodal sampling), on each physics engine in one run: the same
//! objects and the same grasps (sampled once, on the object as rapier settles it) on each,
//! and with `--pybullet` the same Letters grasps in PyBullet (`scripts/pybullet/trials.py`).
//! One thread; one figure a line; JSON beside.

use anyhow::Result;
use condex_grasp::WorldGrasp;
use condex_sim::collect::Collector;
use condex_sim::render::{Mesh, render_depth};
use condex_sim::trial::{GraspFrame, obstacle_refs, obstacles};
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
    /// Also run the Letters grasps in PyBullet, through this Python
    /// (`scripts/pybullet/setup.sh` installs one at target/pybullet/venv/bin/python).
    #[arg(long)]
    pub pybullet: Option<PathBuf>,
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
    if a.pybullet.is_some() && a.dataset != DatasetKind::Letters {
        anyhow::bail!("--pybullet runs Letters only: PyBullet reads their URDF; its MJCF reader takes no per-geom density");
    }
    let categories = match a.dataset {
        DatasetKind::Letters => config.letters.categories.len(),
        DatasetKind::Bottles => condex_sim::bottles::SHAPES.len(),
    };
    let per_category = a.objects.div_ceil(categories as u32).max(1);
    let mut set = objects::generate(a.dataset, false, Some(per_category), 7, &config);
    set.truncate(a.objects.max(1) as usize);
    let objects: Vec<ObjectModel> = set.into_iter().map(|(o, _)| o).collect();
    let (scenes, mut common) = scenes(&config, &objects)?;
    println!("{} {} objects, {} grasps:", objects.len(), a.dataset.name(), scenes.iter().map(|s| s.grasps.len()).sum::<usize>());
    for (name, value, unit) in &common {
        println!("  {name}: {value:.3} {unit}");
    }
    let mut out = serde_json::Map::new();
    for (name, value, unit) in common.drain(..) {
        out.insert(name.into(), json!({ "value": value, "unit": unit }));
    }
    let mut labels: Vec<(String, Vec<bool>)> = Vec::new();
    for engine in engines {
        println!("{engine}:");
        let (figures, successes) = match engine {
            Engine::Rapier => measure(condex_sim::GraspSimulator::new(&config), &objects, &scenes)?,
            #[cfg(feature = "mujoco")]
            Engine::Mujoco => measure(condex_sim::mujoco::MujocoSimulator::new(&config)?, &objects, &scenes)?,
            #[cfg(not(feature = "mujoco"))]
            Engine::Mujoco => unreachable!("Engine::check refuses an engine this build lacks"),
        };
        out.insert(engine.name().into(), serde_json::Value::Object(figures));
        labels.push((engine.name().into(), successes));
    }
    if let Some(python) = &a.pybullet {
        println!("pybullet:");
        let (figures, successes) = pybullet(python, &config, &objects, &scenes)?;
        out.insert("pybullet".into(), serde_json::Value::Object(figures));
        labels.push(("pybullet".into(), successes));
    }
    // Every pair of engines' labels on the same grasps.
    for (i, (a_name, a_labels)) in labels.iter().enumerate() {
        for (b_name, b_labels) in &labels[i + 1..] {
            let agree = a_labels.iter().zip(b_labels).filter(|(x, y)| x == y).count() as f64 / a_labels.len().max(1) as f64;
            println!("labels agree, {a_name} and {b_name}: {agree:.3}");
            out.insert(format!("label_agreement_{a_name}_{b_name}"), json!(agree));
        }
    }
    out.insert("dataset".into(), json!(a.dataset.name()));
    out.insert("objects".into(), json!(objects.len()));
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&out)? + "\n").map_err(|e| anyhow::anyhow!("writing {}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// One object's scene: where it is placed and the grasps every engine runs on it.
struct Scene {
    placement: nalgebra::Isometry3<f64>,
    /// The sampler's candidates that pass the approach check (the check is geometry, the
    /// same in every engine), at most the collection's trials an object.
    grasps: Vec<WorldGrasp>,
}

type Figures = Vec<(&'static str, f64, &'static str)>;

/// Renders and samples each object once, as collection does, on the object as rapier
/// settles it: the scenes, and the cost of rendering and sampling.
fn scenes(config: &SimConfig, objects: &[ObjectModel]) -> Result<(Vec<Scene>, Figures)> {
    let calibration = condex_camera::CameraCalibration::sim_default();
    let mut rapier = condex_sim::GraspSimulator::new(config);
    let (mut render_s, mut sample_s) = (vec![], vec![]);
    let mut out = Vec::with_capacity(objects.len());
    for object in objects {
        let placement = Collector::placement(object);
        let settled = rapier.settle(object, &placement);
        let mesh = Mesh::of_object(object).transformed(&settled.world_from_object);
        let obstacles = obstacles(object, &settled.world_from_object);
        let world_from_camera = condex_camera::CameraCalibration::looking_down(0.6);
        let t = Instant::now();
        let depth = render_depth(&calibration.intrinsics, &world_from_camera, &[&mesh]);
        render_s.push(t.elapsed().as_secs_f64());
        let mut rng = condex_sim::seeds::rng_for(object.seed, &["bench"]);
        let t = Instant::now();
        let candidates =
            condex_grasp::sample_antipodal(&depth, &calibration.intrinsics, &config.sampler, Some(&config.gripper.footprint()), &mut rng);
        sample_s.push(t.elapsed().as_secs_f64());
        let grasps = candidates
            .iter()
            .map(|g| g.to_world(&calibration.intrinsics, &world_from_camera))
            .filter(|w| !GraspFrame::new(&config.gripper, w).approach_collides(&config.gripper, w, &obstacle_refs(&obstacles)))
            .take(config.collection.trials_per_object as usize)
            .collect();
        out.push(Scene { placement, grasps });
    }
    for v in [&mut render_s, &mut sample_s] {
        v.sort_by(f64::total_cmp);
    }
    Ok((
        out,
        vec![
            ("render_640x480_p50", percentile(&render_s, 0.5) * 1e3, "ms"),
            ("render_640x480_p99", percentile(&render_s, 0.99) * 1e3, "ms"),
            ("sample_p50", percentile(&sample_s, 0.5) * 1e3, "ms per image"),
        ],
    ))
}

/// The scenes' grasps in one engine: its figures, printed and returned.
fn measure<E: GraspEngine>(mut engine: E, objects: &[ObjectModel], scenes: &[Scene]) -> Result<(Json, Vec<bool>)> {
    let (mut trial_s, mut settle_s) = (vec![], vec![]);
    let mut steps = 0u64;
    let mut labels = Vec::new();
    for (object, scene) in objects.iter().zip(scenes) {
        let t = Instant::now();
        let settled = engine.settle_object(object, &scene.placement)?;
        settle_s.push(t.elapsed().as_secs_f64());
        for w in &scene.grasps {
            let t = Instant::now();
            let out = engine.trial(&settled, w);
            trial_s.push(t.elapsed().as_secs_f64());
            steps += out.steps as u64;
            labels.push(out.success());
        }
    }
    let successes = labels.iter().filter(|&&l| l).count();
    trial_s.sort_by(f64::total_cmp);
    settle_s.sort_by(f64::total_cmp);
    let trials = trial_s.len() as f64;
    let trial_total: f64 = trial_s.iter().sum();
    let figures = report(
        vec![
            ("trial", trials / trial_total, "trials/s per core"),
            ("trial_p50", percentile(&trial_s, 0.5) * 1e3, "ms"),
            ("trial_p99", percentile(&trial_s, 0.99) * 1e3, "ms"),
            ("physics_step", trial_total / steps.max(1) as f64 * 1e6, "us per step"),
            ("settle_p50", percentile(&settle_s, 0.5) * 1e3, "ms per object"),
            ("positive_rate", successes as f64 / trials.max(1.0), "fraction"),
        ],
        trials,
    );
    Ok((figures, labels))
}

type Json = serde_json::Map<String, serde_json::Value>;

fn report(figures: Figures, trials: f64) -> Json {
    let mut out = serde_json::Map::new();
    for (name, value, unit) in figures {
        println!("  {name}: {value:.3} {unit}");
        out.insert(name.into(), json!({ "value": value, "unit": unit }));
    }
    out.insert("trials".into(), json!(trials));
    out
}

/// The scenes' grasps in PyBullet, through `scripts/pybullet/trials.py` run by `python`.
fn pybullet(python: &std::path::Path, config: &SimConfig, objects: &[ObjectModel], scenes: &[Scene]) -> Result<(Json, Vec<bool>)> {
    use std::io::Write;
    let dir = std::env::temp_dir().join(format!("condex-bench-pybullet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    let mut jobs = Vec::new();
    for (object, scene) in objects.iter().zip(scenes) {
        let urdf = dir.join(format!("{}.urdf", object.name));
        std::fs::write(&urdf, condex_sim::objects::object_file_text(object))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", urdf.display()))?;
        let t = scene.placement.translation.vector;
        let q = scene.placement.rotation.quaternion();
        let grasps: Vec<_> = scene
            .grasps
            .iter()
            .map(|g| json!({ "center": [g.center_in_world.x, g.center_in_world.y, g.center_in_world.z], "axis": [g.axis_in_world.x, g.axis_in_world.y, g.axis_in_world.z], "width": g.width_m }))
            .collect();
        jobs.push(json!({ "urdf": urdf, "position": [t.x, t.y, t.z], "quat_xyzw": [q.i, q.j, q.k, q.w], "grasps": grasps }));
    }
    let job = json!({
        "config": {
            "gripper": config.gripper,
            "trial": config.trial,
            "rate_hz": config.physics.rate_hz,
            "table_friction": config.physics.table_friction,
            "settle_max_steps": config.physics.settle_max_steps,
            "touch_distance_m": condex_sim::trial::TOUCH_DISTANCE_M,
        },
        "objects": jobs,
    });
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/pybullet/trials.py");
    if !script.exists() {
        anyhow::bail!("{} is missing: --pybullet runs from the checkout this condex was built in", script.display());
    }
    let mut child = std::process::Command::new(python)
        .arg(&script)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| anyhow::anyhow!("starting {} (--pybullet; scripts/pybullet/setup.sh installs one): {e}", python.display()))?;
    child.stdin.take().expect("piped").write_all(job.to_string().as_bytes())?;
    let output = child.wait_with_output()?;
    let _ = std::fs::remove_dir_all(&dir);
    if !output.status.success() {
        anyhow::bail!("{} {} failed: {}", python.display(), script.display(), String::from_utf8_lossy(&output.stderr));
    }
    let reply: serde_json::Value = serde_json::from_slice(output.stdout.trim_ascii())
        .map_err(|e| anyhow::anyhow!("{}'s reply is not JSON ({e}): {}", script.display(), String::from_utf8_lossy(&output.stdout)))?;
    let labels: Vec<bool> = reply["results"].as_array().into_iter().flatten().map(|r| r.as_u64() == Some(0)).collect();
    let expected: usize = scenes.iter().map(|s| s.grasps.len()).sum();
    if labels.len() != expected {
        anyhow::bail!("{} answered {} trials for {expected} grasps", script.display(), labels.len());
    }
    let results = labels.len() as f64;
    let successes = labels.iter().filter(|&&l| l).count() as f64;
    let seconds = reply["trial_seconds"].as_f64().unwrap_or(f64::NAN);
    let steps = reply["steps"].as_f64().unwrap_or(f64::NAN);
    let figures = report(
        vec![
            ("trial", results / seconds, "trials/s per core"),
            ("physics_step", seconds / steps * 1e6, "us per step (with the Python around it)"),
            ("positive_rate", successes / results.max(1.0), "fraction"),
        ],
        results,
    );
    Ok((figures, labels))
}
