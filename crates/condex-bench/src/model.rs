//! `condex bench model`: the GQ-CNN in candle on this machine's CPU, for the full-width
//! (paper) network and the light default. Figures, one a line:
//! - inference grasps/s at a batch of 400 (DexNet forward: trunk + head);
//! - training samples/s at a batch of 64 (forward, backward, AdamW step);
//! - the planner's call: 400 candidates scored against 20 context trials (ConDex), and adding
//!   one trial to the context, as latencies (p50/p99).
//!
//! After each network, `benches/gqcnn_pytorch.py` runs the same layers in PyTorch at the same
//! thread count (`--python`, default `python3`) and the ratios are printed; without torch
//! those lines say so and the candle figures stand alone.

use anyhow::Result;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use condex_model::{AdaptationState, ConvKernels, GraspNet, Method, Model, ModelConfig, Normalization, TrunkKernel};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct BenchModelArgs {
    /// Repetitions of each measurement.
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    #[arg(long, default_value = "logs/bench-model.json")]
    pub out: PathBuf,
    /// The Python whose PyTorch runs the same layers side by side
    /// (`benches/gqcnn_pytorch.py`); without torch the PyTorch lines say so and are skipped.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Which networks: full, light, or both.
    #[arg(long, default_value = "both", value_parser = ["full", "light", "both"])]
    pub network: String,
}

fn norm() -> Normalization {
    Normalization { im_mean: 0.6, im_std: 0.02, pose_mean: 0.58, pose_std: 0.02 }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn p99(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * 0.99).round() as usize]
}

fn inputs(n: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let x = (Tensor::randn(0f32, 1.0, (n, 1, 32, 32), device)? * 0.01)?.affine(1.0, 0.6)?;
    let z = (Tensor::randn(0f32, 1.0, (n, 1), device)? * 0.01)?.affine(1.0, 0.58)?;
    Ok((x, z))
}

/// The reference script, embedded so the bench runs from any directory.
const PYTORCH_SCRIPT: &str = include_str!("../../../benches/gqcnn_pytorch.py");

