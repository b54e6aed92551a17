//! The fast trunks against the reference f32 trunk: the same features and success
//! probabilities within each kernel's precision (float rounding for AVX2, bf16's for AMX),
//! and the same choice of candidate, for the shipped checkpoints and for every width
//! arrangement the kernels have (16, 32 and 64 filters). A kernel this CPU lacks is skipped
//! and says so.

use candle_core::Device;
use condex_model::{AdaptationState, Method, Model, NetworkConfig, Normalization, TrunkKernel};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Depth crops like the planner's: a table plane at 0.70 m with a raised block (a letter's
/// stroke) of random width, height and position, and 1 mm sensor noise.
fn crops(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut crops, mut depths) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let (x0, x1) = (rng.random_range(2..14), rng.random_range(18..30));
        let (y0, y1) = (rng.random_range(0..10), rng.random_range(22..32));
        let top = rng.random_range(0.62..0.68f32);
        for y in 0..32 {
            for x in 0..32 {
                let d = if (x0..x1).contains(&x) && (y0..y1).contains(&y) { top } else { 0.70 };
                crops.push(d + rng.random_range(-0.001..0.001f32));
            }
        }
        depths.push(top + rng.random_range(0.0..0.02f32));
    }
    (crops, depths)
}

/// Largest feature and probability differences a kernel may show against the reference:
/// float rounding in another order for AVX2, bf16 inputs for AMX.
fn tolerance(kernel: TrunkKernel) -> (f32, f32, f32) {
    match kernel {
        // (feature error / largest feature, largest probability difference, mean difference)
        TrunkKernel::Avx2 => (1e-4, 1e-4, 1e-5),
        TrunkKernel::Amx => (0.03, 0.02, 0.005),
        TrunkKernel::Reference => (0.0, 0.0, 0.0),
    }
}

fn compare(mut model: Model, kernel: TrunkKernel, label: &str) {
    let (crops, depths) = crops(96, 7);
    let mut state = AdaptationState::new(&model.net, &Device::Cpu).unwrap();
    let f32_scores = state.score(&model.net, &crops, &depths).unwrap();
    let (f32_f, _) = model.net.inference_features(&crops, &depths, &Device::Cpu).unwrap();
    assert!(model.net.set_inference_kernel(kernel).unwrap(), "{label}: {} is available, so the trunk must take", kernel.name());
    assert_eq!(model.net.inference_kernel(), kernel);
    let (fast_f, _) = model.net.inference_features(&crops, &depths, &Device::Cpu).unwrap();
    let fast_scores = state.score(&model.net, &crops, &depths).unwrap();
    let (a, b) = (f32_f.flatten_all().unwrap().to_vec1::<f32>().unwrap(), fast_f.flatten_all().unwrap().to_vec1::<f32>().unwrap());
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    let (feature_tol, max_tol, mean_tol) = tolerance(kernel);
    assert!(scale > 0.0, "{label}: features are not all zero");
    assert!(worst <= feature_tol * scale, "{label}, {}: feature error {worst} against a largest feature of {scale}", kernel.name());
    let diff: Vec<f32> = f32_scores.iter().zip(&fast_scores).map(|(x, y)| (x - y).abs()).collect();
    let max = diff.iter().cloned().fold(0f32, f32::max);
    let mean = diff.iter().sum::<f32>() / diff.len() as f32;
    assert!(max <= max_tol && mean <= mean_tol, "{label}, {}: probabilities differ by {mean} on average, {max} at most", kernel.name());
    // The candidate the fast kernel chooses is within the scores' difference of f32's best.
    let best = |s: &[f32]| (0..s.len()).max_by(|&i, &j| s[i].total_cmp(&s[j])).unwrap();
    let chosen = best(&fast_scores);
    assert!(f32_scores[best(&f32_scores)] - f32_scores[chosen] <= 2.0 * max, "{label}: {} chose a clearly worse candidate", kernel.name());
    // Back to the reference: the scores are the reference's again, bit for bit.
    assert!(model.net.set_inference_kernel(TrunkKernel::Reference).unwrap());
    assert_eq!(state.score(&model.net, &crops, &depths).unwrap(), f32_scores, "{label}: the reference trunk is restored");
}

