//! An object set on disk (`condex objects generate`): one URDF (Letters) or MJCF (Bottles)
//! file per instance under `<category>/`, and `objects.json` listing every instance with its
//! category, seed, split, total mass, center of mass and per-part physics. The same seed
//! gives byte-identical files.

use crate::config::SimConfig;
use crate::object::{DatasetKind, ObjectModel, PartShape};
use crate::seeds::{derive_seed, rng_for};
use crate::{SimError, bottles, letters, mjcf, urdf};
use condex_dataset::Split;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const OBJECTS_FORMAT: &str = "condex-objects/1";
pub const MANIFEST_FILE: &str = "objects.json";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartSummary {
    pub name: String,
    pub shape: PartShape,
    pub position_m: [f64; 3],
    pub mass_kg: f64,
    pub density_kg_m3: f64,
    pub friction: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectEntry {
    pub name: String,
    /// Relative to the object set's directory.
    pub file: String,
    pub category: String,
    pub instance: u32,
    pub seed: u64,
    pub split: Split,
    pub total_mass_kg: f64,
    pub center_of_mass_m: [f64; 3],
    pub parts: Vec<PartSummary>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectsManifest {
    pub format: String,
    pub dataset: DatasetKind,
    pub homogeneous: bool,
    pub seed: u64,
    pub categories: Vec<String>,
    pub cross_category: Vec<String>,
    pub objects: Vec<ObjectEntry>,
}

/// The instances of a dataset with their splits, generated in memory.
pub fn generate(
    dataset: DatasetKind,
    homogeneous: bool,
    instances_per_category: Option<u32>,
    seed: u64,
    config: &SimConfig,
) -> Vec<(ObjectModel, Split)> {
    let (categories, cross, per_category, ic_fraction): (Vec<String>, &[String], u32, f64) = match dataset {
        DatasetKind::Letters => (
            config.letters.categories.clone(),
            &config.letters.cross_category,
            instances_per_category.unwrap_or(config.letters.instances_per_category),
            config.letters.ic_fraction,
        ),
        DatasetKind::Bottles => (
            bottles::SHAPES.iter().map(|s| s.to_string()).collect(),
            &config.bottles.cross_category,
            instances_per_category.unwrap_or(config.bottles.variants_per_shape),
            config.bottles.ic_fraction,
        ),
    };
    let mut out = Vec::new();
    for category in &categories {
        // Which instances of a training category are held out for IC.
        let mut order: Vec<u32> = (0..per_category).collect();
        order.shuffle(&mut rng_for(seed, &[dataset.name(), category, "ic-split"]));
        let held = ((per_category as f64 * ic_fraction).round() as usize).min(per_category as usize);
        let ic: std::collections::HashSet<u32> = order[..held].iter().copied().collect();
        for instance in 0..per_category {
            let inst = instance.to_string();
            let object_seed = derive_seed(seed, &[dataset.name(), category, &inst]);
            let mut rng = rng_for(object_seed, &["shape"]);
            let object = match dataset {
                DatasetKind::Letters => letters::generate(category, instance, object_seed, &config.letters, &mut rng),
                DatasetKind::Bottles => bottles::generate(category, instance, object_seed, &config.bottles, &mut rng),
            }
            .expect("categories are validated against the generators");
            let object = if homogeneous { object.homogenized() } else { object };
            let split = if cross.contains(category) {
                Split::Cc
            } else if ic.contains(&instance) {
                Split::Ic
            } else {
                Split::Train
            };
            out.push((object, split));
        }
    }
    out
}

fn entry(object: &ObjectModel, split: Split, file: String) -> ObjectEntry {
    let m = object.mass_properties();
    ObjectEntry {
        name: object.name.clone(),
        file,
        category: object.category.clone(),
        instance: object.instance,
        seed: object.seed,
        split,
        total_mass_kg: m.mass_kg,
        center_of_mass_m: m.center_of_mass_m.coords.into(),
        parts: object
            .parts
            .iter()
            .map(|p| PartSummary {
                name: p.name.clone(),
                shape: p.shape,
                position_m: p.object_from_part.translation.vector.into(),
                mass_kg: p.mass_kg(),
                density_kg_m3: p.density_kg_m3,
                friction: p.friction,
            })
            .collect(),
    }
}

/// The file text of an object in its dataset's format.
pub fn object_file_text(object: &ObjectModel) -> String {
    match object.dataset {
        DatasetKind::Letters => urdf::write_urdf(&object.name, &object.parts),
        DatasetKind::Bottles => mjcf::write_mjcf(&object.name, &object.parts),
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io { path: path.to_owned(), source }
}

/// Writes an object set into `dir`; returns its manifest.
pub fn write_objects(
    dir: &Path,
    dataset: DatasetKind,
    homogeneous: bool,
    seed: u64,
    objects: &[(ObjectModel, Split)],
    config: &SimConfig,
) -> Result<ObjectsManifest, SimError> {
    let mut entries = Vec::with_capacity(objects.len());
    for (object, split) in objects {
        let file = format!("{}/{}.{}", object.category, object.name, dataset.file_extension());
        let path = dir.join(&file);
        std::fs::create_dir_all(path.parent().expect("has a parent")).map_err(io(dir))?;
        std::fs::write(&path, object_file_text(object)).map_err(io(&path))?;
        entries.push(entry(object, *split, file));
    }
    let (categories, cross_category) = match dataset {
        DatasetKind::Letters => (config.letters.categories.clone(), config.letters.cross_category.clone()),
        DatasetKind::Bottles => (bottles::SHAPES.iter().map(|s| s.to_string()).collect(), config.bottles.cross_category.clone()),
    };
    let manifest =
        ObjectsManifest { format: OBJECTS_FORMAT.into(), dataset, homogeneous, seed, categories, cross_category, objects: entries };
    let path = dir.join(MANIFEST_FILE);
    let text = serde_json::to_string_pretty(&manifest).expect("manifest serializes") + "\n";
    std::fs::write(&path, text).map_err(io(&path))?;
    Ok(manifest)
}

/// The first place where two JSON values differ (numbers by more than 1e-6 of their size,
/// and 1e-9), as a dotted path; `None` when they agree.
fn differs(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> Option<String> {
    use serde_json::Value;
    let here = |k: &str| if at.is_empty() { k.to_string() } else { format!("{at}.{k}") };
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64()?, y.as_f64()?);
            ((x - y).abs() > 1e-6 * x.abs().max(y.abs()) + 1e-9).then(|| at.to_string())
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            x.iter().zip(y).enumerate().find_map(|(i, (x, y))| differs(x, y, &format!("{at}[{i}]")))
        }
        (Value::Object(x), Value::Object(y)) if x.len() == y.len() => {
            x.iter().find_map(|(k, v)| y.get(k).map_or_else(|| Some(here(k)), |w| differs(v, w, &here(k))))
        }
        _ => (a != b).then(|| at.to_string()),
    }
}

/// An object set read back from disk.
pub struct ObjectSet {
    pub dir: PathBuf,
    pub manifest: ObjectsManifest,
    /// The manifest file's bytes (hashed into a collection's run parameters).
    pub manifest_bytes: Vec<u8>,
    /// Each object read from its file, with the manifest's identity.
    pub objects: Vec<(ObjectModel, Split)>,
}

impl ObjectSet {
    /// Reads `objects.json` and every object file, checking each file against its entry.
    pub fn load(dir: &Path) -> Result<Self, SimError> {
        let path = dir.join(MANIFEST_FILE);
        let bytes = condex_files::read(&path, condex_files::INDEX_MAX_BYTES).map_err(|source| match source.kind() {
            std::io::ErrorKind::NotFound => SimError::Objects {
                path: path.clone(),
                message: "not found: generate objects first (`condex objects generate --dataset letters --out DIR`)".into(),
            },
            _ => SimError::Io { path: path.clone(), source },
        })?;
        let manifest: ObjectsManifest =
            serde_json::from_slice(&bytes).map_err(|e| SimError::Objects { path: path.clone(), message: e.to_string() })?;
        if manifest.format != OBJECTS_FORMAT {
            return Err(SimError::Objects { path, message: format!("format `{}`, this build reads `{OBJECTS_FORMAT}`", manifest.format) });
        }
        let mut objects = Vec::with_capacity(manifest.objects.len());
        let mut seen = std::collections::HashSet::new();
        for e in &manifest.objects {
            if !seen.insert(&e.name) || manifest.objects.iter().filter(|o| o.file == e.file).count() > 1 {
                return Err(SimError::Objects {
                    path: path.clone(),
                    message: format!("object `{}` (file {}) is listed more than once", e.name, e.file),
                });
            }
            let file = dir.join(&e.file);
            let text = condex_files::read_to_string(&file, condex_files::CONFIG_MAX_BYTES).map_err(io(&file))?;
            let (name, parts) = match manifest.dataset {
                DatasetKind::Letters => urdf::read_urdf(&text, &file)?,
                DatasetKind::Bottles => mjcf::read_mjcf(&text, &file)?,
            };
            if name != e.name {
                return Err(SimError::Objects {
                    path: file,
                    message: format!("names the object `{name}`, objects.json says `{}`", e.name),
                });
            }
            let object =
                ObjectModel { name, dataset: manifest.dataset, category: e.category.clone(), instance: e.instance, seed: e.seed, parts };
            object.validate().map_err(|m| SimError::Objects { path: file.clone(), message: m })?;
            let mass = object.mass_properties().mass_kg;
            if (mass - e.total_mass_kg).abs() > 1e-6 * e.total_mass_kg.max(1e-9) {
                return Err(SimError::Objects {
                    path: file,
                    message: format!("total mass {mass} kg differs from objects.json's {} kg", e.total_mass_kg),
                });
            }
            // Everything else objects.json says of it (center of mass, parts), as the
            // file makes it (numbers within the precision the file keeps).
            let from_file = serde_json::to_value(entry(&object, e.split, e.file.clone())).expect("an entry serializes");
            let listed = serde_json::to_value(e).expect("an entry serializes");
            if let Some(field) = differs(&listed, &from_file, "") {
                return Err(SimError::Objects { path: file, message: format!("objects.json's `{field}` differs from this file's") });
            }
            objects.push((object, e.split));
        }
        Ok(Self { dir: dir.to_owned(), manifest, manifest_bytes: bytes, objects })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_hold_out_cc_categories_and_a_fraction_for_ic() {
        let cfg = SimConfig::default();
        let objs = generate(DatasetKind::Letters, false, Some(40), 5, &cfg);
        assert_eq!(objs.len(), 400);
        for (o, s) in &objs {
            assert_eq!(*s == Split::Cc, cfg.letters.cross_category.contains(&o.category));
        }
        let ic = objs.iter().filter(|(_, s)| *s == Split::Ic).count();
        assert_eq!(ic, 8 * 2, "5% of 40 instances in each of 8 training categories");
    }

    #[test]
    fn homogeneous_variant_has_the_same_shapes_and_masses() {
        let cfg = SimConfig::default();
        let a = generate(DatasetKind::Bottles, false, Some(2), 1, &cfg);
        let b = generate(DatasetKind::Bottles, true, Some(2), 1, &cfg);
        for ((x, _), (y, _)) in a.iter().zip(&b) {
            assert_eq!(x.parts.len(), y.parts.len());
            for (p, q) in x.parts.iter().zip(&y.parts) {
                assert_eq!(p.shape, q.shape);
                assert_eq!(p.object_from_part, q.object_from_part);
            }
            let (mx, my) = (x.mass_properties().mass_kg, y.mass_properties().mass_kg);
            assert!((mx - my).abs() < 1e-12);
            let f0 = y.parts[0].friction;
            assert!(y.parts.iter().all(|p| p.friction == f0));
        }
    }

    #[test]
    fn an_object_set_reads_back_and_what_objects_json_gets_wrong_is_named() {
        let cfg = SimConfig::default();
        let dir = tempfile::tempdir().unwrap();
        let objects = generate(DatasetKind::Letters, false, Some(1), 3, &cfg);
        write_objects(dir.path(), DatasetKind::Letters, false, 3, &objects[..3], &cfg).unwrap();
        let set = ObjectSet::load(dir.path()).unwrap();
        assert_eq!(set.objects.len(), 3);
        let path = dir.path().join(MANIFEST_FILE);
        let good: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        let load_with = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut m = good.clone();
            edit(&mut m);
            std::fs::write(&path, serde_json::to_vec(&m).unwrap()).unwrap();
            ObjectSet::load(dir.path()).err().map(|e| e.to_string()).unwrap_or_default()
        };
        let e = load_with(&|m| {
            let first = m["objects"][0].clone();
            m["objects"].as_array_mut().unwrap().push(first);
        });
        assert!(e.contains("listed more than once"), "{e}");
        let e = load_with(&|m| m["objects"][1]["parts"][0]["friction"] = 4.0.into());
        assert!(e.contains("parts[0].friction") && e.contains("differs"), "{e}");
        let e = load_with(&|m| m["objects"][2]["center_of_mass_m"][2] = 0.5.into());
        assert!(e.contains("center_of_mass_m[2]"), "{e}");
        load_with(&|_| {});
        // A part 1e300 m away in the file itself.
        let file = dir.path().join(good["objects"][0]["file"].as_str().unwrap());
        let text = std::fs::read_to_string(&file).unwrap();
        let far = regex_free_replace_first_origin(&text);
        std::fs::write(&file, far).unwrap();
        let e = ObjectSet::load(dir.path()).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("not within 1 m"), "{e}");
    }

    /// A URDF with its first part's origin (every copy of it) at x = 1e300.
    fn regex_free_replace_first_origin(text: &str) -> String {
        let at = text.find("<origin xyz=\"").expect("a URDF with an origin");
        let tag = &text[at..at + text[at..].find("/>").unwrap()];
        let far = format!("<origin xyz=\"1e300{}", &tag["<origin xyz=\"".len() + tag["<origin xyz=\"".len()..].find(' ').unwrap()..]);
        text.replace(tag, &far)
    }
}
