//! One shard: the trials of a fixed range of objects, as safetensors.
//!
//! Tensors (N rows): `crop` f32 [N, 32, 32] (meters), `depth_m` f32 [N] (gripper depth z),
//! `label` u8 [N] (1 = success), `object` u32 [N] (index into the manifest's objects),
//! `result` u8 [N] (the trial result code), `grasp` f32 [N, 8] (see [`GRASP_FIELDS`]).
//! The header's `condex` metadata key holds the shard's object records as JSON.

use crate::{DatasetError, Split, io_err, write_atomic};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

pub const SHARD_FORMAT: &str = "condex-shard/2";
/// Shards from before the checksum: read, with every check but the checksum.
const SHARD_FORMAT_UNCHECKED: &str = "condex-shard/1";
/// The tensors in the order the checksum takes their data.
const TENSORS: [&str; 6] = ["crop", "depth_m", "grasp", "label", "object", "result"];
const CROP: usize = 32;

/// Columns of the `grasp` tensor.
pub const GRASP_FIELDS: [&str; 8] =
    ["center_u_px", "center_v_px", "angle_rad", "width_m", "center_x_m", "center_y_m", "center_z_m", "axis_yaw_rad"];

/// One grasp trial.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialRow {
    /// 32x32 grasp-aligned depth crop, row-major, meters.
    pub crop: Vec<f32>,
    pub depth_m: f32,
    pub label: u8,
    pub object: u32,
    pub result: u8,
    pub grasp: [f32; 8],
}

/// The physics sensitivity of one object: its grasps re-run on the homogeneous twin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensitivity {
    pub trials: u32,
    pub flips: u32,
    pub homogeneous_positives: u32,
}

/// What the dataset knows of one object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectRecord {
    pub index: u32,
    pub name: String,
    pub category: String,
    pub split: Split,
    pub candidates: u32,
    pub trials: u32,
    pub positives: u32,
    pub camera_height_m: f64,
    #[serde(default)]
    pub sensitivity: Option<Sensitivity>,
}

/// A shard in memory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShardData {
    pub objects: Vec<ObjectRecord>,
    pub rows: Vec<TrialRow>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ShardMeta {
    format: String,
    objects: Vec<ObjectRecord>,
    /// FNV-1a 64 (hex) over the tensors' data in [`TENSORS`] order, then the JSON of
    /// `objects` (absent in `condex-shard/1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    checksum: Option<String>,
}

fn bytes_of<T: Copy>(values: &[T], to_le: impl Fn(T) -> Vec<u8>) -> Vec<u8> {
    values.iter().flat_map(|&v| to_le(v)).collect()
}

/// Writes a shard atomically.
pub fn write_shard(path: &Path, data: &ShardData) -> Result<(), DatasetError> {
    let n = data.rows.len();
    let crop: Vec<f32> = data.rows.iter().flat_map(|r| r.crop.iter().copied()).collect();
    if crop.len() != n * CROP * CROP {
        return Err(DatasetError::Mismatch { path: path.to_owned(), message: format!("a row's crop is not {CROP}x{CROP}") });
    }
    let depth: Vec<f32> = data.rows.iter().map(|r| r.depth_m).collect();
    let label: Vec<u8> = data.rows.iter().map(|r| r.label).collect();
    let object: Vec<u32> = data.rows.iter().map(|r| r.object).collect();
    let result: Vec<u8> = data.rows.iter().map(|r| r.result).collect();
    let grasp: Vec<f32> = data.rows.iter().flat_map(|r| r.grasp).collect();
    let buffers = [
        ("crop", Dtype::F32, vec![n, CROP, CROP], bytes_of(&crop, |v| v.to_le_bytes().to_vec())),
        ("depth_m", Dtype::F32, vec![n], bytes_of(&depth, |v| v.to_le_bytes().to_vec())),
        ("grasp", Dtype::F32, vec![n, GRASP_FIELDS.len()], bytes_of(&grasp, |v| v.to_le_bytes().to_vec())),
        ("label", Dtype::U8, vec![n], label),
        ("object", Dtype::U32, vec![n], bytes_of(&object, |v| v.to_le_bytes().to_vec())),
        ("result", Dtype::U8, vec![n], result),
    ];
    let views: Vec<(&str, TensorView)> = buffers
        .iter()
        .map(|(name, dtype, shape, bytes)| (*name, TensorView::new(*dtype, shape.clone(), bytes).expect("consistent tensor")))
        .collect();
    let by_name = |name: &str| &buffers.iter().find(|b| b.0 == name).expect("a tensor of TENSORS").3[..];
    let checksum = checksum(TENSORS.iter().map(|n| by_name(n)), &data.objects);
    let meta = ShardMeta { format: SHARD_FORMAT.into(), objects: data.objects.clone(), checksum: Some(checksum) };
    // One metadata key: safetensors writes a map's keys in its iteration order, and the same
    // data must make the same bytes.
    let info = HashMap::from([("condex".to_string(), serde_json::to_string(&meta).expect("meta serializes"))]);
    let bytes =
        safetensors::serialize(views, Some(info)).map_err(|e| DatasetError::Corrupt { path: path.to_owned(), message: e.to_string() })?;
    write_atomic(path, &bytes)
}

