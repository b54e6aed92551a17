//! URDF for Letters objects: one link per part, all joined to the first by fixed joints
//! whose origins are the identity, so each link's `<collision>`, `<visual>` and `<inertial>`
//! origin is the part's pose in the object frame. Per-part friction goes in the `<contact>`
//! block PyBullet reads (`<lateral_friction value=.../>`); per-part mass and inertia in
//! `<inertial>`. Reading gives back the same parts (density = mass / volume).

use crate::SimError;
use crate::object::{Part, PartShape};
use crate::xml::{Reader, esc, nums, pose_from_xyz_rpy, rpy_of};
use std::fmt::Write;
use std::path::Path;

fn geometry(shape: &PartShape) -> String {
    match *shape {
        PartShape::Box { half_extents_m: [x, y, z] } => {
            format!("<box size=\"{}\"/>", nums(&[2.0 * x, 2.0 * y, 2.0 * z]))
        }
        PartShape::Cylinder { radius_m, half_length_m } => {
            format!("<cylinder radius=\"{radius_m}\" length=\"{}\"/>", 2.0 * half_length_m)
        }
        // PyBullet's URDF extension: length of the cylindrical part.
        PartShape::Capsule { radius_m, half_length_m } => {
            format!("<capsule radius=\"{radius_m}\" length=\"{}\"/>", 2.0 * half_length_m)
        }
    }
}

/// The URDF text of an object named `name` made of `parts`.
pub fn write_urdf(name: &str, parts: &[Part]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "<?xml version=\"1.0\"?>\n<robot name=\"{}\">", esc(name));
    for p in parts {
        let t = p.object_from_part.translation.vector;
        let origin = format!("<origin xyz=\"{}\" rpy=\"{}\"/>", nums(&[t.x, t.y, t.z]), nums(&rpy_of(&p.object_from_part)));
        let m = p.mass_kg();
        let i = crate::object::unit_inertia_of(&p.shape) * m;
        let _ = write!(
            s,
            "  <link name=\"{n}\">\n    <contact>\n      <lateral_friction value=\"{f}\"/>\n    </contact>\n    <inertial>\n      {origin}\n      <mass value=\"{m}\"/>\n      <inertia ixx=\"{}\" ixy=\"0\" ixz=\"0\" iyy=\"{}\" iyz=\"0\" izz=\"{}\"/>\n    </inertial>\n    <visual>\n      {origin}\n      <geometry>{g}</geometry>\n    </visual>\n    <collision>\n      {origin}\n      <geometry>{g}</geometry>\n    </collision>\n  </link>\n",
            i[(0, 0)],
            i[(1, 1)],
            i[(2, 2)],
            n = esc(&p.name),
            f = p.friction,
            g = geometry(&p.shape),
        );
    }
    for p in parts.iter().skip(1) {
        let _ = writeln!(
            s,
            "  <joint name=\"{0}_to_{1}\" type=\"fixed\">\n    <parent link=\"{0}\"/>\n    <child link=\"{1}\"/>\n    <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>\n  </joint>",
            esc(&parts[0].name),
            esc(&p.name)
        );
    }
    s.push_str("</robot>\n");
    s
}

/// Reads a URDF written by [`write_urdf`] (or any URDF of that form): the robot name and
/// its parts. Errors name the file, line, element and field.
pub fn read_urdf(text: &str, path: &Path) -> Result<(String, Vec<Part>), SimError> {
    let r = Reader { path };
    let doc = r.parse(text)?;
    let robot = doc.root_element();
    if !robot.has_tag_name("robot") {
        return Err(r.err(robot, "(root)", "the root element must be <robot>"));
    }
    let name = r.attr(robot, "name")?.to_owned();
    for joint in robot.children().filter(|c| c.has_tag_name("joint")) {
        let kind = r.attr(joint, "type")?;
        if kind != "fixed" {
            return Err(r.err(joint, "type", format!("`{kind}`: condex objects are rigid, only fixed joints are allowed")));
        }
        if let Some(origin) = joint.children().find(|c| c.has_tag_name("origin")) {
            let xyz = r.numbers(origin, "xyz", 3, Some(&[0.0; 3]))?;
            let rpy = r.numbers(origin, "rpy", 3, Some(&[0.0; 3]))?;
            if xyz.iter().chain(&rpy).any(|v| v.abs() > 1e-12) {
                return Err(r.err(origin, "xyz", "joint origins must be the identity (part poses live in each link's <collision> origin)"));
            }
        }
    }
    let mut parts = Vec::new();
    for link in robot.children().filter(|c| c.has_tag_name("link")) {
        let link_name = r.attr(link, "name")?.to_owned();
        let collision = r.child(link, "collision")?;
        let origin = r.child(collision, "origin")?;
        let xyz = r.numbers(origin, "xyz", 3, Some(&[0.0; 3]))?;
        let rpy = r.numbers(origin, "rpy", 3, Some(&[0.0; 3]))?;
        let geometry = r.child(collision, "geometry")?;
        let shape_node = geometry.children().find(|c| c.is_element()).ok_or_else(|| r.err(geometry, "geometry", "empty <geometry>"))?;
        let shape = match shape_node.tag_name().name() {
            "box" => {
                let s = r.numbers(shape_node, "size", 3, None)?;
                if s.iter().any(|v| *v <= 0.0) {
                    return Err(r.err(shape_node, "size", "box sizes must be positive"));
                }
                PartShape::Box { half_extents_m: [s[0] / 2.0, s[1] / 2.0, s[2] / 2.0] }
            }
            "cylinder" => {
                PartShape::Cylinder { radius_m: r.positive(shape_node, "radius")?, half_length_m: r.positive(shape_node, "length")? / 2.0 }
            }
            "capsule" => {
                PartShape::Capsule { radius_m: r.positive(shape_node, "radius")?, half_length_m: r.positive(shape_node, "length")? / 2.0 }
            }
            other => {
                return Err(r.err(shape_node, "geometry", format!("unsupported geometry <{other}>: use box, cylinder or capsule")));
            }
        };
        let inertial = r.child(link, "inertial")?;
        let mass = r.positive(r.child(inertial, "mass")?, "value")?;
        let contact = r.child(link, "contact")?;
        let friction_node = r.child(contact, "lateral_friction")?;
        let friction = r.numbers(friction_node, "value", 1, None)?[0];
        if friction < 0.0 {
            return Err(r.err(friction_node, "value", format!("friction {friction} must be >= 0")));
        }
        parts.push(Part {
            name: link_name,
            shape,
            object_from_part: pose_from_xyz_rpy(&xyz, &rpy),
            density_kg_m3: mass / shape.volume_m3(),
            friction,
        });
    }
    if parts.is_empty() {
        return Err(r.err(robot, "link", "a condex object needs at least one <link>"));
    }
    Ok((name, parts))
}
