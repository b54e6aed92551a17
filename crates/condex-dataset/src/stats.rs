//! The statistics the paper reports of a collected dataset: positive rate per category and
//! overall, the per-object positive rates behind its statistics figure, and the physics
//! sensitivity (how many grasp labels flip when an object's physics is made homogeneous).

use crate::{Manifest, ObjectRecord, Split, TrialRow};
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

/// Upper edges (m) of the distance bins of [`OutcomeLocality`]; the last bin is open.
pub const LOCALITY_BINS_M: [f64; 4] = [0.01, 0.02, 0.04, 0.06];

/// One distance bin: how the other grasps of an object fared at that distance.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LocalityBin {
    /// Lower and upper edge, m (the last upper edge is infinite, written as null).
    pub from_m: f64,
    pub to_m: Option<f64>,
    /// Pairs counted (for `from_center`: grasps).
    pub count: u64,
    /// Positive rate of the grasps in the bin.
    pub positive_rate: f64,
    /// The same minus their objects' positive rates (over the pairs): what being at this
    /// distance says beyond "this object is easy or hard".
    pub excess: f64,
}

/// What one grasp trial says about an object's other grasps, by where they are: the paper's
/// context is a handful of trials, and a planner can only learn from a failure what the
/// failure says about the grasps it could take next. Computed over every ordered pair of
/// trials of one object (all of an object's trials come from one scene in the collection's
/// protocol, so their world-frame centers are comparable).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OutcomeLocality {
    pub split: Split,
    pub objects: u32,
    /// The other grasps by their distance from a failed grasp.
    pub after_failure: Vec<LocalityBin>,
    /// The other grasps by their distance from a successful grasp.
    pub after_success: Vec<LocalityBin>,
    /// Every grasp by its distance from the mean of its object's grasp centers (where on
    /// the object it is; a 32x32 crop centered on the grasp does not show it).
    pub from_center: Vec<LocalityBin>,
}

#[derive(Default)]
struct BinSums {
    count: u64,
    positives: f64,
    excess: f64,
}

fn bin_of(d_m: f64) -> usize {
    LOCALITY_BINS_M.iter().position(|&edge| d_m < edge).unwrap_or(LOCALITY_BINS_M.len())
}

fn finish(sums: Vec<BinSums>) -> Vec<LocalityBin> {
    sums.into_iter()
        .enumerate()
        .map(|(k, s)| {
            let n = s.count.max(1) as f64;
            LocalityBin {
                from_m: if k == 0 { 0.0 } else { LOCALITY_BINS_M[k - 1] },
                to_m: LOCALITY_BINS_M.get(k).copied(),
                count: s.count,
                positive_rate: s.positives / n,
                excess: s.excess / n,
            }
        })
        .collect()
}

