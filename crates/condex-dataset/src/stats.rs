//! The statistics the paper reports of a collected dataset: positive rate per category and
//! overall, the per-object positive rates behind its statistics figure, and the physics
//! sensitivity (how many grasp labels flip when an object's physics is made homogeneous).

use crate::{Manifest, Split};
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CategoryStats {
    pub category: String,
    pub split: Split,
    pub objects: u32,
    pub trials: u64,
    pub positive_rate: f64,
    /// Positive rate of each object with at least one trial.
    pub object_positive_rates: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DatasetStats {
    pub dataset: String,
    pub objects: u32,
    pub trials: u64,
    pub positive_rate: f64,
    /// Objects with fewer trials than the protocol asks for (too few grasp candidates).
    pub objects_with_fewer_trials: u32,
    pub objects_without_trials: u32,
    pub categories: Vec<CategoryStats>,
    pub sensitivity_objects: u32,
    pub sensitivity_trials: u64,
    /// Fraction of re-run grasps whose label flips on the homogeneous twin.
    pub sensitivity_flip_rate: f64,
    pub homogeneous_positive_rate: f64,
}

pub fn compute_stats(manifest: &Manifest) -> DatasetStats {
    let mut by_cat: BTreeMap<(Split, String), CategoryStats> = BTreeMap::new();
    let (mut trials, mut positives) = (0u64, 0u64);
    let (mut sens_objects, mut sens_trials, mut flips, mut homog_pos) = (0u32, 0u64, 0u64, 0u64);
    let (mut fewer, mut none) = (0u32, 0u32);
    for o in &manifest.objects {
        // IC objects belong to a training category: report them with it.
        let split = if o.split == Split::Cc { Split::Cc } else { Split::Train };
        let c = by_cat.entry((split, o.category.clone())).or_insert_with(|| CategoryStats {
            category: o.category.clone(),
            split,
            objects: 0,
            trials: 0,
            positive_rate: 0.0,
            object_positive_rates: Vec::new(),
        });
        c.objects += 1;
        c.trials += o.trials as u64;
        c.positive_rate += o.positives as f64;
        if o.trials > 0 {
            c.object_positive_rates.push(o.positives as f64 / o.trials as f64);
        } else {
            none += 1;
        }
        if o.trials < manifest.run.trials_per_object {
            fewer += 1;
        }
        trials += o.trials as u64;
        positives += o.positives as u64;
        if let Some(s) = o.sensitivity {
            sens_objects += 1;
            sens_trials += s.trials as u64;
            flips += s.flips as u64;
            homog_pos += s.homogeneous_positives as u64;
        }
    }
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
    let mut categories: Vec<CategoryStats> = by_cat.into_values().collect();
    for c in &mut categories {
        c.positive_rate = ratio(c.positive_rate, c.trials as f64);
    }
    DatasetStats {
        dataset: manifest.run.dataset.clone(),
        objects: manifest.objects.len() as u32,
        trials,
        positive_rate: ratio(positives as f64, trials as f64),
        objects_with_fewer_trials: fewer,
        objects_without_trials: none,
        categories,
        sensitivity_objects: sens_objects,
        sensitivity_trials: sens_trials,
        sensitivity_flip_rate: ratio(flips as f64, sens_trials as f64),
        homogeneous_positive_rate: ratio(homog_pos as f64, sens_trials as f64),
    }
}
