//! The collected grasp-trial dataset on disk: safetensors shards of (crop x, gripper depth
//! z, label y, object, grasp pose) rows plus a JSON manifest; the resumable writer used by
//! `condex collect`, the reader used by training and `condex dataset stats`, the train/IC/CC
//! splits, the statistics the paper reports (and the outcome locality, `stats.rs`), and the
//! deterministic seeding every random stream of the project derives from (`seeds`).
//!
//! Layout of a dataset directory:
//! ```text
//! run.json                    the collection's parameters (checked on resume)
//! shards/shard-00000.safetensors  rows of objects [0, 16), ...; written atomically
//! manifest.json               written last: every object, every shard, the summary
//! ```
//! This crate has no physics in it, so training can read datasets without linking rapier.

pub mod seeds;
mod shard;
mod stats;

pub use shard::{GRASP_FIELDS, ObjectRecord, SHARD_FORMAT, Sensitivity, ShardData, TrialRow, parse_shard, read_shard, write_shard};
pub use stats::{CategoryStats, DatasetStats, LOCALITY_BINS_M, LocalityBin, OutcomeLocality, compute_stats, outcome_locality};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Which evaluation an object serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Meta-training.
    Train,
    /// Held-out instances of training categories (intra-category).
    Ic,
    /// Instances of held-out categories (cross-category).
    Cc,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Ic => "ic",
            Split::Cc => "cc",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "ic" => Ok(Split::Ic),
            "cc" => Ok(Split::Cc),
            other => Err(format!("unknown split `{other}`: use train, ic or cc")),
        }
    }
}

/// Every failure reading or writing a dataset; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid condex dataset file: {message}")]
    Corrupt { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Mismatch { path: PathBuf, message: String },
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_owned(), source }
}

/// Writes `bytes` to `path` atomically (temporary file in the same directory, then rename),
/// so a killed process never leaves a half-written file under the final name.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    use std::io::Write;
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    f.write_all(bytes).map_err(io_err(&tmp))?;
    f.sync_all().map_err(io_err(&tmp))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// The parameters of a collection run; a resumed run must match them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    pub format: String,
    pub dataset: String,
    pub homogeneous: bool,
    /// The objects directory the trials were collected on.
    pub objects_dir: String,
    /// FNV-1a hash of the objects manifest, hex.
    pub objects_manifest_hash: String,
    pub seed: u64,
    pub trials_per_object: u32,
    pub objects_per_shard: u32,
    /// FNV-1a hash of the simulation config's TOML, hex.
    pub sim_config_hash: String,
    pub object_count: u32,
    /// Objects that also run their grasps on the homogeneous twin (physics sensitivity).
    pub sensitivity_every: u32,
    /// The physics engine that ran the trials (`rapier` in runs from before there was a
    /// choice).
    #[serde(default = "rapier")]
    pub engine: String,
}

fn rapier() -> String {
    "rapier".into()
}

pub const RUN_FORMAT: &str = "condex-trials-run/1";
pub const MANIFEST_FORMAT: &str = "condex-trials/1";

/// One shard in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    pub file: String,
    pub first_object: u32,
    pub objects: u32,
    pub rows: u32,
    /// FNV-1a 64 of the whole file, hex: the shard the manifest was written with (absent in
    /// manifests from before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fnv64: Option<String>,
}

/// `manifest.json` of a finished collection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub run: RunInfo,
    pub objects: Vec<ObjectRecord>,
    pub shards: Vec<ShardEntry>,
    pub total_rows: u64,
}

/// FNV-1a 64 of some bytes.
pub fn fnv64(bytes: &[u8]) -> u64 {
    fnv64_continue(FNV64_OFFSET, bytes)
}

