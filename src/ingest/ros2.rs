//! The ROS 2 messages an MCAP import reads (docs/design.md §5.1d), with their CDR layout: a
//! 4-byte encapsulation header, then the fields in declaration order, each aligned to its size.
//! Public so that tests and benchmarks write fixtures with the same definitions the decoder
//! reads. Covariances are 6×6 row-major, written as nested arrays because CDR lays a fixed
//! array out flat either way.
// The fields are the ROS message definitions' own and carry their names, not doc comments.
#![allow(missing_docs)]

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Deserialize, Serialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Deserialize, Serialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3` (also the layout of `Point`).
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `nav_msgs/msg/Odometry`, with `PoseWithCovariance` and `TwistWithCovariance` flattened.
#[derive(Debug, Deserialize, Serialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: Pose,
    pub pose_covariance: [[f64; 6]; 6],
    pub twist: Twist,
    pub twist_covariance: [[f64; 6]; 6],
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Deserialize, Serialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Deserialize, Serialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `std_msgs/msg/String`: the terminal topic's message (docs/design.md §5.1d).
#[derive(Debug, Deserialize, Serialize)]
pub struct StdString {
    pub data: String,
}

/// Decode one CDR payload, whose first four bytes are the encapsulation header (byte 1 says the
/// byte order: 0 big-endian, 1 little-endian).
pub fn decode_cdr<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<T, String> {
    if data.len() < 4 {
        return Err(format!("{} bytes, shorter than the CDR header", data.len()));
    }
    let body = &data[4..];
    let decoded = match data[1] {
        0 => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        1 => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        k => return Err(format!("CDR representation {k:#04x} is not plain CDR")),
    };
    decoded.map(|(v, _)| v).map_err(|e| e.to_string())
}

/// A message as CDR, little-endian, with its encapsulation header (as ROS 2 writes it).
pub fn encode_cdr<T: Serialize>(message: &T) -> Result<Vec<u8>, String> {
    let mut bytes = vec![0u8, 1, 0, 0];
    bytes.extend(
        cdr_encoding::to_vec::<T, byteorder::LittleEndian>(message).map_err(|e| e.to_string())?,
    );
    Ok(bytes)
}
