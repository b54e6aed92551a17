//! Reading the arm from URDF.
//!
//! The model is the serial chain of joints from a base link to a TCP link; it must contain
//! [`DOF`] revolute joints (or [`MIN_DOF`]: a six-joint arm, see [`Robot::dof`]), and any number of fixed joints (folded into the
//! neighbouring transforms). Joints off the chain (fingers, sensors) may be of any type and are
//! ignored. Besides standard URDF (`<joint type>`, `<origin xyz rpy>` in the URDF roll-pitch-yaw
//! convention, `<axis xyz>` defaulting to x, `<parent link>`, `<child link>`,
//! `<limit lower upper velocity>`), the parser reads three elements of the namespace
//! [`CONDEX_NAMESPACE`] (declare it on `<robot>`, e.g. `xmlns:condex="urn:condex:motion"`;
//! other URDF tools ignore unknown elements):
//!
//! - in every revolute joint of the chain, required, because URDF has no field for them:
//!   `<condex:limits acceleration="rad/s^2" jerk="rad/s^3"/>`;
//! - at robot level, optional: `<condex:chain base="LINK" flange="LINK" tcp="LINK"/>`, which links
//!   are the base, flange and TCP frames (default: the root link, the child of the last
//!   revolute joint, and the only leaf link);
//! - at robot level, optional: `<condex:home positions="q1 ... qN"/>` (one per revolute joint), the preferred posture in
//!   rad (default: the middle of each joint range).
//!
//! Every error names the file, the line, the element and the attribute at fault.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use roxmltree::{Document, Node};
use serde::{Deserialize, Serialize};

use crate::kinematics::{JointLimits, RevoluteJoint, Robot, pose_from_xyz_rpy};
use crate::{DOF, Joints, MotionError};

/// The Panda model shipped in `config/robots/panda.urdf`, embedded at build time.
pub const PANDA_URDF: &str = include_str!("../../../config/robots/panda.urdf");

/// The Franka Research 3 model shipped in `config/robots/fr3.urdf`, embedded at build time.
pub const FR3_URDF: &str = include_str!("../../../config/robots/fr3.urdf");

/// XML namespace of the condex extension elements.
/// The UR5e model with a Robotiq 2F-85's TCP (`config/robots/ur5e.urdf`).
pub const UR5E_URDF: &str = include_str!("../../../config/robots/ur5e.urdf");

/// The fewest revolute joints a model may have: a six-joint arm fills [`DOF`]'s seventh slot
/// with a joint held at 0 ([`Robot::dof`]).
pub const MIN_DOF: usize = 6;

pub const CONDEX_NAMESPACE: &str = "urn:condex:motion";

impl Robot {
    /// The Franka Emika Panda with the Franka Hand's TCP, from the embedded
    /// `config/robots/panda.urdf` (see [`PANDA_URDF`]).
    pub fn panda() -> Robot {
        // The embedded model is part of this crate and covered by its tests; it cannot fail.
        match Robot::from_urdf_str(PANDA_URDF, "embedded config/robots/panda.urdf") {
            Ok(robot) => robot,
            Err(e) => unreachable!("the embedded Panda URDF is invalid: {e}"),
        }
    }

    /// The Franka Research 3 with the Franka Hand's TCP, from the embedded
    /// `config/robots/fr3.urdf` (see [`FR3_URDF`]): the Panda's kinematics with the FR3's
    /// position-independent ("rectangular") joint limits.
    pub fn fr3() -> Robot {
        // The embedded model is part of this crate and covered by its tests; it cannot fail.
        match Robot::from_urdf_str(FR3_URDF, "embedded config/robots/fr3.urdf") {
            Ok(robot) => robot,
            Err(e) => unreachable!("the embedded FR3 URDF is invalid: {e}"),
        }
    }