fn corrupt(path: &Path, message: impl Into<String>) -> DatasetError {
    DatasetError::Corrupt { path: path.to_owned(), message: message.into() }
}

/// Reads and checks a shard; a truncated or inconsistent file is an error naming it.
/// FNV-1a 64 over `tensors` in order, then the JSON of `objects`, as 16 hex digits.
fn checksum<'a>(tensors: impl Iterator<Item = &'a [u8]>, objects: &[ObjectRecord]) -> String {
    let objects = serde_json::to_vec(objects).expect("records serialize");
    let h = tensors.fold(crate::FNV64_OFFSET, crate::fnv64_continue);
    format!("{:016x}", crate::fnv64_continue(h, &objects))
}

/// Whether a shard file is of this build's format (with its checksum): what a resumed
/// collection keeps.
pub(crate) fn is_current_format(bytes: &[u8]) -> bool {
    SafeTensors::read_metadata(bytes)
        .ok()
        .and_then(|(_, m)| m.metadata().as_ref().and_then(|m| m.get("condex")).cloned())
        .and_then(|text| serde_json::from_str::<ShardMeta>(&text).ok())
        .is_some_and(|meta| meta.format == SHARD_FORMAT)
}

pub fn read_shard(path: &Path) -> Result<ShardData, DatasetError> {
    let bytes = condex_files::read(path, condex_files::DATA_MAX_BYTES).map_err(io_err(path))?;
    parse_shard(path, &bytes)
}

