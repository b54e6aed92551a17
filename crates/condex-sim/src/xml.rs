//! Shared XML helpers for the URDF and MJCF readers and writers.

use crate::SimError;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::path::Path;

/// Escapes an attribute value.
pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('"', "&quot;").replace('<', "&lt;").replace('>', "&gt;")
}

/// Space-separated numbers, each printed with the shortest text that reads back exactly.
pub(crate) fn nums(values: &[f64]) -> String {
    values.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(" ")
}

/// A reading context: which file, for errors.
pub(crate) struct Reader<'a> {
    pub path: &'a Path,
}

impl Reader<'_> {
    pub fn err(&self, node: roxmltree::Node, field: &str, message: impl Into<String>) -> SimError {
        let pos = node.document().text_pos_at(node.range().start);
        let element = match node.attribute("name") {
            Some(name) => format!("<{} name=\"{name}\">", node.tag_name().name()),
            None => format!("<{}>", node.tag_name().name()),
        };
        SimError::Xml { path: self.path.to_owned(), line: pos.row, element, field: field.to_owned(), message: message.into() }
    }

    pub fn parse<'t>(&self, text: &'t str) -> Result<roxmltree::Document<'t>, SimError> {
        roxmltree::Document::parse(text).map_err(|e| SimError::Xml {
            path: self.path.to_owned(),
            line: e.pos().row,
            element: "(document)".into(),
            field: "(syntax)".into(),
            message: e.to_string(),
        })
    }

    pub fn child<'a, 'i>(&self, node: roxmltree::Node<'a, 'i>, tag: &str) -> Result<roxmltree::Node<'a, 'i>, SimError> {
        node.children().find(|c| c.has_tag_name(tag)).ok_or_else(|| self.err(node, tag, format!("missing child element <{tag}>")))
    }

    pub fn attr<'a>(&self, node: roxmltree::Node<'a, '_>, name: &str) -> Result<&'a str, SimError> {
        node.attribute(name).ok_or_else(|| self.err(node, name, format!("missing attribute `{name}`")))
    }

    /// Exactly `n` finite numbers from attribute `name`; `default` if it is absent.
    pub fn numbers(&self, node: roxmltree::Node, name: &str, n: usize, default: Option<&[f64]>) -> Result<Vec<f64>, SimError> {
        let Some(text) = node.attribute(name) else {
            return default.map(<[f64]>::to_vec).ok_or_else(|| self.err(node, name, format!("missing attribute `{name}`")));
        };
        let values: Result<Vec<f64>, _> = text.split_whitespace().map(str::parse::<f64>).collect();
        match values {
            Ok(v) if v.len() == n && v.iter().all(|x| x.is_finite()) => Ok(v),
            Ok(v) if v.len() != n => Err(self.err(node, name, format!("expected {n} numbers, found {} in \"{text}\"", v.len()))),
            _ => Err(self.err(node, name, format!("\"{text}\" is not a list of {n} finite numbers"))),
        }
    }

    /// A positive finite number.
    pub fn positive(&self, node: roxmltree::Node, name: &str) -> Result<f64, SimError> {
        let v = self.numbers(node, name, 1, None)?[0];
        if v > 0.0 { Ok(v) } else { Err(self.err(node, name, format!("{v} must be positive"))) }
    }
}

/// URDF's `rpy` (fixed-axis roll about x, then pitch about y, then yaw about z).
pub(crate) fn rpy_of(pose: &Isometry3<f64>) -> [f64; 3] {
    let (r, p, y) = pose.rotation.euler_angles();
    [r, p, y]
}

pub(crate) fn pose_from_xyz_rpy(xyz: &[f64], rpy: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(xyz[0], xyz[1], xyz[2]), UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]))
}

pub(crate) fn pose_from_pos_wxyz(pos: &[f64], wxyz: &[f64]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    let n = q.norm();
    if n.is_nan() || n <= 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), UnitQuaternion::from_quaternion(q)))
}
