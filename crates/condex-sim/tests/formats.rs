//! URDF and MJCF: every generated object round-trips (parts, mass, center of mass,
//! inertia, per-part friction), the same seed gives byte-identical files, and malformed
//! files are errors that name the file, element and field.

use condex_sim::objects::{ObjectSet, generate, object_file_text, write_objects};
use condex_sim::{DatasetKind, ObjectModel, SimConfig, mjcf, urdf};
use std::path::Path;

fn assert_same_object(a: &ObjectModel, parts: &[condex_sim::Part]) {
    assert_eq!(a.parts.len(), parts.len(), "{}", a.name);
    for (p, q) in a.parts.iter().zip(parts) {
        assert_eq!(p.name, q.name);
        assert_eq!(p.shape, q.shape, "{} {}", a.name, p.name);
        assert!((p.object_from_part.translation.vector - q.object_from_part.translation.vector).norm() < 1e-12);
        assert!(p.object_from_part.rotation.angle_to(&q.object_from_part.rotation) < 1e-9);
        assert!((p.density_kg_m3 - q.density_kg_m3).abs() <= 1e-9 * p.density_kg_m3, "{} density", p.name);
        assert_eq!(p.friction, q.friction, "{} friction", p.name);
    }
    let back = ObjectModel { parts: parts.to_vec(), ..a.clone() };
    let (m, n) = (a.mass_properties(), back.mass_properties());
    assert!((m.mass_kg - n.mass_kg).abs() < 1e-12 * m.mass_kg.max(1.0));
    assert!((m.center_of_mass_m - n.center_of_mass_m).norm() < 1e-12);
    assert!((m.inertia_kg_m2 - n.inertia_kg_m2).norm() < 1e-12);
}

#[test]
fn letters_round_trip_through_urdf() {
    let cfg = SimConfig::default();
    for (o, _) in generate(DatasetKind::Letters, false, Some(3), 11, &cfg) {
        let text = object_file_text(&o);
        let (name, parts) = urdf::read_urdf(&text, Path::new("x.urdf")).unwrap();
        assert_eq!(name, o.name);
        assert_same_object(&o, &parts);
        assert!(text.contains("<lateral_friction value="), "friction in PyBullet's <contact> block");
    }
}

#[test]
fn bottles_round_trip_through_mjcf() {
    let cfg = SimConfig::default();
    for (o, _) in generate(DatasetKind::Bottles, false, Some(3), 11, &cfg) {
        let (name, parts) = mjcf::read_mjcf(&object_file_text(&o), Path::new("x.xml")).unwrap();
        assert_eq!(name, o.name);
        assert_same_object(&o, &parts);
    }
}

fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push((e.path().strip_prefix(dir).unwrap().display().to_string(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_and_the_set_reads_back() {
    let cfg = SimConfig::default();
    for dataset in [DatasetKind::Letters, DatasetKind::Bottles] {
        let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        for (dir, seed) in [(&a, 3), (&b, 3), (&c, 4)] {
            let objs = generate(dataset, false, Some(2), seed, &cfg);
            write_objects(dir.path(), dataset, false, seed, &objs, &cfg).unwrap();
        }
        assert_eq!(files_of(a.path()), files_of(b.path()), "{dataset:?}: same seed, same files");
        assert_ne!(files_of(a.path()), files_of(c.path()), "{dataset:?}: another seed, other objects");
        let set = ObjectSet::load(a.path()).unwrap();
        let objs = generate(dataset, false, Some(2), 3, &cfg);
        assert_eq!(set.objects.len(), objs.len());
        for ((read, s1), (made, s2)) in set.objects.iter().zip(&objs) {
            assert_eq!(s1, s2);
            assert_same_object(made, &read.parts);
        }
    }
}

fn urdf_err(text: &str) -> String {
    urdf::read_urdf(text, Path::new("objects/L/bad.urdf")).unwrap_err().to_string()
}

#[test]
fn malformed_urdf_names_file_element_and_field() {
    let cfg = SimConfig::default();
    let (o, _) = generate(DatasetKind::Letters, false, Some(1), 1, &cfg).remove(0);
    let good = object_file_text(&o);
    let e = urdf_err(&good.replacen("<mass value=\"", "<mass value=\"abc", 1));
    assert!(e.contains("bad.urdf") && e.contains("<mass>") && e.contains("`value`"), "{e}");
    let e = urdf_err(&good.replacen("<lateral_friction value=\"", "<lateral_friction value=\"-", 1));
    assert!(e.contains("lateral_friction") && e.contains(">= 0"), "{e}");
    let e = urdf_err(&good.replace("<box size=\"", "<box size=\"1 ")); // collision boxes too
    assert!(e.contains("<box>") && e.contains("size") && e.contains("expected 3 numbers"), "{e}");
    let e = urdf_err(&good.replacen("type=\"fixed\"", "type=\"revolute\"", 1));
    assert!(e.contains("<joint") && e.contains("type"), "{e}");
    let e = urdf_err(&good[..good.len() / 2]);
    assert!(e.contains("bad.urdf") && e.contains("syntax"), "{e}");
    let e = urdf_err(&good.replacen("<contact>", "<contactx>", 1).replacen("</contact>", "</contactx>", 1));
    assert!(e.contains("missing child element <contact>"), "{e}");
}

#[test]
fn malformed_mjcf_names_file_element_and_field() {
    let cfg = SimConfig::default();
    let (o, _) = generate(DatasetKind::Bottles, false, Some(1), 1, &cfg).remove(0);
    let good = object_file_text(&o);
    let err = |t: &str| mjcf::read_mjcf(t, Path::new("bottle.xml")).unwrap_err().to_string();
    let e = err(&good.replacen("type=\"cylinder\"", "type=\"mesh\"", 1));
    assert!(e.contains("bottle.xml") && e.contains("<geom name=\"body0\">") && e.contains("type"), "{e}");
    let e = err(&good.replacen(" density=\"", " densty=\"", 1));
    assert!(e.contains("density"), "{e}");
    let e = err(&good.replacen("quat=\"", "quat=\"0 0 0 0 ", 1));
    assert!(e.contains("quat"), "{e}");
    let e = err(&good.replacen("friction=\"", "friction=\"x", 1));
    assert!(e.contains("friction"), "{e}");
}
