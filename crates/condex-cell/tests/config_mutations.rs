//! Every shipped TOML config (the cell's, the ROS 2 node's, the bridge's, the topics, the
//! models', the simulation's) with one value changed at random, a key dropped or added, or
//! its text cut short: its loader gives a config or an error naming the file, never a panic,
//! and no non-finite number is ever accepted. Each number of each file, made absurd (1e300,
//! -1e300, the largest integer), is refused.
//!
//! A failure prints the case (file, field, change), which is all it takes to redo it.
//!
//! These configs' loaders pull zenoh into the build, which the coverage-guided fuzz build
//! (`fuzz/`, nightly) leaves out to stay within CI's time; `fuzz/fuzz_targets/configs.rs`
//! fuzzes the simulation's and the pick motion's with libFuzzer.

use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(p)
}

#[derive(Clone, Copy, Debug)]
enum Loader {
    Cell,
    Bridge,
    Topics,
    Model,
    Sim,
}

const FILES: &[(&str, Loader)] = &[
    ("config/cell.toml", Loader::Cell),
    ("config/cell-franka.toml", Loader::Cell),
    ("config/cell-franka-realsense.toml", Loader::Cell),
    ("config/cell-franka-ros2.toml", Loader::Cell),
    ("config/cell-ur-robotiq-realsense.toml", Loader::Cell),
    ("config/cell-ur-ros2.toml", Loader::Cell),
    ("config/cell-soak.toml", Loader::Cell),
    ("config/ros2.toml", Loader::Cell),
    ("config/bridge.toml", Loader::Bridge),
    ("config/bridge-remote-planner.toml", Loader::Bridge),
    ("config/bridge-cell-for-remote-planner.toml", Loader::Bridge),
    ("config/topics.toml", Loader::Topics),
    ("config/model/light.toml", Loader::Model),
    ("config/model/full.toml", Loader::Model),
    ("config/model/light-attentive.toml", Loader::Model),
    ("config/model/light-constant.toml", Loader::Model),
    ("config/sim.toml", Loader::Sim),
];

/// Loads `path` with `loader`: Ok, or the error with its causes.
fn load(loader: Loader, path: &Path) -> Result<(), String> {
    match loader {
        Loader::Cell => condex_cell::config::CellConfig::load(Some(path)).map(|_| ()).map_err(|e| format!("{e:#}")),
        Loader::Bridge => {
            condex_bus::bridge::BridgeConfig::load(Some(path), &condex_bus::Topics::default()).map(|_| ()).map_err(|e| e.to_string())
        }
        Loader::Topics => condex_bus::Topics::load(Some(path)).map(|_| ()).map_err(|e| e.to_string()),
        Loader::Model => condex_model::ModelConfig::load(Some(path)).map(|_| ()).map_err(|e| e.to_string()),
        Loader::Sim => condex_sim::SimConfig::load(Some(path)).map(|_| ()).map_err(|e| e.to_string()),
    }
}

/// Writes `text` as a copy of shipped config `name` (its file name, in a directory of its own)
/// and loads it.
fn load_copy(name: &str, loader: Loader, text: &str) -> Result<(), String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(Path::new(name).file_name().unwrap());
    std::fs::write(&path, text).unwrap();
    load(loader, &path)
}

/// The file's table, its `inherit` and the repository's files it names made absolute (the
/// copy lies elsewhere).
fn table(file: &str) -> toml::Table {
    fn absolute(v: &mut toml::Value) {
        match v {
            toml::Value::String(s) if s.starts_with("config/") && repo(s).exists() => *s = repo(s).display().to_string(),
            toml::Value::Table(t) => t.iter_mut().for_each(|(_, v)| absolute(v)),
            toml::Value::Array(a) => a.iter_mut().for_each(absolute),
            _ => {}
        }
    }
    let path = repo(file);
    let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    if let Some(toml::Value::String(base)) = t.get("inherit") {
        let base = path.parent().unwrap().join(base).canonicalize().unwrap();
        t.insert("inherit".into(), toml::Value::String(base.display().to_string()));
    }
    t.iter_mut().for_each(|(_, v)| absolute(v));
    t
}

/// Every leaf's path (keys and array indices), `inherit` left out.
fn leaves(v: &toml::Value, at: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                if at.is_empty() && k == "inherit" {
                    continue;
                }
                at.push(k.clone());
                leaves(v, at, out);
                at.pop();
            }
        }
        toml::Value::Array(a) if !a.is_empty() => {
            for (i, v) in a.iter().enumerate() {
                at.push(format!("[{i}]"));
                leaves(v, at, out);
                at.pop();
            }
        }
        _ => out.push(at.clone()),
    }
}

fn leaf_mut<'a>(v: &'a mut toml::Value, at: &[String]) -> &'a mut toml::Value {
    at.iter().fold(v, |v, k| match k.strip_prefix('[').and_then(|i| i.strip_suffix(']')) {
        Some(i) => &mut v.as_array_mut().unwrap()[i.parse::<usize>().unwrap()],
        None => v.as_table_mut().unwrap().get_mut(k).unwrap(),
    })
}

#[derive(Clone, Debug)]
enum Mutation {
    Value(toml::Value),
    Drop,
    /// A key no config knows, beside the leaf.
    Unknown,
    /// The text cut at this share of its length.
    Cut(f64),
}

