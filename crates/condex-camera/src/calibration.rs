//! Camera calibration files: intrinsics and the camera's pose, with provenance.
//!
//! ```toml
//! [provenance]
//! date = "2026-12-14"
//! method = "nominal"
//! notes = "..."
//! [intrinsics]
//! width = 640
//! height = 480
//! fx = 615.0
//! fy = 615.0
//! cx = 319.5
//! cy = 239.5
//! [world_from_camera]
//! translation_m = [0.0, 0.0, 0.6]
//! rotation_xyzw = [1.0, 0.0, 0.0, 0.0]
//! ```

use crate::CameraIntrinsics;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A failure to read a calibration file; says which file and which field.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("cannot read calibration file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("calibration file {path} is not valid TOML for a camera calibration: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("calibration file {path}, field `{field}`: {message}")]
    Field { path: PathBuf, field: String, message: String },
}

/// Where a calibration came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub date: String,
    pub method: String,
    #[serde(default)]
    pub notes: String,
    /// Mean residuals of the solve, where one was made.
    #[serde(default)]
    pub residual_rotation_deg: Option<f64>,
    #[serde(default)]
    pub residual_translation_m: Option<f64>,
}

/// A pose in a TOML file: translation in meters, unit quaternion [x, y, z, w].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseToml {
    pub translation_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

/// The longest translation a pose in a robot cell may have, m.
pub const MAX_TRANSLATION_M: f64 = 10.0;

impl PoseToml {
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        let t = iso.translation.vector;
        Self { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }

    /// The isometry, or what is wrong with the numbers (for an error naming the field).
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, String> {
        let t = self.translation_m;
        if t.iter().any(|x| !x.is_finite()) {
            return Err("translation_m must be finite".into());
        }
        let norm_m = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
        if norm_m > MAX_TRANSLATION_M {
            return Err(format!(
                "translation_m is {norm_m:.3e} m long; a pose in a robot cell is within {MAX_TRANSLATION_M} m (meters, not millimeters?)"
            ));
        }
        let [x, y, z, w] = self.rotation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !norm.is_finite() || (norm - 1.0).abs() > 1e-3 {
            return Err(format!("rotation_xyzw has norm {norm}; give a unit quaternion [x, y, z, w]"));
        }
        Ok(Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_quaternion(q)))
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationToml {
    provenance: Provenance,
    intrinsics: CameraIntrinsics,
    world_from_camera: PoseToml,
}

/// A depth camera's intrinsics and pose in the world (the table frame in simulation).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    pub intrinsics: CameraIntrinsics,
    pub world_from_camera: Isometry3<f64>,
    pub provenance: Provenance,
}

impl CameraCalibration {
    /// The simulation default: the RealSense-like camera 0.6 m above the table origin, looking
    /// straight down (camera x along world x, camera y along world -y).
    pub fn sim_default() -> Self {
        Self {
            intrinsics: CameraIntrinsics::realsense_640x480(),
            world_from_camera: Self::looking_down(0.6),
            provenance: Provenance {
                date: "2026-12-14".into(),
                method: "nominal (simulation)".into(),
                notes: "Intrinsics of a RealSense D435 depth stream at 640x480 (fx = fy = 615 px, principal point at the image center). Not a calibration of a physical camera.".into(),
                residual_rotation_deg: None,
                residual_translation_m: None,
            },
        }
    }

    /// A camera `height_m` above the world origin, optical axis along world -z.
    pub fn looking_down(height_m: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(0.0, 0.0, height_m), UnitQuaternion::from_quaternion(Quaternion::new(0.0, 1.0, 0.0, 0.0)))
    }

    /// Parses a calibration from TOML text; `path` names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, CalibrationError> {
        let raw: CalibrationToml =
            toml::from_str(text).map_err(|e| CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        let field = |field: &str, message: String| CalibrationError::Field { path: path.to_owned(), field: field.to_owned(), message };
        raw.intrinsics.validate().map_err(|(f, m)| field(&format!("intrinsics.{f}"), m))?;
        let world_from_camera = raw.world_from_camera.to_isometry().map_err(|m| field("world_from_camera", m))?;
        Ok(Self { intrinsics: raw.intrinsics, world_from_camera, provenance: raw.provenance })
    }

    /// Reads a calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let text = condex_files::read_to_string(path, condex_files::CONFIG_MAX_BYTES)
            .map_err(|source| CalibrationError::Io { path: path.to_owned(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// The TOML text of this calibration (what `load` reads).
    pub fn to_toml_string(&self) -> String {
        let q = self.world_from_camera.rotation.quaternion();
        let t = self.world_from_camera.translation.vector;
        let raw = CalibrationToml {
            provenance: self.provenance.clone(),
            intrinsics: self.intrinsics,
            world_from_camera: PoseToml { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.i, q.j, q.k, q.w] },
        };
        toml::to_string(&raw).expect("calibration serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn round_trips_through_toml() {
        let cal = CameraCalibration::sim_default();
        let text = cal.to_toml_string();
        let back = CameraCalibration::from_toml_str(&text, Path::new("x.toml")).unwrap();
        assert_eq!(back, cal);
    }

    #[test]
    fn the_shipped_sim_calibration_is_the_default() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../calibration/sim_camera.toml");
        assert_eq!(CameraCalibration::load(&path).unwrap(), CameraCalibration::sim_default());
    }

    #[test]
    fn looking_down_maps_the_optical_axis_to_world_down() {
        let world_from_camera = CameraCalibration::looking_down(0.6);
        let p = world_from_camera * Point3::new(0.0, 0.0, 0.6);
        assert!((p - Point3::origin()).norm() < 1e-12);
        let right = world_from_camera * Point3::new(0.1, 0.0, 0.6);
        assert!((right.x - 0.1).abs() < 1e-12);
    }

    #[test]
    fn bad_fields_are_named() {
        let cal = CameraCalibration::sim_default();
        let text = cal.to_toml_string().replace("fx = 615.0", "fx = 0.0");
        let err = CameraCalibration::from_toml_str(&text, Path::new("cam.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("cam.toml") && msg.contains("intrinsics.fx"), "{msg}");
        let text = cal.to_toml_string().replace("[intrinsics]", "[intrinsics]\nzoom = 2");
        let msg = CameraCalibration::from_toml_str(&text, Path::new("cam.toml")).unwrap_err();
        assert!(msg.to_string().contains("zoom"), "{msg}");
        // A camera pose in millimeters.
        let text = cal.to_toml_string();
        assert!(text.contains("translation_m = [0.0, 0.0, 0.6]"), "{text}");
        let text = text.replace("translation_m = [0.0, 0.0, 0.6]", "translation_m = [0.0, 0.0, 600.0]");
        let msg = CameraCalibration::from_toml_str(&text, Path::new("cam.toml")).unwrap_err().to_string();
        assert!(msg.contains("cam.toml") && msg.contains("world_from_camera") && msg.contains("within 10 m"), "{msg}");
    }
}