    /// The Universal Robots UR5e with a Robotiq 2F-85's TCP, from the embedded
    /// `config/robots/ur5e.urdf` (see [`UR5E_URDF`]): six joints ([`Robot::dof`]).
    pub fn ur5e() -> Robot {
        // The embedded model is part of this crate and covered by its tests; it cannot fail.
        match Robot::from_urdf_str(UR5E_URDF, "embedded config/robots/ur5e.urdf") {
            Ok(robot) => robot,
            Err(e) => unreachable!("the embedded UR5e URDF is invalid: {e}"),
        }
    }

    /// Reads a robot from a URDF file (see the [module documentation](crate::urdf) for what it
    /// must contain).
    pub fn load(path: impl AsRef<Path>) -> Result<Robot, MotionError> {
        let path = path.as_ref();
        let text = condex_files::read_to_string(path, condex_files::CONFIG_MAX_BYTES)
            .map_err(|source| MotionError::ReadUrdf { path: path.to_path_buf(), source })?;
        Robot::from_urdf_str(&text, &path.display().to_string())
    }

    /// Parses a robot from URDF text; `source_name` (a path or a description) appears in errors.
    pub fn from_urdf_str(text: &str, source_name: &str) -> Result<Robot, MotionError> {
        let document = Document::parse(text).map_err(|e| MotionError::Urdf {
            file: source_name.to_owned(),
            line: e.pos().row,
            element: "XML".to_owned(),
            message: format!("not well-formed XML: {e}"),
        })?;
        Parser { document: &document, file: source_name }.robot()
    }
}

/// One of the robot models shipped with this crate, as named in configuration files
/// (`"panda"`, `"fr3"`, `"ur5e"`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotModel {
    /// The Franka Emika Panda ([`Robot::panda`], [`PANDA_URDF`]).
    #[default]
    Panda,
    /// The Franka Research 3 ([`Robot::fr3`], [`FR3_URDF`]).
    Fr3,
    /// The Universal Robots UR5e with a Robotiq 2F-85 ([`Robot::ur5e`], [`UR5E_URDF`]).
    Ur5e,
}

impl RobotModel {
    /// Every shipped model, in declaration order.
    pub const ALL: [RobotModel; 3] = [RobotModel::Panda, RobotModel::Fr3, RobotModel::Ur5e];

    /// The model, parsed from its embedded URDF.
    pub fn robot(self) -> Robot {
        match self {
            RobotModel::Panda => Robot::panda(),
            RobotModel::Fr3 => Robot::fr3(),
            RobotModel::Ur5e => Robot::ur5e(),
        }
    }

    /// The model's name as written in configuration files (and its URDF `<robot name>`).
    pub fn name(self) -> &'static str {
        match self {
            RobotModel::Panda => "panda",
            RobotModel::Fr3 => "fr3",
            RobotModel::Ur5e => "ur5e",
        }
    }

    /// The frame of the hand's body (the link between the flange and the TCP): the frame of
    /// gripper messages.
    pub fn hand_frame(self) -> &'static str {
        match self {
            RobotModel::Panda => "panda_hand",
            RobotModel::Fr3 => "fr3_hand",
            RobotModel::Ur5e => "gripper_base",
        }
    }

    /// The model's embedded URDF text.
    pub fn urdf(self) -> &'static str {
        match self {
            RobotModel::Panda => PANDA_URDF,
            RobotModel::Fr3 => FR3_URDF,
            RobotModel::Ur5e => UR5E_URDF,
        }
    }
}