fn values() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        Just(toml::Value::Float(f64::NAN)),
        Just(toml::Value::Float(f64::INFINITY)),
        Just(toml::Value::Float(f64::NEG_INFINITY)),
        Just(toml::Value::Float(1e300)),
        Just(toml::Value::Float(-1e300)),
        Just(toml::Value::Float(0.0)),
        Just(toml::Value::Integer(i64::MAX)),
        Just(toml::Value::Integer(i64::MIN)),
        Just(toml::Value::Integer(-1)),
        Just(toml::Value::Integer(0)),
        Just(toml::Value::Boolean(true)),
        Just(toml::Value::String(String::new())),
        Just(toml::Value::String("../../../../etc/passwd".into())),
        Just(toml::Value::String("x".repeat(100_000))),
        Just(toml::Value::Array(vec![])),
        Just(toml::Value::Table(toml::Table::new())),
        any::<f64>().prop_map(toml::Value::Float),
        any::<i64>().prop_map(toml::Value::Integer),
    ]
}

fn mutations() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        6 => values().prop_map(Mutation::Value),
        1 => Just(Mutation::Drop),
        1 => Just(Mutation::Unknown),
        1 => (0.0..1.0f64).prop_map(Mutation::Cut),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn a_changed_config_loads_or_is_an_error_naming_its_file_and_never_takes_a_non_finite_or_absurd_number(
        file in 0..FILES.len(),
        leaf in any::<prop::sample::Index>(),
        mutation in mutations(),
    ) {
        let (name, loader) = FILES[file];
        let mut root = toml::Value::Table(table(name));
        let mut all = Vec::new();
        leaves(&root, &mut Vec::new(), &mut all);
        let at = leaf.get(&all).clone();
        let (mut non_finite, mut absurd, mut unknown) = (false, false, false);
        let text = match &mutation {
            Mutation::Value(v) => {
                non_finite = matches!(v, toml::Value::Float(f) if !f.is_finite());
                absurd = matches!(v, toml::Value::Float(f) if f.abs() >= 1e300);
                *leaf_mut(&mut root, &at) = v.clone();
                toml::to_string(&root).unwrap()
            }
            Mutation::Drop | Mutation::Unknown => {
                let (key, parent) = at.split_last().unwrap();
                let parent = leaf_mut(&mut root, parent);
                match (parent.as_table_mut(), &mutation) {
                    (Some(t), Mutation::Drop) => {
                        t.remove(key);
                    }
                    (Some(t), _) => {
                        t.insert("no_such_field".into(), toml::Value::Integer(1));
                        unknown = true;
                    }
                    (None, _) => {}
                }
                toml::to_string(&root).unwrap()
            }
            Mutation::Cut(share) => {
                let text = toml::to_string(&root).unwrap();
                let mut cut = (text.len() as f64 * share) as usize;
                while !text.is_char_boundary(cut) {
                    cut -= 1;
                }
                text[..cut].to_string()
            }
        };
        let file_name = Path::new(name).file_name().unwrap().to_str().unwrap();
        match load_copy(name, loader, &text) {
            Ok(()) => {
                prop_assert!(!non_finite, "{name}: `{}` = {mutation:?} was accepted", at.join("."));
                prop_assert!(!absurd, "{name}: `{}` = {mutation:?} (no physical quantity) was accepted", at.join("."));
                prop_assert!(!unknown, "{name}: an unknown field beside `{}` was accepted", at.join("."));
            }
            Err(e) => prop_assert!(e.contains(file_name), "{name}: the error names no file: {e}"),
        }
    }
}

#[test]
fn every_shipped_config_loads_as_it_is() {
    for &(name, loader) in FILES {
        if let Err(e) = load_copy(name, loader, &toml::to_string(&table(name)).unwrap()) {
            panic!("{name}: {e}");
        }
    }
}

/// Integers any value of which means something: seeds, and counts of steps that only take
/// time.
fn any_integer_goes(at: &[String]) -> bool {
    let last = at.last().map_or("", String::as_str);
    last.ends_with("seed") || ["max_steps", "eval_every", "patience"].contains(&last)
}

#[test]
fn every_number_of_every_shipped_config_refuses_an_absurd_magnitude() {
    let mut accepted = Vec::new();
    for &(name, loader) in FILES {
        let root = toml::Value::Table(table(name));
        let mut all = Vec::new();
        leaves(&root, &mut Vec::new(), &mut all);
        for at in all {
            let mut changed = root.clone();
            let absurd = match leaf_mut(&mut changed, &at) {
                toml::Value::Float(_) => vec![toml::Value::Float(1e300), toml::Value::Float(-1e300)],
                toml::Value::Integer(_) if !any_integer_goes(&at) => vec![toml::Value::Integer(i64::MAX)],
                _ => continue,
            };
            for v in absurd {
                *leaf_mut(&mut changed, &at) = v.clone();
                if load_copy(name, loader, &toml::to_string(&changed).unwrap()).is_ok() {
                    accepted.push(format!("{name}: `{}` = {v}", at.join(".")));
                }
            }
        }
    }
    assert!(accepted.is_empty(), "accepted:\n{}", accepted.join("\n"));
}
