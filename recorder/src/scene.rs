//! The 3D scene in Foxglove's well-known schemas (protobuf): the vessel pose as a
//! `foxglove.FrameTransform` (world → vessel), and a `foxglove.SceneUpdate` with the desired
//! path, the vessel shape and the trail of past positions.

use crate::frames::{enu_from_ned, enu_yaw_from_heading, quaternion_from_yaw};
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, FrameTransform, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, Timestamp, Vector3,
};
use foxglove::Encode;

pub const WORLD_FRAME: &str = "world";
pub const VESSEL_FRAME: &str = "vessel";
pub const TF_TOPIC: &str = "/tf";
pub const SCENE_TOPIC: &str = "/scene";

/// A Foxglove schema and message encoding for a well-known type.
pub struct WellKnown {
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
    pub message_encoding: String,
}

fn well_known<T: Encode>() -> WellKnown {
    let schema = T::get_schema();
    WellKnown {
        schema_name: schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
        schema_encoding: schema
            .as_ref()
            .map(|s| s.encoding.clone())
            .unwrap_or_default(),
        schema_data: schema.map(|s| s.data.into_owned()).unwrap_or_default(),
        message_encoding: T::get_message_encoding(),
    }
}

pub fn frame_transform_schema() -> WellKnown {
    well_known::<FrameTransform>()
}

pub fn scene_update_schema() -> WellKnown {
    well_known::<SceneUpdate>()
}

fn encode<T: Encode>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    // Encoding into a Vec cannot run out of space.
    let _ = msg.encode(&mut buf);
    buf
}

fn stamp(t: f64) -> Timestamp {
    let ns = (t.max(0.0) * 1e9) as u64;
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn point(x_north: f64, y_east: f64) -> Point3 {
    let (x, y, z) = enu_from_ned(x_north, y_east);
    Point3 { x, y, z }
}

fn color(r: f64, g: f64, b: f64) -> Option<Color> {
    Some(Color { r, g, b, a: 1.0 })
}

/// world → vessel at the ship's NED pose.
pub fn vessel_transform(t: f64, x: f64, y: f64, psi: f64) -> Vec<u8> {
    let (ex, ey, ez) = enu_from_ned(x, y);
    let (qx, qy, qz, qw) = quaternion_from_yaw(enu_yaw_from_heading(psi));
    encode(&FrameTransform {
        timestamp: Some(stamp(t)),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: VESSEL_FRAME.into(),
        translation: Some(Vector3 {
            x: ex,
            y: ey,
            z: ez,
        }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    })
}

fn identity() -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

fn line(points: &[[f64; 2]], thickness: f64, c: Option<Color>) -> LinePrimitive {
    LinePrimitive {
        r#type: 0, // LINE_STRIP
        pose: identity(),
        thickness,
        scale_invariant: true,
        points: points.iter().map(|p| point(p[0], p[1])).collect(),
        color: c,
        ..LinePrimitive::default()
    }
}

/// The desired path as a line in the world frame (sent once; no lifetime).
pub fn path_entity(t: f64, polyline: &[[f64; 2]]) -> Vec<u8> {
    encode(&SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(stamp(t)),
            frame_id: WORLD_FRAME.into(),
            id: "path".into(),
            lines: vec![line(polyline, 3.0, color(0.2, 0.6, 1.0))],
            ..SceneEntity::default()
        }],
    })
}

/// The vessel shape (in its own frame), and one more piece of the trail of past positions:
/// entity `trail-<n>` from the previous sample to this one (entities without a lifetime stay,
/// so each update is small and the trail is complete).
pub fn vessel_and_trail(t: f64, n: usize, from: [f64; 2], to: [f64; 2]) -> Vec<u8> {
    let identity = identity();
    encode(&SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            SceneEntity {
                timestamp: Some(stamp(t)),
                frame_id: VESSEL_FRAME.into(),
                id: "vessel".into(),
                frame_locked: true,
                // The ship is a few metres long; drawn at 20 m so it shows on a 1 km scene.
                cubes: vec![CubePrimitive {
                    pose: identity,
                    size: Some(Vector3 {
                        x: 20.0,
                        y: 7.0,
                        z: 3.0,
                    }),
                    color: color(1.0, 0.5, 0.1),
                }],
                arrows: vec![ArrowPrimitive {
                    pose: identity,
                    shaft_length: 20.0,
                    shaft_diameter: 2.0,
                    head_length: 8.0,
                    head_diameter: 6.0,
                    color: color(1.0, 0.9, 0.2),
                }],
                ..SceneEntity::default()
            },
            SceneEntity {
                timestamp: Some(stamp(t)),
                frame_id: WORLD_FRAME.into(),
                id: format!("trail-{n}"),
                lines: vec![line(&[from, to], 2.0, color(1.0, 0.3, 0.3))],
                ..SceneEntity::default()
            },
        ],
    })
}
