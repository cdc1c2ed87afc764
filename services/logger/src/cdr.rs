//! CDR (XCDR1, little endian) for the Foxglove visualisation messages. reckon's own samples
//! need no encoder: their bytes are their CDR body (see `reckon_ipc_types::layout::as_bytes`).

/// The 4-byte encapsulation header: CDR_LE.
pub const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A CDR writer into a reusable buffer.
#[derive(Debug, Default)]
pub struct CdrWriter {
    /// Header + body.
    pub bytes: Vec<u8>,
}

impl CdrWriter {
    /// Starts a message (keeps the buffer's capacity).
    pub fn start(&mut self) {
        self.bytes.clear();
        self.bytes.extend_from_slice(&CDR_HEADER);
    }

    fn align(&mut self, to: usize) {
        while !(self.bytes.len() - CDR_HEADER.len()).is_multiple_of(to) {
            self.bytes.push(0);
        }
    }

    /// uint8.
    pub fn u8(&mut self, value: u8) {
        self.bytes.push(value);
    }

    /// int32.
    pub fn i32(&mut self, value: i32) {
        self.align(4);
        self.bytes.extend_from_slice(&value.to_le_bytes());
    }

    /// uint32.
    pub fn u32(&mut self, value: u32) {
        self.align(4);
        self.bytes.extend_from_slice(&value.to_le_bytes());
    }

    /// float64.
    pub fn f64(&mut self, value: f64) {
        self.align(8);
        self.bytes.extend_from_slice(&value.to_le_bytes());
    }

    /// string: length with the NUL, bytes, NUL.
    pub fn string(&mut self, text: &str) {
        self.u32(text.len() as u32 + 1);
        self.bytes.extend_from_slice(text.as_bytes());
        self.bytes.push(0);
    }

    /// builtin_interfaces/Time from nanoseconds.
    pub fn time(&mut self, ns: u64) {
        self.i32((ns / 1_000_000_000) as i32);
        self.u32((ns % 1_000_000_000) as u32);
    }
}

const SEPARATOR: &str =
    "================================================================================";

fn with_dependencies(main: &str, dependencies: &[(&str, &str)]) -> String {
    let mut text = main.to_string();
    for (name, body) in dependencies {
        text.push_str(SEPARATOR);
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(body);
    }
    text
}

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/Pose",
    "Point position\nQuaternion orientation\n",
);

/// `foxglove_msgs/msg/PoseInFrame` (ros2msg).
pub fn pose_in_frame_schema() -> String {
    with_dependencies(
        "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\n",
        &[TIME, POSE, POINT, QUATERNION],
    )
}

/// `foxglove_msgs/msg/FrameTransform` (ros2msg).
pub fn frame_transform_schema() -> String {
    with_dependencies(
        "builtin_interfaces/Time timestamp\nstring parent_frame_id\nstring child_frame_id\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
        &[TIME, VECTOR3, QUATERNION],
    )
}

/// `foxglove_msgs/msg/Log` (ros2msg).
pub fn log_schema() -> String {
    with_dependencies(
        "builtin_interfaces/Time timestamp\nuint8 UNKNOWN=0\nuint8 DEBUG=1\nuint8 INFO=2\nuint8 WARNING=3\nuint8 ERROR=4\nuint8 FATAL=5\nuint8 level\nstring message\nstring name\nstring file\nuint32 line\n",
        &[TIME],
    )
}

/// `reckon_msgs/msg/HeadingError` (ros2msg): how far each estimate is from the simulator's
/// truth at the estimate's time, for Foxglove's plot panel.
pub fn heading_error_schema() -> String {
    with_dependencies(
        "builtin_interfaces/Time timestamp\nfloat64 fused_heading_error_deg\nfloat64 dead_reckoning_heading_error_deg\nfloat64 fused_position_error_m\nfloat64 dead_reckoning_position_error_m\n",
        &[TIME],
    )
}

/// The errors of the fused and dead-reckoning estimates against the truth, as
/// `reckon_msgs/msg/HeadingError` (headings wrapped to (−180°, 180°]).
pub fn heading_error(out: &mut CdrWriter, stamp_ns: u64, errors: &EstimateErrors) {
    out.start();
    out.time(stamp_ns);
    out.f64(errors.fused_heading_deg);
    out.f64(errors.dead_reckoning_heading_deg);
    out.f64(errors.fused_position_m);
    out.f64(errors.dead_reckoning_position_m);
}

/// Errors of the two estimates at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EstimateErrors {
    /// Fused yaw − true yaw [deg].
    pub fused_heading_deg: f64,
    /// Dead-reckoning yaw − true yaw [deg].
    pub dead_reckoning_heading_deg: f64,
    /// Distance of the fused position from the true one [m].
    pub fused_position_m: f64,
    /// Distance of the dead-reckoning position from the true one [m].
    pub dead_reckoning_position_m: f64,
}

/// A planar pose as a point (or vector) at z = 0 and a quaternion about z.
fn planar_pose(out: &mut CdrWriter, x_m: f64, y_m: f64, yaw_rad: f64) {
    for value in [x_m, y_m, 0.0] {
        out.f64(value);
    }
    let (sin, cos) = (0.5 * yaw_rad).sin_cos();
    for value in [0.0, 0.0, sin, cos] {
        out.f64(value);
    }
}

/// A planar pose as `foxglove_msgs/msg/PoseInFrame` in frame `odom`.
pub fn pose_in_frame(out: &mut CdrWriter, stamp_ns: u64, x_m: f64, y_m: f64, yaw_rad: f64) {
    out.start();
    out.time(stamp_ns);
    out.string("odom");
    planar_pose(out, x_m, y_m, yaw_rad);
}

/// The transform `odom → child` as `foxglove_msgs/msg/FrameTransform`.
pub fn frame_transform(
    out: &mut CdrWriter,
    stamp_ns: u64,
    child: &str,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
) {
    out.start();
    out.time(stamp_ns);
    out.string("odom");
    out.string(child);
    planar_pose(out, x_m, y_m, yaw_rad);
}

/// A `foxglove_msgs/msg/Log` line.
pub fn log(out: &mut CdrWriter, stamp_ns: u64, level: u8, message: &str, name: &str) {
    out.start();
    out.time(stamp_ns);
    out.u8(level);
    out.string(message);
    out.string(name);
    out.string("");
    out.u32(0);
}

/// A daemon event as a `foxglove_msgs/msg/Log` line: `[kind] message`, named after its service.
pub fn daemon_event_log(out: &mut CdrWriter, stamp_ns: u64, event: &reckon_ipc_types::DaemonEvent) {
    let text = format!(
        "[{}] {}",
        reckon_ipc_types::event_kind::name(event.kind),
        event.message.as_str()
    );
    let name = if event.service.is_empty() {
        "reckond"
    } else {
        event.service.as_str()
    };
    log(out, stamp_ns, event.level, &text, name);
}
