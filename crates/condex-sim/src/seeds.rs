//! Sampling helpers over the deterministic seeding of [`condex_dataset::seeds`] (re-exported
//! here: every random stream is derived from the user's seed and a path of names).

pub use condex_dataset::seeds::{derive_seed, rng_for};
use rand::{Rng, RngExt};

pub(crate) fn uniform<R: Rng + ?Sized>(rng: &mut R, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo { rng.random_range(lo..hi) } else { lo }
}

pub(crate) fn log_uniform<R: Rng + ?Sized>(rng: &mut R, [lo, hi]: [f64; 2]) -> f64 {
    uniform(rng, [lo.ln(), hi.ln()]).exp().clamp(lo, hi)
}