fn compare_all(kernel: TrunkKernel) {
    if !kernel.available() {
        eprintln!("{}: not available on this CPU, not tested here (the reference trunk serves)", kernel.name());
        return;
    }
    for checkpoint in ["letters-condex", "letters-condex-attentive", "bottles-dexnet"] {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../models/{checkpoint}.safetensors"));
        let (model, _) = Model::load(&shipped, &Device::Cpu).unwrap();
        compare(model, kernel, &format!("shipped {checkpoint}"));
    }
    let norm = Normalization { im_mean: 0.68, im_std: 0.02, pose_mean: 0.66, pose_std: 0.015 };
    for filters in [32, 64] {
        let cfg =
            NetworkConfig { conv_filters: filters, fc3: 64, pose_fc: 16, fc4: 64, embedding_dim: 16, encoder_hidden: 32, attention_dim: 0 };
        compare(Model::new(Method::Dexnet, &cfg, norm, 3, &Device::Cpu).unwrap(), kernel, &format!("{filters} filters"));
    }
}

#[test]
fn the_avx2_trunk_scores_as_the_f32_trunk_does() {
    compare_all(TrunkKernel::Avx2);
}

#[test]
fn the_amx_trunk_scores_as_the_f32_trunk_does() {
    compare_all(TrunkKernel::Amx);
}

#[test]
fn widths_no_fast_kernel_fits_keep_the_f32_trunk() {
    let norm = Normalization { im_mean: 0.68, im_std: 0.02, pose_mean: 0.66, pose_std: 0.015 };
    let cfg = NetworkConfig { conv_filters: 4, fc3: 32, pose_fc: 4, fc4: 32, embedding_dim: 16, encoder_hidden: 32, attention_dim: 0 };
    let mut m = Model::new(Method::Condex, &cfg, norm, 1, &Device::Cpu).unwrap();
    for kernel in [TrunkKernel::Amx, TrunkKernel::Avx2] {
        assert!(!m.net.set_inference_kernel(kernel).unwrap(), "{}: 4 filters do not fit", kernel.name());
        assert_eq!(m.net.inference_kernel(), TrunkKernel::Reference);
    }
}

/// `model`'s scores on its device (the trunk's convolutions on `kernels`), with no context
/// and after three trials (two failures, a success), the same trials each time.
fn scores_with_context(model: &mut Model, kernels: condex_model::ConvKernels, crops: &[f32], depths: &[f32]) -> Vec<f32> {
    assert_eq!(model.net.set_training_kernels(kernels), kernels);
    let mut state = AdaptationState::new(&model.net, &model.device()).unwrap();
    let mut scores = state.score(&model.net, crops, depths).unwrap();
    state.add_trials(&model.net, &crops[..3 * 1024], &depths[..3], &[false, false, true]).unwrap();
    scores.extend(state.score(&model.net, crops, depths).unwrap());
    scores
}

/// The trunk on candle's own ops, as every layer runs on a GPU (`--features cuda`), scores
/// as the fused CPU kernels do, on the CPU, for the shipped checkpoints (IGML's inner loop
/// included): what a GPU adds is only candle's CUDA kernels for those ops.
#[test]
fn the_candle_ops_trunk_a_gpu_runs_scores_as_the_cpu_kernels_do() {
    use condex_model::ConvKernels;
    let (crops, depths) = crops(64, 11);
    for checkpoint in ["letters-condex", "letters-condex-attentive", "letters-igml", "bottles-dexnet"] {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../models/{checkpoint}.safetensors"));
        if !shipped.exists() {
            panic!("{} is missing: the shipped checkpoints are part of the repository", shipped.display());
        }
        let (mut model, _) = Model::load(&shipped, &Device::Cpu).unwrap();
        let fused = scores_with_context(&mut model, ConvKernels::Reference, &crops, &depths);
        let ops = scores_with_context(&mut model, ConvKernels::CandleOps, &crops, &depths);
        let worst = fused.iter().zip(&ops).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst <= 1e-4, "{checkpoint}: candle's ops differ from the fused kernels by {worst}");
        assert!(fused.iter().any(|&p| p > 0.01 && p < 0.99), "{checkpoint}: the crops must give scores that are not saturated");
        // On a GPU, where this build and machine have one: the same scores to 1e-3.
        match condex_model::device("cuda") {
            Ok(gpu) => {
                let (mut on_gpu, _) = Model::load(&shipped, &gpu).unwrap();
                let gpu_scores = scores_with_context(&mut on_gpu, ConvKernels::Reference, &crops, &depths);
                let worst = fused.iter().zip(&gpu_scores).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(worst <= 1e-3, "{checkpoint}: the GPU's scores differ from the CPU's by {worst}");
                eprintln!("{checkpoint}: GPU scores within {worst:.2e} of the CPU's");
            }
            Err(e) => eprintln!("{checkpoint}: not on a GPU here ({e})"),
        }
    }
}
