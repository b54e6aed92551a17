//! MuJoCo MJCF for Bottles objects: one free body whose `<geom>`s are the parts, each with
//! its own `density` and `friction` (sliding, torsional, rolling). Cylinders and capsules use
//! MuJoCo's `size="radius half-length"` along the geom's z axis; boxes use half sizes.

use crate::SimError;
use crate::object::{Part, PartShape};
use crate::xml::{Reader, esc, nums, pose_from_pos_wxyz};
use std::fmt::Write;
use std::path::Path;

/// The MJCF text of an object named `name` made of `parts`.
pub fn write_mjcf(name: &str, parts: &[Part]) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        "<mujoco model=\"{0}\">\n  <compiler angle=\"radian\"/>\n  <option gravity=\"0 0 -9.81\"/>\n  <worldbody>\n    <body name=\"{0}\" pos=\"0 0 0\">\n      <freejoint name=\"root\"/>\n",
        esc(name)
    );
    for p in parts {
        let _ = writeln!(s, "      {} friction=\"{} 0.005 0.0001\"/>", geom_open(&esc(&p.name), p), p.friction);
    }
    s.push_str("    </body>\n  </worldbody>\n</mujoco>\n");
    s
}

/// A part's `<geom` element up to its friction: name, MuJoCo type, size, pose and density
/// (the tag left open).
pub(crate) fn geom_open(name: &str, p: &Part) -> String {
    let (kind, size) = match p.shape {
        PartShape::Box { half_extents_m } => ("box", half_extents_m.to_vec()),
        PartShape::Cylinder { radius_m, half_length_m } => ("cylinder", vec![radius_m, half_length_m]),
        PartShape::Capsule { radius_m, half_length_m } => ("capsule", vec![radius_m, half_length_m]),
    };
    let t = p.object_from_part.translation.vector;
    let q = p.object_from_part.rotation.quaternion();
    format!(
        "<geom name=\"{name}\" type=\"{kind}\" size=\"{}\" pos=\"{}\" quat=\"{}\" density=\"{}\"",
        nums(&size),
        nums(&[t.x, t.y, t.z]),
        nums(&[q.w, q.i, q.j, q.k]),
        p.density_kg_m3,
    )
}

/// Reads an MJCF written by [`write_mjcf`] (or any MJCF of that form): the model name and
/// the first body's geoms as parts. Errors name the file, line, element and attribute.
pub fn read_mjcf(text: &str, path: &Path) -> Result<(String, Vec<Part>), SimError> {
    let r = Reader { path };
    let doc = r.parse(text)?;
    let root = doc.root_element();
    if !root.has_tag_name("mujoco") {
        return Err(r.err(root, "(root)", "the root element must be <mujoco>"));
    }
    let name = r.attr(root, "model")?.to_owned();
    if let Some(compiler) = root.children().find(|c| c.has_tag_name("compiler"))
        && compiler.attribute("angle").is_some_and(|a| a != "radian")
    {
        return Err(r.err(compiler, "angle", "only angle=\"radian\" is supported"));
    }
    let world = r.child(root, "worldbody")?;
    let body = r.child(world, "body")?;
    let body_pos = r.numbers(body, "pos", 3, Some(&[0.0; 3]))?;
    if body_pos.iter().any(|v| v.abs() > 1e-12) {
        return Err(r.err(body, "pos", "the object body must sit at the origin (part poses live in the geoms)"));
    }
    let mut parts = Vec::new();
    for (k, geom) in body.children().filter(|c| c.has_tag_name("geom")).enumerate() {
        let kind = geom.attribute("type").unwrap_or("sphere");
        let shape = match kind {
            "box" => {
                let s = r.numbers(geom, "size", 3, None)?;
                if s.iter().any(|v| *v <= 0.0) {
                    return Err(r.err(geom, "size", "box half sizes must be positive"));
                }
                PartShape::Box { half_extents_m: [s[0], s[1], s[2]] }
            }
            "cylinder" | "capsule" => {
                let s = r.numbers(geom, "size", 2, None)?;
                if s.iter().any(|v| *v <= 0.0) {
                    return Err(r.err(geom, "size", "radius and half-length must be positive"));
                }
                if kind == "cylinder" {
                    PartShape::Cylinder { radius_m: s[0], half_length_m: s[1] }
                } else {
                    PartShape::Capsule { radius_m: s[0], half_length_m: s[1] }
                }
            }
            other => {
                return Err(r.err(geom, "type", format!("unsupported geom type `{other}`: use box, cylinder or capsule")));
            }
        };
        let pos = r.numbers(geom, "pos", 3, Some(&[0.0; 3]))?;
        let quat = r.numbers(geom, "quat", 4, Some(&[1.0, 0.0, 0.0, 0.0]))?;
        let pose = pose_from_pos_wxyz(&pos, &quat).ok_or_else(|| r.err(geom, "quat", "the quaternion has zero length"))?;
        let density = match (geom.attribute("density"), geom.attribute("mass")) {
            (Some(_), _) => r.positive(geom, "density")?,
            (None, Some(_)) => r.positive(geom, "mass")? / shape.volume_m3(),
            (None, None) => return Err(r.err(geom, "density", "give the part's `density` (or `mass`)")),
        };
        let friction_text = r.attr(geom, "friction")?;
        let friction: f64 = friction_text
            .split_whitespace()
            .next()
            .and_then(|t| t.parse().ok())
            .filter(|f: &f64| f.is_finite() && *f >= 0.0)
            .ok_or_else(|| r.err(geom, "friction", format!("\"{friction_text}\": the first value must be a sliding friction >= 0")))?;
        parts.push(Part {
            name: geom.attribute("name").map(str::to_owned).unwrap_or_else(|| format!("geom{k}")),
            shape,
            object_from_part: pose,
            density_kg_m3: density,
            friction,
        });
    }
    if parts.is_empty() {
        return Err(r.err(body, "geom", "the body has no <geom>"));
    }
    Ok((name, parts))
}