/// FNV-1a 64's starting value.
pub(crate) const FNV64_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a 64 of the bytes hashed so far (`h`) followed by `bytes`.
pub(crate) fn fnv64_continue(h: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(h, |h, b| (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// FNV-1a 64 of some bytes, as 16 hex digits.
pub fn fnv_hex(bytes: &[u8]) -> String {
    format!("{:016x}", fnv64(bytes))
}

pub fn shard_file_name(index: u32) -> String {
    format!("shards/shard-{index:05}.safetensors")
}

/// The collection writer: knows which shards exist, writes new ones atomically and the
/// manifest at the end. Every shard holds a fixed range of object indices, so a resumed run
/// redoes exactly the missing ranges and nothing is duplicated.
pub struct DatasetWriter {
    dir: PathBuf,
    run: RunInfo,
}

impl DatasetWriter {
    /// Opens (or starts) a collection in `dir`. If `dir` already holds a run with other
    /// parameters, that is an error naming the differing field.
    pub fn open(dir: &Path, run: RunInfo) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir.join("shards")).map_err(io_err(dir))?;
        let run_path = dir.join("run.json");
        if run_path.exists() {
            let text = condex_files::read_to_string(&run_path, condex_files::CONFIG_MAX_BYTES).map_err(io_err(&run_path))?;
            let old: RunInfo =
                serde_json::from_str(&text).map_err(|e| DatasetError::Corrupt { path: run_path.clone(), message: e.to_string() })?;
            if old != run {
                let (a, b) = (serde_json::to_value(&old).unwrap(), serde_json::to_value(&run).unwrap());
                let field = a
                    .as_object()
                    .unwrap()
                    .iter()
                    .filter(|(k, v)| b.get(k.as_str()) != Some(v))
                    .map(|(k, v)| format!("`{k}` was {v}, now {}", b[k.as_str()]))
                    .collect::<Vec<_>>()
                    .join("; ");
                return Err(DatasetError::Mismatch {
                    path: run_path,
                    message: format!(
                        "this directory holds a collection with other parameters ({field}); \
                         use another --out directory or delete this one"
                    ),
                });
            }
        } else {
            let text = serde_json::to_string_pretty(&run).expect("run info serializes");
            write_atomic(&run_path, text.as_bytes())?;
        }
        // Leftovers of a killed run are never valid shards.
        if let Ok(entries) = std::fs::read_dir(dir.join("shards")) {
            for e in entries.flatten() {
                if e.path().extension().is_some_and(|x| x == "tmp") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        Ok(Self { dir: dir.to_owned(), run })
    }

    pub fn shard_count(&self) -> u32 {
        self.run.object_count.div_ceil(self.run.objects_per_shard)
    }

    /// Object index range of shard `k`.
    pub fn shard_objects(&self, k: u32) -> std::ops::Range<u32> {
        let start = k * self.run.objects_per_shard;
        start..(start + self.run.objects_per_shard).min(self.run.object_count)
    }

    /// Shards not yet written (or damaged: those are collected again; see [`Self::damaged`]).
    pub fn missing_shards(&self) -> Vec<u32> {
        (0..self.shard_count()).filter(|&k| !self.dir.join(shard_file_name(k)).exists() || self.damaged(k).is_some()).collect()
    }

    /// Why written shard `k` cannot be kept (its checksum, its values, or the wrong objects),
    /// if it cannot.
    pub fn damaged(&self, k: u32) -> Option<String> {
        let path = self.dir.join(shard_file_name(k));
        if !path.exists() {
            return None;
        }
        let bytes = match condex_files::read(&path, condex_files::DATA_MAX_BYTES) {
            Ok(b) => b,
            Err(e) => return Some(format!("{}: {e}", path.display())),
        };
        match parse_shard(&path, &bytes) {
            Err(e) => Some(e.to_string()),
            Ok(s) if s.objects.iter().map(|o| o.index).ne(self.shard_objects(k)) => {
                Some(format!("{}: holds other objects than shard {k}'s", path.display()))
            }
            // An older format reads, but a collection finished now is all of this one.
            Ok(_) if !shard::is_current_format(&bytes) => Some(format!("{}: written by an older condex (no checksum)", path.display())),
            Ok(_) => None,
        }
    }

    /// Writes shard `k` (atomically).
    pub fn write(&self, k: u32, data: &ShardData) -> Result<(), DatasetError> {
        let path = self.dir.join(shard_file_name(k));
        write_shard(&path, data)
    }

    /// Reads every shard back and writes `manifest.json`; the collection is then complete.
    pub fn finish(&self) -> Result<Manifest, DatasetError> {
        let mut objects = Vec::new();
        let mut shards = Vec::new();
        let mut total_rows = 0u64;
        for k in 0..self.shard_count() {
            let file = shard_file_name(k);
            let path = self.dir.join(&file);
            let bytes = condex_files::read(&path, condex_files::DATA_MAX_BYTES).map_err(io_err(&path))?;
            let data = parse_shard(&path, &bytes)?;
            let range = self.shard_objects(k);
            shards.push(ShardEntry {
                file,
                first_object: range.start,
                objects: range.len() as u32,
                rows: data.rows.len() as u32,
                fnv64: Some(fnv_hex(&bytes)),
            });
            total_rows += data.rows.len() as u64;
            objects.extend(data.objects);
        }
        if total_rows == 0 {
            return Err(DatasetError::Mismatch {
                path: self.dir.clone(),
                message: format!(
                    "no trial on any of its {} objects (no grasp candidate was found on any): check the camera and sampler of the simulation config; manifest.json is not written",
                    objects.len()
                ),
            });
        }
        let manifest = Manifest { format: MANIFEST_FORMAT.into(), run: self.run.clone(), objects, shards, total_rows };
        let text = serde_json::to_string_pretty(&manifest).expect("manifest serializes");
        write_atomic(&self.dir.join("manifest.json"), text.as_bytes())?;
        Ok(manifest)
    }
}

/// A finished dataset, opened for reading.
pub struct Dataset {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

impl Dataset {
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join("manifest.json");
        let text = condex_files::read_to_string(&path, condex_files::INDEX_MAX_BYTES).map_err(|source| match source.kind() {
            std::io::ErrorKind::NotFound => DatasetError::Mismatch {
                path: path.clone(),
                message: "no manifest.json: this is not a finished collection (run or resume `condex collect` on it)".into(),
            },
            _ => DatasetError::Io { path: path.clone(), source },
        })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| DatasetError::Corrupt { path: path.clone(), message: e.to_string() })?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(DatasetError::Mismatch {
                path,
                message: format!("format `{}`, this build reads `{MANIFEST_FORMAT}`", manifest.format),
            });
        }
        // Each shard is the one its place names, inside the dataset (never a path elsewhere),
        // and the objects and rows add up.
        for (k, e) in manifest.shards.iter().enumerate() {
            if e.file != shard_file_name(k as u32) {
                return Err(DatasetError::Mismatch {
                    path,
                    message: format!("shards[{k}].file is {:?}, not {:?}", e.file, shard_file_name(k as u32)),
                });
            }
        }
        let objects: u64 = manifest.shards.iter().map(|e| e.objects as u64).sum();
        let rows: u64 = manifest.shards.iter().map(|e| e.rows as u64).sum();
        if objects != manifest.objects.len() as u64 || rows != manifest.total_rows {
            return Err(DatasetError::Mismatch {
                path,
                message: format!(
                    "its shards hold {objects} objects and {rows} rows, it lists {} objects and total_rows {}",
                    manifest.objects.len(),
                    manifest.total_rows
                ),
            });
        }
        Ok(Self { dir: dir.to_owned(), manifest })
    }

    /// Reads one shard; its file is checked against the manifest: its hash, its rows, and its
    /// objects' records (the manifest's figures are the shards', so `dataset stats` says what
    /// the rows hold).
    pub fn shard(&self, k: usize) -> Result<ShardData, DatasetError> {
        let entry = &self.manifest.shards[k];
        let path = self.dir.join(&entry.file);
        let bytes = condex_files::read(&path, condex_files::DATA_MAX_BYTES).map_err(io_err(&path))?;
        if let Some(expected) = &entry.fnv64
            && fnv_hex(&bytes) != *expected
        {
            return Err(DatasetError::Mismatch {
                path,
                message: format!("hash {}, the manifest says {expected}: not the shard this dataset was finished with", fnv_hex(&bytes)),
            });
        }
        let data = parse_shard(&path, &bytes)?;
        let before: usize = self.manifest.shards[..k].iter().map(|s| s.objects as usize).sum();
        let listed = self.manifest.objects.get(before..before + entry.objects as usize);
        if listed.is_some_and(|l| l != data.objects.as_slice()) || listed.is_none() {
            return Err(DatasetError::Mismatch {
                path,
                message: "its objects' records differ from manifest.json's (a changed or swapped file)".into(),
            });
        }
        if data.rows.len() as u32 != entry.rows || data.objects.len() as u32 != entry.objects {
            return Err(DatasetError::Mismatch {
                path,
                message: format!(
                    "holds {} rows of {} objects, the manifest says {} rows of {}",
                    data.rows.len(),
                    data.objects.len(),
                    entry.rows,
                    entry.objects
                ),
            });
        }
        Ok(data)
    }

    /// Every row of the dataset, in object order.
    pub fn rows(&self) -> Result<Vec<TrialRow>, DatasetError> {
        let mut rows = Vec::with_capacity(self.manifest.total_rows as usize);
        for k in 0..self.manifest.shards.len() {
            rows.extend(self.shard(k)?.rows);
        }
        Ok(rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(objects: u32) -> RunInfo {
        RunInfo {
            format: RUN_FORMAT.into(),
            dataset: "letters".into(),
            homogeneous: false,
            objects_dir: "objects".into(),
            engine: "rapier".into(),
            objects_manifest_hash: "0".into(),
            seed: 1,
            trials_per_object: 4,
            objects_per_shard: 2,
            sim_config_hash: "0".into(),
            object_count: objects,
            sensitivity_every: 0,
        }
    }

    /// Shard `k` of a run of 2 objects a shard, 4 trials each.
    fn shard(k: u32, seed: f32) -> ShardData {
        let mut d = ShardData::default();
        for o in 2 * k..2 * k + 2 {
            d.objects.push(ObjectRecord {
                index: o,
                name: format!("obj{o}"),
                category: "L".into(),
                split: Split::Train,
                candidates: 40,
                trials: 4,
                positives: 2,
                camera_height_m: 0.6,
                sensitivity: None,
            });
            for r in 0..4u8 {
                d.rows.push(TrialRow {
                    crop: vec![0.5 + seed; 1024],
                    depth_m: 0.55,
                    label: r % 2,
                    object: o,
                    result: r % 2,
                    grasp: [0.1; 8],
                });
            }
        }
        d
    }

    #[test]
    fn a_damaged_shard_is_collected_again_and_a_swapped_one_is_refused_on_read() {
        let dir = tempfile::tempdir().unwrap();
        let w = DatasetWriter::open(dir.path(), run(4)).unwrap();
        assert_eq!(w.missing_shards(), [0, 1]);
        w.write(0, &shard(0, 0.0)).unwrap();
        w.write(1, &shard(1, 0.0)).unwrap();
        assert!(w.missing_shards().is_empty());
        // One flipped bit in a crop: a resumed collection redoes that shard.
        let path = dir.path().join(shard_file_name(1));
        let good = std::fs::read(&path).unwrap();
        let mut bad = good.clone();
        let at = bad.len() - 3000;
        bad[at] ^= 0x10;
        std::fs::write(&path, &bad).unwrap();
        assert_eq!(w.missing_shards(), [1]);
        std::fs::write(&path, &good).unwrap();
        let manifest = w.finish().unwrap();
        assert!(manifest.shards.iter().all(|s| s.fnv64.is_some()));
        let d = Dataset::open(dir.path()).unwrap();
        assert_eq!(d.rows().unwrap().len(), 16);
        // A valid shard, but not the one the dataset was finished with.
        w.write(1, &shard(1, 0.25)).unwrap();
        let e = Dataset::open(dir.path()).unwrap().rows().unwrap_err().to_string();
        assert!(e.contains("shard-00001") && e.contains("the manifest says"), "{e}");
        // The manifest's records edited (its positive rates are what `dataset stats` shows).
        std::fs::write(&path, &good).unwrap();
        let text = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
        let mut m: Manifest = serde_json::from_str(&text).unwrap();
        m.objects[2].positives = 4;
        std::fs::write(dir.path().join("manifest.json"), serde_json::to_string(&m).unwrap()).unwrap();
        let e = Dataset::open(dir.path()).unwrap().rows().unwrap_err().to_string();
        assert!(e.contains("shard-00001") && e.contains("records differ"), "{e}");
        // A shard path out of the dataset, and totals that do not add up.
        m.objects[2].positives = 2;
        let mut out = m.clone();
        out.shards[1].file = "../../../etc/passwd".into();
        std::fs::write(dir.path().join("manifest.json"), serde_json::to_string(&out).unwrap()).unwrap();
        let e = Dataset::open(dir.path()).err().unwrap().to_string();
        assert!(e.contains("shards[1].file"), "{e}");
        let mut total = m.clone();
        total.total_rows = 17;
        std::fs::write(dir.path().join("manifest.json"), serde_json::to_string(&total).unwrap()).unwrap();
        assert!(Dataset::open(dir.path()).err().unwrap().to_string().contains("total_rows 17"));
    }

    #[test]
    fn a_collection_of_no_trial_writes_no_manifest() {
        let dir = tempfile::tempdir().unwrap();
        let w = DatasetWriter::open(dir.path(), run(2)).unwrap();
        let mut empty = shard(0, 0.0);
        empty.rows.clear();
        for o in &mut empty.objects {
            (o.trials, o.positives) = (0, 0);
        }
        w.write(0, &empty).unwrap();
        assert!(w.missing_shards().is_empty(), "an empty shard is a valid shard");
        let e = w.finish().unwrap_err().to_string();
        assert!(e.contains("no trial"), "{e}");
        assert!(!dir.path().join("manifest.json").exists());
    }

    #[test]
    fn the_fuzz_seed_manifest_opens_with_its_shard() {
        let dir = tempfile::tempdir().unwrap();
        let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
        std::fs::create_dir_all(dir.path().join("shards")).unwrap();
        std::fs::copy(fuzz.join("shard/two-rows-checked.safetensors"), dir.path().join(shard_file_name(0))).unwrap();
        std::fs::copy(fuzz.join("manifest/one-shard.json"), dir.path().join("manifest.json")).unwrap();
        assert_eq!(Dataset::open(dir.path()).unwrap().rows().unwrap().len(), 2);
    }
}
