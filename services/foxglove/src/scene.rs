//! The 3D scene of the robot in Foxglove's own schemas (`foxglove.SceneUpdate`): the Create 2
//! (body, wheels, bumper) locked to `base_link`, the compass heading as an arrow at the robot,
//! and the fused, dead-reckoning and true trajectories as lines in `odom`. Pure: it builds
//! messages, the service sends them.

use foxglove::schemas::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, Duration, LinePrimitive, Point3, Pose,
    Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3, line_primitive,
};
use reckon_ipc_types::constants::{
    BODY_DIAMETER_MM, BODY_HEIGHT_MM, WHEEL_BASE_MM, WHEEL_DIAMETER_MM,
};

/// The fixed frame of every pose.
pub const ODOM_FRAME: &str = "odom";
/// The robot's frame (the fused pose).
pub const BASE_FRAME: &str = "base_link";

/// Drawn width of a wheel [m] (a drawing size, not a robot constant).
const WHEEL_WIDTH_M: f64 = 0.02;

/// Which trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Track {
    /// The EKF's pose.
    Fused,
    /// Dead reckoning alone.
    DeadReckoning,
    /// The simulator's truth.
    Truth,
}

impl Track {
    /// Every track.
    pub const ALL: [Track; 3] = [Track::Fused, Track::DeadReckoning, Track::Truth];

    /// The scene entity id.
    pub fn entity_id(self) -> &'static str {
        match self {
            Track::Fused => "trajectory/fused",
            Track::DeadReckoning => "trajectory/dead_reckoning",
            Track::Truth => "trajectory/truth",
        }
    }

    fn color(self) -> Color {
        match self {
            Track::Fused => rgba(0.2, 0.6, 1.0, 1.0),
            Track::DeadReckoning => rgba(1.0, 0.6, 0.1, 1.0),
            Track::Truth => rgba(0.3, 0.85, 0.3, 1.0),
        }
    }
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// A timestamp from nanoseconds (the same clock as the samples: `CLOCK_MONOTONIC`).
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        (ns % 1_000_000_000) as u32,
    )
}

/// A planar pose as a Foxglove pose (z up, yaw about z).
pub fn planar_pose(x_m: f64, y_m: f64, z_m: f64, yaw_rad: f64) -> Pose {
    let (sin, cos) = (0.5 * yaw_rad).sin_cos();
    Pose {
        position: Some(Vector3 {
            x: x_m,
            y: y_m,
            z: z_m,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: sin,
            w: cos,
        }),
    }
}

/// A quaternion rotating by `angle_rad` about x, for the wheels (cylinders stand on z).
fn about_x(x_m: f64, y_m: f64, z_m: f64, angle_rad: f64) -> Pose {
    let (sin, cos) = (0.5 * angle_rad).sin_cos();
    Pose {
        position: Some(Vector3 {
            x: x_m,
            y: y_m,
            z: z_m,
        }),
        orientation: Some(Quaternion {
            x: sin,
            y: 0.0,
            z: 0.0,
            w: cos,
        }),
    }
}

/// A path in the plane, thinned: a point only after the robot moved `spacing_m`, and every
/// second point of the older half dropped when it holds `max_points` (so it stays bounded and
/// still spans the whole run).
#[derive(Debug, Clone)]
pub struct Trajectory {
    points: Vec<(f64, f64)>,
    spacing_m: f64,
    max_points: usize,
    changed: bool,
}

impl Trajectory {
    /// An empty path.
    pub fn new(spacing_m: f64, max_points: usize) -> Self {
        Self {
            points: Vec::with_capacity(max_points.min(1 << 16)),
            spacing_m,
            max_points: max_points.max(2),
            changed: false,
        }
    }

    /// Adds the position `(x_m, y_m)` if it is finite and far enough from the last point.
    pub fn push(&mut self, x_m: f64, y_m: f64) {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return;
        }
        if let Some(&(last_x, last_y)) = self.points.last()
            && (x_m - last_x).hypot(y_m - last_y) < self.spacing_m
        {
            return;
        }
        if self.points.len() >= self.max_points {
            let half = self.points.len() / 2;
            let mut index = 0;
            self.points.retain(|_| {
                let keep = index >= half || index % 2 == 0;
                index += 1;
                keep
            });
        }
        self.points.push((x_m, y_m));
        self.changed = true;
    }

    /// The points, oldest first.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Whether points were added since the last [`Trajectory::take_changed`].
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }

    /// Sends the path again at the next update.
    pub fn mark_changed(&mut self) {
        self.changed = true;
    }

    /// Forgets the path (the estimator started again at the origin).
    pub fn clear(&mut self) {
        self.points.clear();
        self.changed = true;
    }
}