impl fmt::Display for RobotModel {
    /// Writes [`RobotModel::name`].
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RobotModel {
    type Err = MotionError;

    /// Parses a model name (`panda`, `fr3`; ASCII case is ignored); anything else is a
    /// [`MotionError::InvalidInput`] listing the known names.
    fn from_str(text: &str) -> Result<RobotModel, MotionError> {
        let text = text.trim();
        RobotModel::ALL.into_iter().find(|model| model.name().eq_ignore_ascii_case(text)).ok_or_else(|| MotionError::InvalidInput {
            what: "robot model".to_owned(),
            message: format!("\"{text}\" is not a shipped robot model (known: panda, fr3, ur5e)"),
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JointType {
    Revolute,
    Fixed,
    /// continuous, prismatic, floating, planar: allowed off the chain only.
    Other,
}

struct JointDesc<'a, 'input> {
    node: Node<'a, 'input>,
    name: String,
    type_name: String,
    joint_type: JointType,
    parent: String,
    child: String,
    parent_from_child: Isometry3<f64>,
    axis: Unit<Vector3<f64>>,
    /// lower, upper, velocity, acceleration, jerk (revolute joints only).
    limits: Option<[f64; 5]>,
}

struct Parser<'a, 'input> {
    document: &'a Document<'input>,
    file: &'a str,
}

impl<'a, 'input> Parser<'a, 'input> {
    fn error(&self, node: Node<'_, '_>, element: impl Into<String>, message: impl Into<String>) -> MotionError {
        MotionError::Urdf {
            file: self.file.to_owned(),
            line: self.document.text_pos_at(node.range().start).row,
            element: element.into(),
            message: message.into(),
        }
    }

    fn required_attribute(&self, node: Node<'a, 'input>, element: &str, attribute: &str) -> Result<&'a str, MotionError> {
        node.attribute(attribute).ok_or_else(|| self.error(node, format!("{element} attribute `{attribute}`"), "missing; it is required"))
    }

    fn number(&self, node: Node<'a, 'input>, element: &str, attribute: &str, text: &str) -> Result<f64, MotionError> {
        match text.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(node, format!("{element} attribute `{attribute}`"), format!("\"{text}\" is not a finite number"))),
        }
    }

    fn required_number(&self, node: Node<'a, 'input>, element: &str, attribute: &str) -> Result<f64, MotionError> {
        let text = self.required_attribute(node, element, attribute)?;
        self.number(node, element, attribute, text)
    }

    fn numbers<const N: usize>(&self, node: Node<'a, 'input>, element: &str, attribute: &str, text: &str) -> Result<[f64; N], MotionError> {
        let parts: Vec<&str> = text.split_whitespace().collect();
        if parts.len() != N {
            return Err(self.error(
                node,
                format!("{element} attribute `{attribute}`"),
                format!("\"{text}\" has {} numbers; write exactly {N}, separated by spaces", parts.len()),
            ));
        }
        let mut values = [0.0; N];
        for (value, part) in values.iter_mut().zip(parts) {
            *value = self.number(node, element, attribute, part)?;
        }
        Ok(values)
    }

    /// `<condex:home positions>`: one number per revolute joint; a six-joint arm's seventh
    /// slot is 0.
    fn home_positions(&self, node: Node<'a, 'input>, dof: usize, text: &str) -> Result<Joints, MotionError> {
        let parts: Vec<&str> = text.split_whitespace().collect();
        if parts.len() != dof {
            return Err(self.error(
                node,
                "<condex:home> attribute `positions`",
                format!("\"{text}\" has {} numbers; write exactly {dof}, one per revolute joint, separated by spaces", parts.len()),
            ));
        }
        let mut home = [0.0; DOF];
        for (value, part) in home.iter_mut().zip(parts) {
            *value = self.number(node, "<condex:home>", "positions", part)?;
        }
        Ok(home)
    }

    fn optional_numbers<const N: usize>(
        &self,
        node: Option<Node<'a, 'input>>,
        element: &str,
        attribute: &str,
        default: [f64; N],
    ) -> Result<[f64; N], MotionError> {
        match node.and_then(|n| n.attribute(attribute).map(|t| (n, t))) {
            Some((n, text)) => self.numbers::<N>(n, element, attribute, text),
            None => Ok(default),
        }
    }

    fn robot(&self) -> Result<Robot, MotionError> {
        let root = self.document.root_element();
        if root.tag_name().name() != "robot" || root.tag_name().namespace().is_some() {
            return Err(self.error(root, format!("<{}>", root.tag_name().name()), "the root element must be <robot>"));
        }
        let name = self.required_attribute(root, "<robot>", "name")?.to_owned();

        let mut links: HashSet<&str> = HashSet::new();
        let mut joints: Vec<JointDesc> = Vec::new();
        let mut chain_node = None;
        let mut home_node = None;
        for node in root.children().filter(|n| n.is_element()) {
            let tag = node.tag_name();
            match (tag.namespace(), tag.name()) {
                (None, "link") => {
                    let link = self.required_attribute(node, "<link>", "name")?;
                    if !links.insert(link) {
                        return Err(self.error(node, format!("<link name=\"{link}\">"), "duplicate link name"));
                    }
                }
                (None, "joint") => joints.push(self.joint(node)?),
                (Some(CONDEX_NAMESPACE), "chain") => chain_node = Some(node),
                (Some(CONDEX_NAMESPACE), "home") => home_node = Some(node),
                (Some(CONDEX_NAMESPACE), other) => {
                    return Err(self.error(
                        node,
                        format!("<condex:{other}>"),
                        "unknown condex element at robot level (known: chain, home)",
                    ));
                }
                _ => {}
            }
        }

        // Topology: every joint connects known links; every link has at most one parent joint.
        let mut joint_names = HashSet::new();
        let mut parent_joint_of: HashMap<&str, usize> = HashMap::new();
        for (index, joint) in joints.iter().enumerate() {
            let element = format!("<joint name=\"{}\">", joint.name);
            if !joint_names.insert(joint.name.as_str()) {
                return Err(self.error(joint.node, element, "duplicate joint name"));
            }
            for (role, link) in [("parent", &joint.parent), ("child", &joint.child)] {
                if !links.contains(link.as_str()) {
                    return Err(self.error(
                        joint.node,
                        format!("{element} <{role} link>"),
                        format!("link \"{link}\" is not declared with <link name=\"{link}\"/>"),
                    ));
                }
            }
            if parent_joint_of.insert(joint.child.as_str(), index).is_some() {
                return Err(self.error(
                    joint.node,
                    format!("{element} <child link>"),
                    format!("link \"{}\" is the child of two joints; URDF must be a tree", joint.child),
                ));
            }
        }

        let (base_link, flange_hint, tcp_link) = self.chain_links(root, chain_node, &links, &joints, &parent_joint_of)?;

        // Walk up from the TCP to the base.
        let mut path = Vec::new();
        let mut link = tcp_link.as_str();
        let mut visited = HashSet::new();
        while link != base_link {
            let Some(&index) = parent_joint_of.get(link) else {
                return Err(self.error(
                    chain_node.unwrap_or(root),
                    "<condex:chain>",
                    format!("TCP link \"{tcp_link}\" is not below base link \"{base_link}\""),
                ));
            };
            if !visited.insert(index) {
                return Err(self.error(joints[index].node, format!("<joint name=\"{}\">", joints[index].name), "the joints form a cycle"));
            }
            path.push(index);
            link = joints[index].parent.as_str();
        }
        path.reverse();

        // Fold the chain into 7 revolute joints and fixed transforms.
        let mut revolute: Vec<(RevoluteJoint, &JointDesc)> = Vec::new();
        let mut pending = Isometry3::identity();
        let mut joint7_from_flange = None;
        let mut flange_link = flange_hint.clone();
        for &index in &path {
            let joint = &joints[index];
            pending *= joint.parent_from_child;
            match joint.joint_type {
                JointType::Revolute => {
                    if joint7_from_flange.is_some() {
                        return Err(self.error(
                            joint.node,
                            format!("<joint name=\"{}\">", joint.name),
                            format!(
                                "revolute joint after the flange link \"{}\"; the flange must come after the last revolute joint",
                                flange_link.as_deref().unwrap_or("?")
                            ),
                        ));
                    }
                    revolute.push((RevoluteJoint { parent_from_joint: pending, axis: joint.axis }, joint));
                    pending = Isometry3::identity();
                }
                JointType::Fixed => {}
                JointType::Other => {
                    return Err(self.error(
                        joint.node,
                        format!("<joint name=\"{}\"> attribute `type`", joint.name),
                        format!("type \"{}\" on the arm's chain; only revolute and fixed joints are supported there", joint.type_name),
                    ));
                }
            }
            if flange_link.as_deref() == Some(joint.child.as_str()) {
                joint7_from_flange = Some(pending);
            }
        }
        if !(MIN_DOF..=DOF).contains(&revolute.len()) {
            return Err(self.error(
                root,
                format!("<robot name=\"{name}\">"),
                format!(
                    "the chain from \"{base_link}\" to \"{tcp_link}\" has {} revolute joints; this crate drives {MIN_DOF} or {DOF}",
                    revolute.len()
                ),
            ));
        }
        let dof = revolute.len();
        let joint7_from_flange = match joint7_from_flange {
            Some(t) => t,
            None if flange_link.is_none() => {
                // Default flange: the child of the last revolute joint.
                flange_link = Some(revolute[dof - 1].1.child.clone());
                Isometry3::identity()
            }
            None => {
                return Err(self.error(
                    chain_node.unwrap_or(root),
                    "<condex:chain> attribute `flange`",
                    format!(
                        "link \"{}\" is not on the chain between the last revolute joint and the TCP",
                        flange_link.as_deref().unwrap_or("")
                    ),
                ));
            }
        };
        let flange_from_tcp = joint7_from_flange.inverse() * pending;
        let flange_link = flange_link.unwrap_or_default();

        let mut limits = JointLimits {
            position_min: [0.0; DOF],
            position_max: [0.0; DOF],
            velocity: [0.0; DOF],
            acceleration: [0.0; DOF],
            jerk: [0.0; DOF],
        };
        for (i, (_, desc)) in revolute.iter().enumerate() {
            // Revolute joints always have limits (checked in `joint`).
            let [lower, upper, velocity, acceleration, jerk] = desc.limits.unwrap_or([0.0; 5]);
            limits.position_min[i] = lower;
            limits.position_max[i] = upper;
            limits.velocity[i] = velocity;
            limits.acceleration[i] = acceleration;
            limits.jerk[i] = jerk;
        }
        // A six-joint arm's seventh slot: held at 0 by a zero position range, with the last
        // joint's rates (positive, so a trajectory planner takes it; it never moves).
        for i in dof..DOF {
            limits.velocity[i] = limits.velocity[dof - 1];
            limits.acceleration[i] = limits.acceleration[dof - 1];
            limits.jerk[i] = limits.jerk[dof - 1];
        }

        let home: Joints = match home_node {
            Some(node) => {
                let text = self.required_attribute(node, "<condex:home>", "positions")?;
                let home = self.home_positions(node, dof, text)?;
                if let Some(i) = (0..DOF).find(|&i| !(limits.position_min[i]..=limits.position_max[i]).contains(&home[i])) {
                    return Err(self.error(
                        node,
                        "<condex:home> attribute `positions`",
                        format!(
                            "joint {} = {} is outside its limits [{}, {}]",
                            i + 1,
                            home[i],
                            limits.position_min[i],
                            limits.position_max[i]
                        ),
                    ));
                }
                home
            }
            None => std::array::from_fn(|i| 0.5 * (limits.position_min[i] + limits.position_max[i])),
        };

        let joints_array: [RevoluteJoint; DOF] = std::array::from_fn(|i| match revolute.get(i) {
            Some((joint, _)) => joint.clone(),
            None => RevoluteJoint { parent_from_joint: Isometry3::identity(), axis: Vector3::z_axis() },
        });
        let shoulder_in_base = Point3::from(joints_array[0].parent_from_joint.translation.vector);
        let max_reach_m = joints_array[1..].iter().map(|j| j.parent_from_joint.translation.vector.norm()).sum::<f64>()
            + joint7_from_flange.translation.vector.norm()
            + flange_from_tcp.translation.vector.norm();

        Ok(Robot {
            name,
            source_name: self.file.to_owned(),
            joint_names: revolute.iter().map(|(_, d)| d.name.clone()).collect(),
            dof,
            base_link,
            flange_link,
            tcp_link,
            joints: joints_array,
            joint7_from_flange,
            flange_from_tcp,
            limits,
            home,
            shoulder_in_base,
            max_reach_m,
        })
    }

    /// The base, flange (if named) and TCP links, from `<condex:chain>` or the tree's shape.
    fn chain_links(
        &self,
        root: Node<'a, 'input>,
        chain_node: Option<Node<'a, 'input>>,
        links: &HashSet<&str>,
        joints: &[JointDesc],
        parent_joint_of: &HashMap<&str, usize>,
    ) -> Result<(String, Option<String>, String), MotionError> {
        let mut base = None;
        let mut flange = None;
        let mut tcp = None;
        if let Some(node) = chain_node {
            for (attribute, slot) in [("base", &mut base), ("flange", &mut flange), ("tcp", &mut tcp)] {
                if let Some(link) = node.attribute(attribute) {
                    if !links.contains(link) {
                        return Err(self.error(
                            node,
                            format!("<condex:chain> attribute `{attribute}`"),
                            format!("link \"{link}\" is not declared with <link name=\"{link}\"/>"),
                        ));
                    }
                    *slot = Some(link.to_owned());
                }
            }
        }
        let mut sorted_links: Vec<&str> = links.iter().copied().collect();
        sorted_links.sort_unstable();
        let base = match base {
            Some(b) => b,
            None => {
                let roots: Vec<&str> = sorted_links.iter().copied().filter(|l| !parent_joint_of.contains_key(l)).collect();
                match roots.as_slice() {
                    [only] => (*only).to_owned(),
                    _ => {
                        return Err(self.error(
                            root,
                            "<robot>",
                            format!(
                                "cannot tell the base link: {} links have no parent ({}); name it with <condex:chain base=\"...\"/>",
                                roots.len(),
                                roots.join(", ")
                            ),
                        ));
                    }
                }
            }
        };
        let tcp = match tcp {
            Some(t) => t,
            None => {
                let parents: HashSet<&str> = joints.iter().map(|j| j.parent.as_str()).collect();
                let leaves: Vec<&str> = sorted_links.iter().copied().filter(|l| !parents.contains(l)).collect();
                match leaves.as_slice() {
                    [only] => (*only).to_owned(),
                    _ => {
                        return Err(self.error(
                            root,
                            "<robot>",
                            format!(
                                "cannot tell the TCP link: {} leaf links ({}); name it with <condex:chain tcp=\"...\"/>",
                                leaves.len(),
                                leaves.join(", ")
                            ),
                        ));
                    }
                }
            }
        };
        Ok((base, flange, tcp))
    }

    fn joint(&self, node: Node<'a, 'input>) -> Result<JointDesc<'a, 'input>, MotionError> {
        let name = self.required_attribute(node, "<joint>", "name")?.to_owned();
        let element = format!("<joint name=\"{name}\">");
        let type_name = self.required_attribute(node, &element, "type")?.to_owned();
        let joint_type = match type_name.as_str() {
            "revolute" => JointType::Revolute,
            "fixed" => JointType::Fixed,
            "continuous" | "prismatic" | "floating" | "planar" => JointType::Other,
            other => {
                return Err(self.error(
                    node,
                    format!("{element} attribute `type`"),
                    format!("\"{other}\" is not a URDF joint type (revolute, continuous, prismatic, fixed, floating, planar)"),
                ));
            }
        };
        let child_element =
            |tag: &str| node.children().find(|c| c.is_element() && c.tag_name().namespace().is_none() && c.tag_name().name() == tag);
        let link_of = |tag: &str| -> Result<String, MotionError> {
            let Some(child) = child_element(tag) else {
                return Err(self.error(node, format!("{element} <{tag}>"), format!("missing; write <{tag} link=\"...\"/>")));
            };
            Ok(self.required_attribute(child, &format!("{element} <{tag}>"), "link")?.to_owned())
        };
        let parent = link_of("parent")?;
        let child = link_of("child")?;

        let origin = child_element("origin");
        let origin_element = format!("{element} <origin>");
        let xyz = self.optional_numbers::<3>(origin, &origin_element, "xyz", [0.0; 3])?;
        let rpy = self.optional_numbers::<3>(origin, &origin_element, "rpy", [0.0; 3])?;
        let parent_from_child = pose_from_xyz_rpy(xyz, rpy);

        let axis_node = child_element("axis");
        let axis_element = format!("{element} <axis>");
        let axis_xyz = self.optional_numbers::<3>(axis_node, &axis_element, "xyz", [1.0, 0.0, 0.0])?;
        let axis_vector = Vector3::from(axis_xyz);
        let axis = match Unit::try_new(axis_vector, 1e-9) {
            Some(axis) => axis,
            None => {
                return Err(self.error(
                    axis_node.unwrap_or(node),
                    format!("{axis_element} attribute `xyz`"),
                    "the axis has zero length; give a direction such as \"0 0 1\"",
                ));
            }
        };

        let limits = if joint_type == JointType::Revolute {
            let limit_element = format!("{element} <limit>");
            let Some(limit) = child_element("limit") else {
                return Err(self.error(
                    node,
                    limit_element,
                    "missing; a revolute joint needs <limit lower=\"..\" upper=\"..\" velocity=\"..\"/>",
                ));
            };
            let lower = self.required_number(limit, &limit_element, "lower")?;
            let upper = self.required_number(limit, &limit_element, "upper")?;
            let velocity = self.required_number(limit, &limit_element, "velocity")?;
            if lower >= upper {
                return Err(self.error(
                    limit,
                    format!("{limit_element} attributes `lower`, `upper`"),
                    format!("lower {lower} must be below upper {upper}"),
                ));
            }
            if velocity <= 0.0 {
                return Err(self.error(limit, format!("{limit_element} attribute `velocity`"), format!("{velocity} must be > 0 rad/s")));
            }
            let extra_element = format!("{element} <condex:limits>");
            let Some(extra) = node
                .children()
                .find(|c| c.is_element() && c.tag_name().namespace() == Some(CONDEX_NAMESPACE) && c.tag_name().name() == "limits")
            else {
                return Err(self.error(node, extra_element, format!("missing; URDF has no acceleration or jerk limits, so each revolute joint needs <condex:limits acceleration=\"..\" jerk=\"..\"/> (xmlns:condex=\"{CONDEX_NAMESPACE}\")")));
            };
            let acceleration = self.required_number(extra, &extra_element, "acceleration")?;
            let jerk = self.required_number(extra, &extra_element, "jerk")?;
            for (attribute, value, unit) in [("acceleration", acceleration, "rad/s^2"), ("jerk", jerk, "rad/s^3")] {
                if value <= 0.0 {
                    return Err(self.error(
                        extra,
                        format!("{extra_element} attribute `{attribute}`"),
                        format!("{value} must be > 0 {unit}"),
                    ));
                }
            }
            Some([lower, upper, velocity, acceleration, jerk])
        } else {
            None
        };

        Ok(JointDesc { node, name, type_name, joint_type, parent, child, parent_from_child, axis, limits })
    }
}