/// A shard from its file's bytes (`path` names it in errors): its checksum, every tensor's
/// type and shape, every value in range (labels 0 or 1, finite crops, depths and grasp
/// fields, rows of the shard's objects), and each object's trials and positives as its rows
/// count them.
pub fn parse_shard(path: &Path, bytes: &[u8]) -> Result<ShardData, DatasetError> {
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(path, e.to_string()))?;
    let meta_text =
        metadata.metadata().as_ref().and_then(|m| m.get("condex")).ok_or_else(|| corrupt(path, "the header has no `condex` metadata"))?;
    let meta: ShardMeta = serde_json::from_str(meta_text).map_err(|e| corrupt(path, format!("metadata: {e}")))?;
    if meta.format != SHARD_FORMAT && meta.format != SHARD_FORMAT_UNCHECKED {
        return Err(corrupt(path, format!("shard format `{}`, this build reads `{SHARD_FORMAT}`", meta.format)));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(path, e.to_string()))?;
    if meta.format == SHARD_FORMAT {
        let stored = meta.checksum.as_deref().ok_or_else(|| corrupt(path, "no checksum"))?;
        let data: Vec<&[u8]> =
            TENSORS.iter().map(|n| st.tensor(n).map(|t| t.data())).collect::<Result<_, _>>().map_err(|e| corrupt(path, e.to_string()))?;
        let computed = checksum(data.into_iter(), &meta.objects);
        if computed != stored {
            return Err(corrupt(
                path,
                format!(
                    "checksum {computed}, written {stored}: the file changed after it was written (a resumed `condex collect` collects it again)"
                ),
            ));
        }
    }
    let get = |name: &str, dtype: Dtype, tail: &[usize]| -> Result<TensorView, DatasetError> {
        let t = st.tensor(name).map_err(|_| corrupt(path, format!("missing tensor `{name}`")))?;
        if t.dtype() != dtype || t.shape().len() != tail.len() + 1 || &t.shape()[1..] != tail {
            return Err(corrupt(path, format!("tensor `{name}` is {:?} {:?}, expected {dtype:?} [N, {tail:?}]", t.dtype(), t.shape())));
        }
        Ok(t)
    };
    let crop = get("crop", Dtype::F32, &[CROP, CROP])?;
    let n = crop.shape()[0];
    let tensors = [
        get("depth_m", Dtype::F32, &[])?,
        get("label", Dtype::U8, &[])?,
        get("object", Dtype::U32, &[])?,
        get("result", Dtype::U8, &[])?,
        get("grasp", Dtype::F32, &[GRASP_FIELDS.len()])?,
    ];
    if tensors.iter().any(|t| t.shape()[0] != n) {
        return Err(corrupt(path, "tensors disagree on the number of rows"));
    }
    let f32s = |t: &TensorView| -> Vec<f32> { t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect() };
    let crops = f32s(&crop);
    let depth = f32s(&tensors[0]);
    let label = tensors[1].data();
    let object: Vec<u32> = tensors[2].data().chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let result = tensors[3].data();
    let grasp = f32s(&tensors[4]);
    // Per object: (rows, positives) as the rows count them.
    let mut counted: HashMap<u32, (u32, u32)> = meta.objects.iter().map(|o| (o.index, (0, 0))).collect();
    let mut rows = Vec::with_capacity(n);
    for i in 0..n {
        if label[i] > 1 {
            return Err(corrupt(path, format!("row {i}: label {} is not 0 or 1", label[i])));
        }
        let Some(count) = counted.get_mut(&object[i]) else {
            return Err(corrupt(path, format!("row {i}: object {} is not among the shard's objects", object[i])));
        };
        count.0 += 1;
        count.1 += label[i] as u32;
        let mut g = [0.0f32; 8];
        g.copy_from_slice(&grasp[i * 8..i * 8 + 8]);
        if let Some(f) = g.iter().position(|v| !v.is_finite()) {
            return Err(corrupt(path, format!("row {i}: grasp field `{}` is {}", GRASP_FIELDS[f], g[f])));
        }
        if !(depth[i].is_finite() && depth[i] > 0.0) {
            return Err(corrupt(path, format!("row {i}: depth_m {} is not a positive distance", depth[i])));
        }
        if crops[i * CROP * CROP..(i + 1) * CROP * CROP].iter().any(|v| !v.is_finite()) {
            return Err(corrupt(path, format!("row {i}: its depth crop is not finite")));
        }
        rows.push(TrialRow {
            crop: crops[i * CROP * CROP..(i + 1) * CROP * CROP].to_vec(),
            depth_m: depth[i],
            label: label[i],
            object: object[i],
            result: result[i],
            grasp: g,
        });
    }
    for o in &meta.objects {
        let (trials, positives) = counted[&o.index];
        if (trials, positives) != (o.trials, o.positives) {
            return Err(corrupt(
                path,
                format!(
                    "object {} ({}): its record says {} trials and {} positives, its rows {trials} and {positives}",
                    o.index, o.name, o.trials, o.positives
                ),
            ));
        }
    }
    Ok(ShardData { objects: meta.objects, rows })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn sample_shard(objects: u32, rows_per: u32) -> ShardData {
        let mut d = ShardData::default();
        for o in 0..objects {
            d.objects.push(ObjectRecord {
                index: o,
                name: format!("obj{o}"),
                category: "L".into(),
                split: Split::Train,
                candidates: 40,
                trials: rows_per,
                positives: rows_per / 2,
                camera_height_m: 0.6,
                sensitivity: None,
            });
            for r in 0..rows_per {
                d.rows.push(TrialRow {
                    crop: (0..1024).map(|i| 0.5 + i as f32 * 1e-4 + o as f32).collect(),
                    depth_m: 0.55 + r as f32 * 1e-3,
                    label: (r % 2) as u8,
                    object: o,
                    result: (r % 2) as u8,
                    grasp: [r as f32; 8],
                });
            }
        }
        d
    }

    #[test]
    fn round_trips_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.safetensors");
        let data = sample_shard(3, 5);
        write_shard(&path, &data).unwrap();
        assert_eq!(read_shard(&path).unwrap(), data);
        let first = std::fs::read(&path).unwrap();
        write_shard(&path, &data).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), first, "same data, same bytes");
    }

    #[test]
    fn empty_shards_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.safetensors");
        let data = sample_shard(2, 0);
        write_shard(&path, &data).unwrap();
        assert_eq!(read_shard(&path).unwrap(), data);
    }

    #[test]
    fn a_truncated_shard_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.safetensors");
        write_shard(&path, &sample_shard(2, 4)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
        let err = read_shard(&path).unwrap_err().to_string();
        assert!(err.contains("cut.safetensors"), "{err}");
        std::fs::write(&path, &bytes[..5]).unwrap();
        let err = read_shard(&path).unwrap_err().to_string();
        assert!(err.contains("cut.safetensors"), "{err}");
    }

    #[test]
    fn a_flipped_bit_anywhere_in_a_shard_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.safetensors");
        write_shard(&path, &sample_shard(2, 4)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let mut accepted = Vec::new();
        for i in (0..bytes.len()).step_by(3) {
            for bit in [0u8, 3, 7] {
                let mut b = bytes.clone();
                b[i] ^= 1 << bit;
                if parse_shard(&path, &b).is_ok() {
                    accepted.push((i, bit));
                }
            }
        }
        assert!(
            accepted.is_empty(),
            "{} of {} flips read as a valid shard: {:?}",
            accepted.len(),
            bytes.len(),
            &accepted[..accepted.len().min(10)]
        );
    }

    #[test]
    fn values_out_of_range_and_records_that_disagree_with_the_rows_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.safetensors");
        let mut data = sample_shard(2, 4);
        data.rows[3].grasp[3] = f32::NAN;
        write_shard(&path, &data).unwrap();
        let e = read_shard(&path).unwrap_err().to_string();
        assert!(e.contains("row 3") && e.contains("width_m"), "{e}");
        let mut data = sample_shard(2, 4);
        data.rows[1].depth_m = -0.5;
        write_shard(&path, &data).unwrap();
        assert!(read_shard(&path).unwrap_err().to_string().contains("depth_m"));
        // A label flipped before the shard was written (so its checksum holds): the object's
        // record no longer counts its rows' positives.
        let mut data = sample_shard(2, 4);
        data.rows[5].label ^= 1;
        write_shard(&path, &data).unwrap();
        let e = read_shard(&path).unwrap_err().to_string();
        assert!(e.contains("object 1") && e.contains("positives"), "{e}");
    }

    #[test]
    fn the_fuzz_seeds_read_as_written() {
        let seeds = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/shard");
        assert_eq!(read_shard(&seeds.join("two-rows-checked.safetensors")).unwrap().rows.len(), 2);
        // Two rows cut from a real shard of `condex-shard/1` (no checksum): everything parses up
        // to the object's record, which counts all 30 of its trials.
        let e = read_shard(&seeds.join("two-rows.safetensors")).unwrap_err().to_string();
        assert!(e.contains("30 trials") && e.contains("its rows 2"), "{e}");
    }
}
