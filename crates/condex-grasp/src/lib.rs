//! Top-down parallel-jaw grasps on depth images and the hand that executes them (its
//! geometry, [`GripperConfig`]): the antipodal candidate sampler (after
//! gqcnn's `image_grasp_sampler.py`), DexNet-2.0's 32x32 grasp-aligned depth crop, and the
//! conversion of an image grasp to the 3D grasp the gripper executes.
//!
//! An image grasp is a center pixel, an axis angle in the image, a width and the gripper
//! depth `depth_m`: the camera-frame depth at which the fingertips close (DexNet's z).

mod crop;
mod hand;
mod sampler;
pub mod segment;

pub use crop::{CROP_SIZE, CROP_SOURCE_SIZE, DepthCrop, grasp_crop};
pub use hand::GripperConfig;
pub use sampler::{AntipodalConfig, FingerFootprint, sample_antipodal};

use condex_camera::CameraIntrinsics;
use nalgebra::{Isometry3, Point2, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// A top-down grasp in image space.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageGrasp {
    /// Grasp center in pixels (sub-pixel).
    pub center_px: [f64; 2],
    /// Angle of the closing axis in the image, radians, from the image x axis toward y.
    pub angle_rad: f64,
    /// Distance between the two contact points, meters.
    pub width_m: f64,
    /// Camera-frame depth of the fingertips, meters (DexNet's gripper depth z).
    pub depth_m: f64,
}

/// A top-down grasp in the world: fingertip center, closing axis (horizontal), width.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldGrasp {
    pub center_in_world: Point3<f64>,
    /// Unit closing axis, from finger one to finger two.
    pub axis_in_world: Unit<Vector3<f64>>,
    pub width_m: f64,
}

impl ImageGrasp {
    /// The 3D grasp: the center deprojected at the gripper depth; the axis is the image axis
    /// deprojected at that depth (the camera looks down, so it is horizontal for a camera
    /// whose optical axis is vertical).
    pub fn to_world(&self, intrinsics: &CameraIntrinsics, world_from_camera: &Isometry3<f64>) -> WorldGrasp {
        let c = Point2::new(self.center_px[0], self.center_px[1]);
        let (s, co) = self.angle_rad.sin_cos();
        let center_in_camera = intrinsics.deproject(&c, self.depth_m);
        let tip_in_camera = intrinsics.deproject(&Point2::new(c.x + co, c.y + s), self.depth_m);
        let center_in_world = world_from_camera * center_in_camera;
        let mut axis = world_from_camera * (tip_in_camera - center_in_camera);
        axis.z = 0.0; // top-down grasps close horizontally
        WorldGrasp { center_in_world, axis_in_world: Unit::new_normalize(axis), width_m: self.width_m }
    }
}

impl WorldGrasp {
    /// The parallel-jaw TCP pose that executes this top-down grasp, in the grasp's frame:
    /// origin at the fingertip center, z pointing down (the approach), y along the closing
    /// axis (the Franka Hand's convention). The gripper is symmetric, so of the two yaws that
    /// close along the axis this picks the one whose x axis is closer to `preferred_x` (e.g.
    /// the TCP's x at the arm's home posture), which keeps the wrist away from its limits.
    pub fn tcp_pose(&self, preferred_x: &Vector3<f64>) -> Isometry3<f64> {
        let z = -Vector3::z();
        let mut y = self.axis_in_world.into_inner();
        let mut x = y.cross(&z);
        if x.dot(preferred_x) < 0.0 {
            y = -y;
            x = -x;
        }
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        Isometry3::from_parts(self.center_in_world.coords.into(), nalgebra::UnitQuaternion::from_rotation_matrix(&r))
    }

    /// The image grasp that sees this world grasp; `None` if its center is behind the camera.
    pub fn to_image(&self, intrinsics: &CameraIntrinsics, world_from_camera: &Isometry3<f64>) -> Option<ImageGrasp> {
        let camera_from_world = world_from_camera.inverse();
        let c = camera_from_world * self.center_in_world;
        let tip = camera_from_world * (self.center_in_world + self.axis_in_world.into_inner() * 0.01);
        let (pc, pt) = (intrinsics.project(&c)?, intrinsics.project(&tip)?);
        Some(ImageGrasp { center_px: [pc.x, pc.y], angle_rad: (pt.y - pc.y).atan2(pt.x - pc.x), width_m: self.width_m, depth_m: c.z })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, Translation3, UnitQuaternion};
    use proptest::prelude::*;

    fn down(height: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(0.0, 0.0, height), UnitQuaternion::from_quaternion(Quaternion::new(0.0, 1.0, 0.0, 0.0)))
    }

    #[test]
    fn tcp_pose_points_down_and_closes_along_the_axis() {
        let g = WorldGrasp {
            center_in_world: Point3::new(0.1, 0.2, 0.01),
            axis_in_world: Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)),
            width_m: 0.03,
        };
        for preferred in [Vector3::x(), -Vector3::x()] {
            let pose = g.tcp_pose(&preferred);
            let r = pose.rotation;
            assert!((r * Vector3::z() - (-Vector3::z())).norm() < 1e-12);
            assert!((r * Vector3::y()).cross(&g.axis_in_world).norm() < 1e-12);
            assert!((r * Vector3::x()).dot(&preferred) >= 0.0);
            assert!((pose.translation.vector - g.center_in_world.coords).norm() < 1e-12);
        }
    }

    proptest! {
        #[test]
        fn image_world_round_trip(u in 100.0f64..540.0, v in 80.0f64..400.0,
                                  angle in -3.1f64..3.1, depth in 0.45f64..0.7) {
            let k = CameraIntrinsics::realsense_640x480();
            let pose = down(0.7);
            let g = ImageGrasp { center_px: [u, v], angle_rad: angle, width_m: 0.03, depth_m: depth };
            let w = g.to_world(&k, &pose);
            prop_assert!(w.axis_in_world.z.abs() < 1e-12);
            prop_assert!((w.center_in_world.z - (0.7 - depth)).abs() < 1e-12);
            let back = w.to_image(&k, &pose).unwrap();
            prop_assert!((back.center_px[0] - u).abs() < 1e-6 && (back.center_px[1] - v).abs() < 1e-6);
            let d = (back.angle_rad - angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            prop_assert!(d.abs() < 1e-6, "angle {} vs {}", back.angle_rad, angle);
            prop_assert!((back.depth_m - depth).abs() < 1e-9);
        }
    }
}
