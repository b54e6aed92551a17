//! What the benches say of the processor: its model, the instruction sets the kernels look
//! for, and its measured f32 FMA peak, the yardstick for each kernel's share.

use serde_json::json;
use std::time::Instant;

/// The processor's model name (`/proc/cpuinfo`), or "unknown".
pub fn model_name() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name").and_then(|r| r.split_once(':')).map(|(_, v)| v.trim().to_string()))
        .unwrap_or_else(|| "unknown".into())
}

/// The instruction sets the scoring kernels can use, as this CPU reports them.
pub fn instruction_sets() -> Vec<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut found = Vec::new();
        macro_rules! check {
            ($($f:tt),*) => { $( if is_x86_feature_detected!($f) { found.push($f); } )* };
        }
        check!("avx2", "fma", "f16c", "avxvnni", "avx512f", "avx512bw", "avx512vnni", "avx512bf16");
        if condex_model::amx::available() {
            found.push("amx-bf16");
        }
        found
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Vec::new()
    }
}

/// The f32 multiply-add peak of `threads` threads at once, in GFLOP/s (2 FLOP a lane): each
/// thread runs 12 independent chains of 8-lane FMAs (enough to fill two FMA pipes of 4
/// cycles' latency) for about 50 ms; the best of five runs. `None` without AVX2/FMA.
pub fn fma_peak_gflops(threads: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return None;
        }
        const ITERS: u64 = 2_000_000;
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build().ok()?;
        let mut best = 0f64;
        for _ in 0..5 {
            let start = Instant::now();
            let sums: Vec<f32> = pool.broadcast(|_| {
                // SAFETY: AVX2 and FMA were detected above.
                unsafe { fma_chains(ITERS) }
            });
            let s = start.elapsed().as_secs_f64();
            std::hint::black_box(sums);
            let flop = threads.max(1) as f64 * ITERS as f64 * 12.0 * 8.0 * 2.0;
            best = best.max(flop / s / 1e9);
        }
        Some(best)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = threads;
        None
    }
}

/// 12 chains of `iters` FMAs each; returns a value that depends on all of them.
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_chains(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut sum = _mm256_setzero_ps();
    for v in acc {
        sum = _mm256_add_ps(sum, v);
    }
    let mut out = [0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sum) };
    out.iter().sum()
}

/// The CPU lines `bench model` and `bench cell` print, and the same as JSON.
pub fn describe(threads: usize) -> (Vec<String>, serde_json::Value, Option<f64>) {
    let model = model_name();
    let sets = instruction_sets();
    let peak = fma_peak_gflops(threads);
    let kernel = condex_model::TrunkKernel::best_available();
    let mut lines = vec![format!(
        "cpu: {model}; instruction sets found: {}",
        if sets.is_empty() { "none of the kernels'".into() } else { sets.join(", ") }
    )];
    match peak {
        Some(p) => lines
            .push(format!("cpu: f32 FMA peak measured {p:.0} GFLOP/s on {threads} threads ({:.0} a thread)", p / threads.max(1) as f64)),
        None => lines.push("cpu: no AVX2/FMA, FMA peak not measured".into()),
    }
    lines.push(format!("cpu: the fastest scoring kernel here: {}", kernel.name()));
    let j = json!({ "model": model, "instruction_sets": sets, "fma_peak_gflop_per_s": peak, "threads": threads, "fastest_kernel": kernel });
    (lines, j, peak)
}
