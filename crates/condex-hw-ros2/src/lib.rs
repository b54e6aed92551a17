//! Devices through a lab's ROS 2 drivers, over rmw_zenoh (`condex-ros2`): the hardware a lab
//! already runs under ROS 2 joins the cell without a condex driver of its own.
//!
//! - [`arm::Ros2Arm`]: an arm through ros2_control's `joint_trajectory_controller`
//!   (`ur_robot_driver`'s scaled one by default), a [`condex_hw::TrajectoryArm`] (`arm = "ros2"`).
//! - [`camera::Ros2Camera`]: a depth camera from its driver's `sensor_msgs/Image` and
//!   `sensor_msgs/CameraInfo` (`camera = "ros2"`).

pub mod arm;
pub mod camera;

pub use arm::{ArmCounts, ArmOptions, Ros2Arm};
pub use camera::{CameraCounts, CameraOptions, Ros2Camera};
