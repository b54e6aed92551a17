//! Devices through a lab's ROS 2 drivers, over rmw_zenoh (`condex-ros2`): the hardware a lab
//! already runs under ROS 2 joins the cell without a condex driver of its own.
//!
//! - [`camera::Ros2Camera`]: a depth camera from its driver's `sensor_msgs/Image` and
//!   `sensor_msgs/CameraInfo` (`camera = "ros2"`).

pub mod camera;

pub use camera::{CameraCounts, CameraOptions, Ros2Camera};
