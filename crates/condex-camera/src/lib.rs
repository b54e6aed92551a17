//! The pinhole depth camera: intrinsics, metric depth images, DexNet's depth noise model, and
//! the calibration files (`calibration/*.toml`) they are loaded from.
//!
//! Conventions: the camera frame is OpenCV's (x right, y down, z along the optical axis);
//! depth is the z coordinate of the surface point in the camera frame, in meters (not the ray
//! length); pixel `(u, v)` has its center at integer coordinates; transforms read right to
//! left (`world_from_camera * p_in_camera = p_in_world`).

mod calibration;
mod image;
mod noise;

pub mod hand_eye;
pub mod ingest;
pub mod target;

pub use calibration::{CalibrationError, CameraCalibration, PoseToml, Provenance};
pub use image::{DepthImage, floor_f64, round_i64};
pub use noise::DepthNoise;

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics of a depth camera, in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    /// Whether two sets of intrinsics describe the same camera and resolution: the same size,
    /// focal lengths within 0.5% of each other, principal points within 0.5% of the image.
    pub fn agrees_with(&self, other: &CameraIntrinsics) -> bool {
        let close = |a: f64, b: f64, scale: f64| (a - b).abs() <= 0.005 * scale;
        let size = f64::from(self.width.max(self.height));
        (self.width, self.height) == (other.width, other.height)
            && close(self.fx, other.fx, other.fx)
            && close(self.fy, other.fy, other.fy)
            && close(self.cx, other.cx, size)
            && close(self.cy, other.cy, size)
    }

    /// `WxH fx .. fy .. cx .. cy ..`, for messages.
    pub fn describe(&self) -> String {
        format!("{}x{} fx {:.2} fy {:.2} cx {:.2} cy {:.2}", self.width, self.height, self.fx, self.fy, self.cx, self.cy)
    }

    /// A RealSense-D435-like 640x480 depth camera (fx = fy = 615 px), the cell's default.
    pub fn realsense_640x480() -> Self {
        Self { width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 319.5, cy: 239.5 }
    }

    /// Checks that every field is usable; the error names the first bad field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.width == 0 || self.width > 8192 {
            return Err(("width", format!("{} is not in 1..=8192", self.width)));
        }
        if self.height == 0 || self.height > 8192 {
            return Err(("height", format!("{} is not in 1..=8192", self.height)));
        }
        // A focal length beyond 100,000 px is a field of view under 0.5 degrees at 8192 px wide:
        // no depth camera's.
        for (name, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(1.0..=1e5).contains(&value) {
                return Err((name, format!("{value} must be a focal length of 1 to 100000 pixels")));
            }
        }
        for (name, value, limit) in [("cx", self.cx, self.width as f64), ("cy", self.cy, self.height as f64)] {
            if !(value.is_finite() && (0.0..limit).contains(&value)) {
                return Err((name, format!("{value} lies outside the image (0..{limit})")));
            }
        }
        Ok(())
    }

    /// Projects a point in the camera frame to pixel coordinates; `None` behind the camera.
    pub fn project(&self, point_in_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if point_in_camera.z <= 1e-9 {
            return None;
        }
        Some(Point2::new(
            self.fx * point_in_camera.x / point_in_camera.z + self.cx,
            self.fy * point_in_camera.y / point_in_camera.z + self.cy,
        ))
    }

    /// The camera-frame point seen at pixel `(u, v)` with depth `depth_m`.
    pub fn deproject(&self, pixel: &Point2<f64>, depth_m: f64) -> Point3<f64> {
        Point3::new((pixel.x - self.cx) * depth_m / self.fx, (pixel.y - self.cy) * depth_m / self.fy, depth_m)
    }

    /// Whether a (sub)pixel position lies inside the image.
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5 && pixel.y >= -0.5 && pixel.x < self.width as f64 - 0.5 && pixel.y < self.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn default_intrinsics_are_valid() {
        CameraIntrinsics::realsense_640x480().validate().unwrap();
    }

    #[test]
    fn validate_names_the_bad_field() {
        let mut k = CameraIntrinsics::realsense_640x480();
        k.fy = -1.0;
        assert_eq!(k.validate().unwrap_err().0, "fy");
        let mut k = CameraIntrinsics::realsense_640x480();
        k.cx = 700.0;
        assert_eq!(k.validate().unwrap_err().0, "cx");
        let mut k = CameraIntrinsics::realsense_640x480();
        k.fx = 1e300;
        assert_eq!(k.validate().unwrap_err().0, "fx", "a finite but absurd focal length");
    }

    proptest! {
        #[test]
        fn project_inverts_deproject(u in 0.0f64..640.0, v in 0.0f64..480.0, d in 0.1f64..3.0) {
            let k = CameraIntrinsics::realsense_640x480();
            let p = k.deproject(&Point2::new(u, v), d);
            let back = k.project(&p).unwrap();
            prop_assert!((back.x - u).abs() < 1e-9 && (back.y - v).abs() < 1e-9);
            prop_assert!((p.z - d).abs() < 1e-12);
        }
    }
}