/// [`OutcomeLocality`] of each split present in `rows` (rows are stored object by object;
/// `objects` are the manifest's records). Uses the grasp centers' world x and y. Rows of an
/// object `objects` does not list are left out; rows read through [`crate::Dataset`] have
/// none (the shard reader rejects a row whose object its shard does not list).
pub fn outcome_locality(rows: &[TrialRow], objects: &[ObjectRecord]) -> Vec<OutcomeLocality> {
    use crate::shard::GRASP_FIELDS;
    let col = |name: &str| GRASP_FIELDS.iter().position(|f| *f == name).expect("a grasp field");
    let (cx, cy) = (col("center_x_m"), col("center_y_m"));
    let split_of: BTreeMap<u32, Split> = objects.iter().map(|o| (o.index, o.split)).collect();
    let bins = || (0..=LOCALITY_BINS_M.len()).map(|_| BinSums::default()).collect::<Vec<_>>();
    let mut by_split: BTreeMap<Split, (u32, [Vec<BinSums>; 3])> = BTreeMap::new();
    for object_rows in rows.chunk_by(|a, b| a.object == b.object) {
        let Some(&split) = split_of.get(&object_rows[0].object) else { continue };
        let n = object_rows.len();
        let xy: Vec<[f64; 2]> = object_rows.iter().map(|r| [r.grasp[cx] as f64, r.grasp[cy] as f64]).collect();
        let y: Vec<f64> = object_rows.iter().map(|r| r.label as f64).collect();
        let rate = y.iter().sum::<f64>() / n as f64;
        let mean = xy.iter().fold([0.0, 0.0], |m, p| [m[0] + p[0] / n as f64, m[1] + p[1] / n as f64]);
        let entry = by_split.entry(split).or_insert_with(|| (0, [bins(), bins(), bins()]));
        entry.0 += 1;
        let [after_failure, after_success, from_center] = &mut entry.1;
        let add = |sums: &mut Vec<BinSums>, d_m: f64, label: f64| {
            let s = &mut sums[bin_of(d_m)];
            s.count += 1;
            s.positives += label;
            s.excess += label - rate;
        };
        for i in 0..n {
            add(from_center, (xy[i][0] - mean[0]).hypot(xy[i][1] - mean[1]), y[i]);
            let given = if y[i] > 0.5 { &mut *after_success } else { &mut *after_failure };
            for j in (0..n).filter(|&j| j != i) {
                add(given, (xy[j][0] - xy[i][0]).hypot(xy[j][1] - xy[i][1]), y[j]);
            }
        }
    }
    by_split
        .into_iter()
        .map(|(split, (objects, [f, s, c]))| OutcomeLocality {
            split,
            objects,
            after_failure: finish(f),
            after_success: finish(s),
            from_center: finish(c),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(object: u32, x_m: f32, label: u8) -> TrialRow {
        let mut grasp = [0f32; 8];
        grasp[4] = x_m;
        TrialRow { crop: vec![0.0; 1024], depth_m: 0.6, label, object, result: 0, grasp }
    }

    fn record(index: u32, split: Split) -> ObjectRecord {
        ObjectRecord {
            index,
            name: format!("o{index}"),
            category: "S".into(),
            split,
            candidates: 4,
            trials: 4,
            positives: 2,
            camera_height_m: 0.6,
            sensitivity: None,
        }
    }

    #[test]
    fn locality_bins_the_other_grasps_by_distance_and_subtracts_the_object_rate() {
        // One object: a failure at x = 0 next to a success at 5 mm; far away (10 cm) a
        // success and a failure 5 mm apart. Object rate 0.5.
        let rows = vec![row(0, 0.0, 0), row(0, 0.005, 1), row(0, 0.1, 1), row(0, 0.105, 0)];
        let l = outcome_locality(&rows, &[record(0, Split::Cc)]);
        assert_eq!(l.len(), 1);
        assert_eq!((l[0].split, l[0].objects), (Split::Cc, 1));
        // Within 1 cm of each failure: exactly one success each.
        let near = &l[0].after_failure[0];
        assert_eq!((near.count, near.positive_rate, near.excess), (2, 1.0, 0.5));
        // Beyond 6 cm of each failure: one success, one failure.
        let far = &l[0].after_failure[4];
        assert_eq!((far.count, far.positive_rate, far.excess, far.to_m), (4, 0.5, 0.0, None));
        let near = &l[0].after_success[0];
        assert_eq!((near.count, near.positive_rate, near.excess), (2, 0.0, -0.5));
        // Every grasp lies about 5 cm from the mean center (0.0525): the 4-6 cm bin.
        assert_eq!(l[0].from_center[3].count, 4);
        let total: u64 = l[0].after_failure.iter().chain(&l[0].after_success).map(|b| b.count).sum();
        assert_eq!(total, 12, "every ordered pair once");
    }

    #[test]
    fn objects_the_manifest_does_not_list_are_skipped() {
        let rows = vec![row(7, 0.0, 0), row(7, 0.01, 1)];
        assert!(outcome_locality(&rows, &[record(0, Split::Cc)]).is_empty());
    }
}