/// The Create 2, locked to `base_link`: body, two wheels on the wheel base, the bumper's
/// front marked.
pub fn robot_entity(stamp_ns: u64) -> SceneEntity {
    let body_diameter_m = BODY_DIAMETER_MM / 1000.0;
    let body_height_m = BODY_HEIGHT_MM / 1000.0;
    let wheel_diameter_m = WHEEL_DIAMETER_MM / 1000.0;
    let half_base_m = WHEEL_BASE_MM / 2000.0;
    let wheel = |side: f64| CylinderPrimitive {
        pose: Some(about_x(
            0.0,
            side * half_base_m,
            wheel_diameter_m / 2.0,
            core::f64::consts::FRAC_PI_2,
        )),
        size: Some(Vector3 {
            x: wheel_diameter_m,
            y: wheel_diameter_m,
            z: WHEEL_WIDTH_M,
        }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(rgba(0.1, 0.1, 0.1, 1.0)),
    };
    SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: BASE_FRAME.into(),
        id: "robot".into(),
        frame_locked: true,
        cylinders: vec![
            CylinderPrimitive {
                pose: Some(planar_pose(0.0, 0.0, body_height_m / 2.0 + 0.01, 0.0)),
                size: Some(Vector3 {
                    x: body_diameter_m,
                    y: body_diameter_m,
                    z: body_height_m,
                }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(rgba(0.55, 0.57, 0.6, 0.85)),
            },
            wheel(1.0),
            wheel(-1.0),
        ],
        cubes: vec![CubePrimitive {
            // The bumper's front: which way is forward.
            pose: Some(planar_pose(
                body_diameter_m * 0.42,
                0.0,
                body_height_m + 0.015,
                0.0,
            )),
            size: Some(Vector3 {
                x: 0.05,
                y: 0.12,
                z: 0.01,
            }),
            color: Some(rgba(0.9, 0.2, 0.2, 1.0)),
        }],
        ..SceneEntity::default()
    }
}

/// The compass heading as an arrow from the robot's position in `odom`; it disappears a
/// second after the last valid compass sample.
pub fn compass_entity(stamp_ns: u64, x_m: f64, y_m: f64, compass_yaw_rad: f64) -> SceneEntity {
    let height_m = BODY_HEIGHT_MM / 1000.0 + 0.05;
    SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: ODOM_FRAME.into(),
        id: "compass".into(),
        lifetime: Some(Duration::new(1, 0)),
        arrows: vec![ArrowPrimitive {
            pose: Some(planar_pose(x_m, y_m, height_m, compass_yaw_rad)),
            shaft_length: 0.3,
            shaft_diameter: 0.015,
            head_length: 0.08,
            head_diameter: 0.04,
            color: Some(rgba(0.95, 0.1, 0.6, 1.0)),
        }],
        ..SceneEntity::default()
    }
}

/// A trajectory as a line strip in `odom`.
pub fn trajectory_entity(stamp_ns: u64, track: Track, trajectory: &Trajectory) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: ODOM_FRAME.into(),
        id: track.entity_id().into(),
        lines: vec![LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(planar_pose(0.0, 0.0, 0.005, 0.0)),
            thickness: 3.0,
            scale_invariant: true,
            points: trajectory
                .points()
                .iter()
                .map(|&(x, y)| Point3 { x, y, z: 0.0 })
                .collect(),
            color: Some(track.color()),
            ..LinePrimitive::default()
        }],
        ..SceneEntity::default()
    }
}

/// A scene update of `entities`.
pub fn update(entities: Vec<SceneEntity>) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trajectory_keeps_spacing_and_stays_bounded() {
        let mut path = Trajectory::new(0.1, 100);
        path.push(0.0, 0.0);
        path.push(0.05, 0.0);
        assert_eq!(path.points().len(), 1, "closer than the spacing");
        path.push(f64::NAN, 1.0);
        path.push(f64::INFINITY, 1.0);
        assert_eq!(path.points().len(), 1, "non-finite points are dropped");
        for i in 1..10_000 {
            path.push(i as f64 * 0.2, 0.0);
        }
        let points = path.points();
        assert!(points.len() <= 100, "{}", points.len());
        assert_eq!(
            points.first(),
            Some(&(0.0, 0.0)),
            "still starts at the start"
        );
        assert_eq!(
            points.last(),
            Some(&(9999.0 * 0.2, 0.0)),
            "ends at the newest"
        );
        assert!(points.windows(2).all(|w| w[1].0 > w[0].0), "in order");
        assert!(path.take_changed());
        assert!(!path.take_changed());
    }

    #[test]
    fn the_robot_stands_on_its_wheels_in_base_link() {
        let robot = robot_entity(5);
        assert_eq!(robot.frame_id, BASE_FRAME);
        assert!(robot.frame_locked);
        assert_eq!(robot.cylinders.len(), 3);
        let wheel_y: Vec<f64> = robot.cylinders[1..]
            .iter()
            .map(|c| c.pose.unwrap().position.unwrap().y)
            .collect();
        assert_eq!(
            wheel_y,
            vec![WHEEL_BASE_MM / 2000.0, -WHEEL_BASE_MM / 2000.0]
        );
    }

    #[test]
    fn the_compass_arrow_points_along_the_compass_yaw() {
        let arrow = compass_entity(0, 1.0, 2.0, core::f64::consts::FRAC_PI_2);
        let pose = arrow.arrows[0].pose.unwrap();
        let q = pose.orientation.unwrap();
        let yaw = 2.0 * q.z.atan2(q.w);
        assert!((yaw - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(pose.position.unwrap().x, 1.0);
    }

    #[test]
    fn timestamps_split_into_seconds_and_nanoseconds() {
        let stamp = timestamp(12_345_678_901);
        assert_eq!((stamp.sec(), stamp.nsec()), (12, 345_678_901));
    }
}
