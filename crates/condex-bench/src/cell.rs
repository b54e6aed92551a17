//! `condex bench cell`: frame -> `GraspCommand` latency of the cell's perception and
//! planning, in process, on the sim camera's frames of the cell's objects (cross-category
//! Letters on the table): ingest (raw u16 to meters, inpainting), segmentation, sampling,
//! cropping and scoring, for each policy. Figures are p50/p99 over frames and repetitions;
//! JSON beside. Each policy runs on the reference f32 kernels and on each fast kernel the CPU
//! has (`grasp_planner.inference` = "avx2", "bf16"; "auto", the default, picks the fastest).
//! The live cell's figure (real processes, with the 1 kHz loops competing for the cores) is
//! the `frame to command` line of `condex cell up`'s summary.

use anyhow::Result;
use condex_camera::DepthImage;
use condex_camera::ingest::{inpaint, to_metric};
use condex_cell::CellConfig;
use condex_cell::config::Inference;
use condex_cell::launcher::quantile;
use condex_cell::nodes::grasp_planner::PlannerSetup;
use condex_hw_sim::{SimCamera, SimHardware};
use condex_model::TrunkKernel;
use condex_motion::Robot;
use condex_msgs::RawDepthFrame;
use condex_planner::{Planner, Policy};
use condex_sim::SimConfig;
use condex_sim::collect::Collector;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct BenchCellArgs {
    /// Cell config (default: the embedded config/cell.toml): model, calibration, objects.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Objects (frames), the sim-hw's sequence from its first.
    #[arg(long, default_value_t = 10)]
    pub objects: usize,
    /// Plans per frame and policy.
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    #[arg(long, default_value = "logs/bench-cell.json")]
    pub out: PathBuf,
}

pub fn run(a: &BenchCellArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let config = CellConfig::load(a.config.as_deref())?;
    let sim = SimConfig::default();
    let robot = Robot::panda();
    let mut hw = SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
    let mut camera = SimCamera::new(condex_camera::CameraCalibration::sim_default(), sim.camera.noise, 0);
    let mut raw = condex_msgs::boxed_zeroed::<RawDepthFrame>();
    let mut frames = Vec::new();
    for i in 0..a.objects {
        let object = condex_cell::nodes::sim_hw::configured_object(&config.sim_hw, &sim, i)?;
        hw.set_object(&object, &Collector::placement(&object));
        let img = camera.render(hw.world().object_mesh_in_world().as_ref());
        SimCamera::write_raw(&img, &mut raw);
        frames.push(raw.pixels().to_vec());
    }
    let g = &config.grasp_planner;
    let policies = [
        ("rank-100", Policy::Rank, 100),
        ("rank-400", Policy::Rank, 400),
        (
            "cem",
            Policy::Cem { seeds: g.cem_seeds, iterations: g.cem_iterations, elite_fraction: g.cem_elite_fraction, samples: g.cem_samples },
            0,
        ),
    ];
    let c = &config.camera_ingest;
    let mut report = serde_json::Map::new();
    println!("{} frames of {} objects, {} plans each, {} planner", frames.len(), a.objects, a.reps, g.planner.name());
    let (cpu_lines, cpu, _) = crate::cpu::describe(rayon::current_num_threads());
    for line in &cpu_lines {
        println!("{line}");
    }
    // Each policy scored on the reference kernels and on each fast kernel this CPU has, side
    // by side.
    let mut runs = Vec::new();
    for (name, policy, candidates) in policies {
        for kernel in [TrunkKernel::Reference, TrunkKernel::Avx2, TrunkKernel::Amx] {
            if kernel.available() {
                // Named as `grasp_planner.inference` names the kernel.
                runs.push((format!("{name} {}", Inference::of(kernel).name()), policy, candidates, Inference::of(kernel)));
            }
        }
    }
    for (name, policy, candidates, inference) in runs {
        let mut config = config.clone();
        config.grasp_planner.inference = inference;
        let setup = PlannerSetup::load(&config)?;
        println!("{name}: scoring on {}", setup.model.net.inference_path());
        let base_from_camera = setup.mount.base_from_camera(&robot.fk(&robot.home()));
        let mut planner = Planner::new(setup.model, &setup.camera, &sim.gripper, sim.sampler, policy, candidates.max(1), g.seed)?;
        let (mut total, mut ingest, mut segment, mut sample, mut crop, mut score, mut scored) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        for pixels in &frames {
            for _ in 0..a.reps {
                let t = Instant::now();
                let k = setup.camera.intrinsics;
                let mut image = DepthImage::filled(k.width, k.height, 0.0);
                to_metric(pixels, 0.001, c.min_depth_m, c.max_depth_m, &mut image.depth_m);
                inpaint(&mut image.depth_m, k.width as usize, k.height as usize);
                ingest.push(t.elapsed().as_secs_f64() * 1e3);
                let plan = planner.plan(&image, &base_from_camera)?;
                total.push(t.elapsed().as_secs_f64() * 1e3);
                if let Err(why) = plan {
                    anyhow::bail!("no grasp on a benchmark frame: {why}");
                }
                let s = planner.last_timing;
                segment.push(s.segment_ms);
                sample.push(s.sample_ms);
                crop.push(s.crop_ms);
                score.push(s.score_ms);
                scored.push(s.scored as f64);
            }
        }
        let mut entry = serde_json::Map::new();
        for (stage, v) in
            [("total", &total), ("ingest", &ingest), ("segment", &segment), ("sample", &sample), ("crop", &crop), ("score", &score)]
        {
            let (p50, p99) = (quantile(v, 0.5), quantile(v, 0.99));
            println!("{name} {stage}: p50 {p50:.1} ms, p99 {p99:.1} ms");
            entry.insert(stage.into(), json!({ "p50_ms": p50, "p99_ms": p99 }));
        }
        let mean_scored = scored.iter().sum::<f64>() / scored.len().max(1) as f64;
        println!("{name} candidates scored: {mean_scored:.0} per frame");
        entry.insert("scored_per_frame".into(), json!(mean_scored));
        report.insert(name, serde_json::Value::Object(entry));
    }
    report.insert("machine".into(), crate::machine_note());
    report.insert("cpu".into(), cpu);
    report.insert("planner".into(), json!(g.planner));
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)? + "\n")
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}