/// Runs `benches/gqcnn_pytorch.py` for `network`: (torch version, grasps/s, samples/s), or why not.
fn pytorch(
    python: &str,
    network: &condex_model::NetworkConfig,
    threads: usize,
    reps: usize,
) -> std::result::Result<(String, f64, f64), String> {
    let out = std::process::Command::new(python)
        .args(["-c", PYTORCH_SCRIPT, "--threads", &threads.to_string(), "--reps", &reps.to_string()])
        .args(["--filters", &network.conv_filters.to_string(), "--fc3", &network.fc3.to_string(), "--fc4", &network.fc4.to_string()])
        .output()
        .map_err(|e| format!("cannot start `{python}`: {e}; pass --python PATH of a Python with torch"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").trim().to_string();
        return Err(format!("`{python}` failed: {last}; install torch (pip install torch) or pass --python"));
    }
    let figure = |key: &str| -> Option<f64> {
        let line = text.lines().find(|l| l.contains(key))?;
        let before = line[..line.find(key)?].trim_end();
        before.rsplit(' ').next()?.parse().ok()
    };
    let version = text.split_whitespace().nth(1).unwrap_or("?").to_string();
    match (figure("grasps/s"), figure("samples/s")) {
        (Some(i), Some(t)) => Ok((version, i, t)),
        _ => Err(format!("unexpected output from the PyTorch script: {text}")),
    }
}

/// DexNet training samples/s at a batch of 64 (forward, backward, AdamW step), median of
/// `reps` steps after one warm-up.
fn training_rate(model: &Model, reps: usize) -> Result<f64> {
    let device = model.device();
    let (x, z) = inputs(64, &device)?;
    let y = Tensor::from_vec((0..64u32).map(|i| i % 2).collect::<Vec<_>>(), 64, &device)?;
    let mut opt = AdamW::new(model.vars.all_vars(), ParamsAdamW { lr: 1e-4, ..Default::default() })?;
    let mut t = Vec::new();
    for _ in 0..reps + 1 {
        let s = Instant::now();
        let (f, p) = model.net.features(&x, &z)?;
        let loss = candle_nn::loss::cross_entropy(&model.net.head(&f, &p, None)?, &y)?;
        opt.backward_step(&loss)?;
        let _: f32 = loss.to_scalar()?;
        t.push(s.elapsed().as_secs_f64());
    }
    t.remove(0);
    Ok(64.0 / median(&mut t))
}

/// The planner's calls on ConDex: adding 20 trials one by one (ms each), then scoring 400
/// candidates against them `reps` times (ms each, after one warm-up), and the last scores.
fn planner_calls(
    net: &GraspNet,
    device: &Device,
    (crops, depths): (&[f32], &[f32]),
    (cand, cand_z): (&[f32], &[f32]),
    reps: usize,
) -> Result<(Vec<f64>, Vec<f64>, Vec<f32>)> {
    let mut state = AdaptationState::new(net, device)?;
    let mut add = Vec::new();
    for i in 0..20 {
        let s = Instant::now();
        state.add_trial(net, &crops[i * 1024..(i + 1) * 1024], depths[i], i % 3 == 0)?;
        add.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let (mut score, mut last) = (Vec::new(), Vec::new());
    for _ in 0..reps + 1 {
        let s = Instant::now();
        last = state.score(net, cand, cand_z)?;
        score.push(s.elapsed().as_secs_f64() * 1e3);
    }
    score.remove(0);
    Ok((add, score, last))
}

pub fn run(a: &BenchModelArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let device = Device::Cpu;
    let threads = rayon::current_num_threads();
    let (cpu_lines, cpu, peak) = crate::cpu::describe(threads);
    for line in &cpu_lines {
        println!("{line}");
    }
    let mut results = Vec::new();
    for (name, text) in [("full", condex_model::config::FULL_TOML), ("light", condex_model::config::LIGHT_TOML)] {
        if a.network != "both" && a.network != name {
            continue;
        }
        let cfg = ModelConfig::from_toml_str(text, std::path::Path::new(name))?;
        // Inference, batch 400.
        let mut dexnet = Model::new(Method::Dexnet, &cfg.network, norm(), 0, &device)?;
        let (x, z) = inputs(400, &device)?;
        let mut t = Vec::new();
        for _ in 0..a.reps + 1 {
            let s = Instant::now();
            let (f, p) = dexnet.net.features(&x, &z)?;
            let q = GraspNet::success_probability(&dexnet.net.head(&f, &p, None)?)?;
            let _: Vec<f32> = q.to_vec1()?;
            t.push(s.elapsed().as_secs_f64());
        }
        t.remove(0);
        let inference = 400.0 / median(&mut t);
        // Training, batch 64: f32 on the reference kernels, on the AVX2 kernels (what
        // `condex train` runs in f32 where the CPU has them), then mixed precision on AMX
        // tiles where it has those.
        let training_reference = training_rate(&dexnet, a.reps)?;
        let training_avx2 = if dexnet.net.set_training_kernels(ConvKernels::Avx2) == ConvKernels::Avx2 {
            Some(training_rate(&dexnet, a.reps)?)
        } else {
            None
        };
        let training = training_avx2.unwrap_or(training_reference);
        let training_bf16 = if dexnet.net.set_training_kernels(ConvKernels::AmxBf16) == ConvKernels::AmxBf16 {
            Some(training_rate(&dexnet, a.reps)?)
        } else {
            None
        };
        dexnet.net.set_training_kernels(ConvKernels::Reference);
        // The planner's calls, ConDex.
        let mut condex = Model::new(Method::Condex, &cfg.network, norm(), 0, &device)?;
        let (cx, cz) = inputs(20, &device)?;
        let crops: Vec<f32> = cx.flatten_all()?.to_vec1()?;
        let depths: Vec<f32> = cz.flatten_all()?.to_vec1()?;
        let (sx, sz) = inputs(400, &device)?;
        let cand: Vec<f32> = sx.flatten_all()?.to_vec1()?;
        let cand_z: Vec<f32> = sz.flatten_all()?.to_vec1()?;
        let (mut add, mut score, f32_scores) = planner_calls(&condex.net, &device, (&crops, &depths), (&cand, &cand_z), a.reps)?;
        // IGML: after each new trial, the first score adapts the head (inner loop on every
        // trial so far), then scores; measured with 20 trials in the context.
        let igml = Model::new(Method::Igml, &cfg.network, norm(), 0, &device)?;
        let mut igml_state = AdaptationState::new(&igml.net, &device)?;
        for i in 0..19 {
            igml_state.add_trial(&igml.net, &crops[i * 1024..(i + 1) * 1024], depths[i], i % 3 == 0)?;
        }
        let mut igml_score = Vec::new();
        for _ in 0..a.reps + 1 {
            igml_state.add_trial(&igml.net, &crops[19 * 1024..20 * 1024], depths[19], true)?;
            let s = Instant::now();
            std::hint::black_box(igml_state.score(&igml.net, &cand, &cand_z)?);
            igml_score.push(s.elapsed().as_secs_f64() * 1e3);
            igml_state.reset()?;
            for i in 0..19 {
                igml_state.add_trial(&igml.net, &crops[i * 1024..(i + 1) * 1024], depths[i], i % 3 == 0)?;
            }
        }
        igml_score.remove(0);
        // The arithmetic behind the latencies: multiply-adds a candidate, and the rate reached.
        let dexnet_flops = 2.0 * cfg.network.forward_macs_per_grasp(false) as f64;
        let condex_flops = 2.0 * cfg.network.forward_macs_per_grasp(true) as f64;
        let score_p50_s = median(&mut score.clone()) / 1e3;
        let r = json!({
            "network": name,
            "forward_mflop_per_grasp": { "dexnet": dexnet_flops / 1e6, "condex": condex_flops / 1e6 },
            "inference_gflop_per_s": inference * dexnet_flops / 1e9,
            "score_400_gflop_per_s_at_p50": 400.0 * condex_flops / score_p50_s / 1e9,
            "parameters": dexnet.parameter_count(),
            "threads": threads,
            "inference_grasps_per_s_batch_400": inference,
            "training_samples_per_s_batch_64": training,
            "training_reference_samples_per_s_batch_64": training_reference,
            "training_avx2_samples_per_s_batch_64": training_avx2,
            "training_bf16_amx_samples_per_s_batch_64": training_bf16,
            "score_400_with_20_contexts_ms": { "p50": median(&mut score.clone()), "p99": p99(&mut score) },
            "add_one_trial_ms": { "p50": median(&mut add.clone()), "p99": p99(&mut add) },
            "igml_adapt_on_20_and_score_400_ms": { "p50": median(&mut igml_score.clone()), "p99": p99(&mut igml_score) },
        });
        println!(
            "candle {name} ({} parameters, {threads} threads): inference {inference:.0} grasps/s (batch 400)",
            dexnet.parameter_count()
        );
        println!("candle {name}, {}: training {training_reference:.0} samples/s (batch 64)", ConvKernels::Reference.name());
        match training_avx2 {
            Some(rate) => println!("candle {name}, {}: training {rate:.0} samples/s (batch 64)", ConvKernels::Avx2.name()),
            None => println!("candle {name}, AVX2 convolutions: not run (this CPU lacks AVX2/FMA)"),
        }
        match training_bf16 {
            Some(rate) => println!("candle {name}, bf16 AMX convolutions (mixed precision): training {rate:.0} samples/s (batch 64)"),
            None => println!("candle {name}, bf16 AMX convolutions: not run (this CPU has no AMX)"),
        }
        println!(
            "candle {name}: {:.1} MFLOP a grasp forward (ConDex {:.1}); inference runs at {:.0} GFLOP/s, the 400-candidate score at {:.0} GFLOP/s",
            dexnet_flops / 1e6,
            condex_flops / 1e6,
            r["inference_gflop_per_s"].as_f64().unwrap_or(0.0),
            r["score_400_gflop_per_s_at_p50"].as_f64().unwrap_or(0.0)
        );
        println!(
            "candle {name}, {}: score 400 candidates with 20 contexts p50 {:.1} ms, p99 {:.1} ms; add one trial p50 {:.2} ms, p99 {:.2} ms",
            TrunkKernel::Reference.name(),
            r["score_400_with_20_contexts_ms"]["p50"].as_f64().unwrap_or(0.0),
            r["score_400_with_20_contexts_ms"]["p99"].as_f64().unwrap_or(0.0),
            r["add_one_trial_ms"]["p50"].as_f64().unwrap_or(0.0),
            r["add_one_trial_ms"]["p99"].as_f64().unwrap_or(0.0)
        );
        println!(
            "candle {name}: IGML adapt on 20 contexts and score 400 candidates p50 {:.1} ms, p99 {:.1} ms",
            r["igml_adapt_on_20_and_score_400_ms"]["p50"].as_f64().unwrap_or(0.0),
            r["igml_adapt_on_20_and_score_400_ms"]["p99"].as_f64().unwrap_or(0.0)
        );
        let mut r = r;
        // The same calls on each fast kernel this CPU has (the planner's default is the
        // fastest), against the reference's scores.
        let mut kernels = serde_json::Map::new();
        let mut fast_rates = Vec::new();
        for kernel in [TrunkKernel::Avx2, TrunkKernel::Amx] {
            if !(condex.net.set_inference_kernel(kernel)? && dexnet.net.set_inference_kernel(kernel)?) {
                println!("candle {name}, {}: not run (this CPU lacks it, or the widths do not fit it)", kernel.name());
                continue;
            }
            println!("candle {name}, {}: path {}", kernel.name(), condex.net.inference_path());
            let mut t = Vec::new();
            for _ in 0..a.reps + 1 {
                let s = Instant::now();
                let (f, p) = dexnet.net.inference_features(&cand, &cand_z, &device)?;
                let q = GraspNet::success_probability(&dexnet.net.head(&f, &p, None)?)?;
                let _: Vec<f32> = q.to_vec1()?;
                t.push(s.elapsed().as_secs_f64());
            }
            t.remove(0);
            let fast_inference = 400.0 / median(&mut t);
            fast_rates.push((kernel, fast_inference));
            let (mut fast_add, mut fast_score, fast_scores) =
                planner_calls(&condex.net, &device, (&crops, &depths), (&cand, &cand_z), a.reps)?;
            let max_diff = f32_scores.iter().zip(&fast_scores).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            let gflops = 400.0 * condex_flops / (median(&mut fast_score.clone()) / 1e3) / 1e9;
            // GFLOP/s count a direct convolution's arithmetic: above 100% of the peak, the kernel
            // does less of it (Winograd).
            let share = |g: f64| peak.map_or(String::new(), |p| format!(", {:.0}% of the FMA peak", 100.0 * g / p));
            println!(
                "candle {name}, {}: inference {fast_inference:.0} grasps/s (batch 400), {:.0} direct-convolution GFLOP/s{}",
                kernel.name(),
                fast_inference * dexnet_flops / 1e9,
                share(fast_inference * dexnet_flops / 1e9)
            );
            println!(
                "candle {name}, {}: score 400 candidates with 20 contexts p50 {:.1} ms, p99 {:.1} ms ({gflops:.0} direct-convolution GFLOP/s{}); add one trial p50 {:.2} ms, p99 {:.2} ms; largest probability difference from the reference {max_diff:.2e}",
                kernel.name(),
                median(&mut fast_score.clone()),
                p99(&mut fast_score.clone()),
                share(gflops),
                median(&mut fast_add.clone()),
                p99(&mut fast_add.clone())
            );
            kernels.insert(
                serde_json::to_value(kernel)?.as_str().unwrap_or("?").to_string(),
                json!({
                    "kernel": kernel.name(),
                    "path": condex.net.inference_path(),
                    "inference_grasps_per_s_batch_400": fast_inference,
                    "score_400_with_20_contexts_ms": { "p50": median(&mut fast_score.clone()), "p99": p99(&mut fast_score) },
                    "score_400_gflop_per_s_at_p50": gflops,
                    "add_one_trial_ms": { "p50": median(&mut fast_add.clone()), "p99": p99(&mut fast_add) },
                    "largest_probability_difference_from_reference": max_diff,
                }),
            );
        }
        r["fast_kernels"] = serde_json::Value::Object(kernels);
        // On a GPU, where this build and machine have one: the same weights (the same seeds),
        // the planner's calls and training, against the CPU reference's scores.
        r["cuda"] = match condex_model::device("cuda") {
            Ok(gpu) => {
                let on_gpu = Model::new(Method::Condex, &cfg.network, norm(), 0, &gpu)?;
                println!("candle {name}, cuda: path {}", on_gpu.net.inference_path());
                let (mut gpu_add, mut gpu_score, gpu_scores) =
                    planner_calls(&on_gpu.net, &gpu, (&crops, &depths), (&cand, &cand_z), a.reps)?;
                let max_diff = f32_scores.iter().zip(&gpu_scores).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
                let gpu_training = training_rate(&Model::new(Method::Dexnet, &cfg.network, norm(), 0, &gpu)?, a.reps)?;
                println!(
                    "candle {name}, cuda: score 400 candidates with 20 contexts p50 {:.1} ms, p99 {:.1} ms; add one trial p50 {:.2} ms; training {gpu_training:.0} samples/s (batch 64); largest probability difference from the CPU reference {max_diff:.2e}",
                    median(&mut gpu_score.clone()),
                    p99(&mut gpu_score.clone()),
                    median(&mut gpu_add.clone())
                );
                json!({
                    "path": on_gpu.net.inference_path(),
                    "score_400_with_20_contexts_ms": { "p50": median(&mut gpu_score.clone()), "p99": p99(&mut gpu_score) },
                    "add_one_trial_ms": { "p50": median(&mut gpu_add.clone()), "p99": p99(&mut gpu_add) },
                    "training_samples_per_s_batch_64": gpu_training,
                    "largest_probability_difference_from_reference": max_diff,
                })
            }
            Err(e) => {
                println!("candle {name}, cuda: not run ({e})");
                json!({ "not_run": e.to_string() })
            }
        };
        condex.net.set_inference_kernel(TrunkKernel::Reference)?;
        dexnet.net.set_inference_kernel(TrunkKernel::Reference)?;
        // PyTorch on the same layers and thread count, right after candle.
        match pytorch(&a.python, &cfg.network, threads, a.reps) {
            Ok((version, inf, train)) => {
                println!("pytorch {version} {name} ({threads} threads): inference {inf:.0} grasps/s (batch 400)");
                println!("pytorch {name}: training {train:.0} samples/s (batch 64)");
                println!(
                    "candle / pytorch {name}: inference {:.2}x (reference kernels), training {:.2}x (f32, the kernels `condex train` uses here)",
                    inference / inf,
                    training / train
                );
                for (kernel, rate) in &fast_rates {
                    println!("candle {} / pytorch {name}: inference {:.2}x", kernel.name(), rate / inf);
                }
                if let Some(rate) = training_bf16 {
                    println!("candle bf16 AMX / pytorch f32 {name}: training {:.2}x", rate / train);
                }
                r["pytorch"] =
                    json!({ "version": version, "inference_grasps_per_s_batch_400": inf, "training_samples_per_s_batch_64": train });
            }
            Err(why) => println!("pytorch {name}: not run ({why})"),
        }
        results.push(r);
    }
    let report = json!({ "framework": "candle 0.11", "results": results, "machine": crate::machine_note(), "cpu": cpu });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
