//! A collected dataset as tensors: every trial's crop and gripper depth, its label, and each
//! object's span of rows (rows are stored object by object).

use crate::ModelError;
use crate::net::Normalization;
use candle_core::{Device, Tensor};
use condex_dataset::{Dataset, Split};

/// One object's rows.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSpan {
    pub index: u32,
    pub category: String,
    pub split: Split,
    pub start: usize,
    pub len: usize,
}

/// Every trial of a dataset, in memory.
pub struct TrialTable {
    /// [N, 1, 32, 32], meters.
    pub crops: Tensor,
    /// [N, 1], meters.
    pub depth_m: Tensor,
    pub labels: Vec<u8>,
    pub objects: Vec<ObjectSpan>,
    crops_host: Vec<f32>,
    depth_host: Vec<f32>,
}

impl TrialTable {
    pub fn load(dataset: &Dataset, device: &Device) -> Result<Self, ModelError> {
        Self::from_rows(dataset, &dataset.rows()?, device)
    }

    /// The table of `rows`, read from `dataset` (for a caller that needs the rows' other
    /// fields as well).
    pub fn from_rows(dataset: &Dataset, rows: &[condex_dataset::TrialRow], device: &Device) -> Result<Self, ModelError> {
        let n = rows.len();
        let mut crops = Vec::with_capacity(n * 1024);
        let mut depth = Vec::with_capacity(n);
        let mut labels = Vec::with_capacity(n);
        let mut objects: Vec<ObjectSpan> = Vec::new();
        let records: std::collections::HashMap<u32, &condex_dataset::ObjectRecord> =
            dataset.manifest.objects.iter().map(|o| (o.index, o)).collect();
        for (i, r) in rows.iter().enumerate() {
            crops.extend_from_slice(&r.crop);
            depth.push(r.depth_m);
            labels.push(r.label);
            match objects.last_mut() {
                Some(o) if o.index == r.object => o.len += 1,
                _ => {
                    let rec = records.get(&r.object).ok_or_else(|| ModelError::Data {
                        path: dataset.dir.clone(),
                        message: format!("row {i} names object {} which the manifest does not list", r.object),
                    })?;
                    objects.push(ObjectSpan { index: r.object, category: rec.category.clone(), split: rec.split, start: i, len: 1 });
                }
            }
        }
        if crops.iter().chain(&depth).any(|v| !v.is_finite()) {
            return Err(ModelError::Data { path: dataset.dir.clone(), message: "a crop or depth is NaN or infinite".into() });
        }
        Self::from_parts(crops, depth, labels, objects, device)
    }

    /// A table from rows in memory (tests, synthetic data).
    pub fn from_parts(
        crops: Vec<f32>,
        depth_m: Vec<f32>,
        labels: Vec<u8>,
        objects: Vec<ObjectSpan>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let n = labels.len();
        Ok(Self {
            crops: Tensor::from_slice(&crops, (n, 1, 32, 32), device)?,
            depth_m: Tensor::from_slice(&depth_m, (n, 1), device)?,
            labels,
            objects,
            crops_host: crops,
            depth_host: depth_m,
        })
    }

    /// Scalar mean and standard deviation of crops and depths over `objects`' rows.
    pub fn normalization(&self, objects: &[&ObjectSpan]) -> Normalization {
        let (mut s, mut s2, mut n) = (0f64, 0f64, 0f64);
        let (mut z, mut z2, mut m) = (0f64, 0f64, 0f64);
        for o in objects {
            for row in o.start..o.start + o.len {
                for &v in &self.crops_host[row * 1024..(row + 1) * 1024] {
                    s += v as f64;
                    s2 += (v as f64).powi(2);
                }
                n += 1024.0;
                let d = self.depth_host[row] as f64;
                z += d;
                z2 += d * d;
                m += 1.0;
            }
        }
        let std = |sum: f64, sq: f64, count: f64| ((sq / count - (sum / count).powi(2)).max(1e-12)).sqrt();
        Normalization { im_mean: (s / n) as f32, im_std: std(s, s2, n) as f32, pose_mean: (z / m) as f32, pose_std: std(z, z2, m) as f32 }
    }

    pub fn crop(&self, row: usize) -> &[f32] {
        &self.crops_host[row * 1024..(row + 1) * 1024]
    }

    pub fn depth(&self, row: usize) -> f32 {
        self.depth_host[row]
    }
}
