//! Pins the size, alignment and every field offset of every wire type, checks that each
//! ros2msg schema (made from its struct) matches the struct's layout under CDR alignment, and
//! pins the schema texts.

use crate::layout::Layout;
use crate::samples::*;
use crate::schema::{NESTED, ros2msg_text};
use core::mem::{align_of, size_of};

/// Size and CDR alignment of a ros2msg type (primitive, fixed array or nested message).
fn ros_type_size_align(ros_type: &str) -> (usize, usize) {
    if let Some((element, count)) = ros_type.strip_suffix(']').and_then(|t| t.split_once('[')) {
        let count: usize = count.parse().expect("fixed-size arrays only");
        let (size, align) = ros_type_size_align(element);
        return (size * count, align);
    }
    match ros_type {
        "uint8" | "int8" | "bool" | "byte" | "char" => (1, 1),
        "uint16" | "int16" => (2, 2),
        "uint32" | "int32" | "float32" => (4, 4),
        "uint64" | "int64" | "float64" => (8, 8),
        nested => {
            let msg = NESTED
                .iter()
                .find(|(name, _)| *name == nested)
                .map(|(_, msg)| msg())
                .unwrap_or_else(|| panic!("unknown nested type {nested}"));
            let fields = parse_msg(&msg);
            let mut offset = 0usize;
            let mut max_align = 1;
            for (field_type, _) in &fields {
                let (size, align) = ros_type_size_align(field_type);
                offset = offset.next_multiple_of(align);
                offset += size;
                max_align = max_align.max(align);
            }
            (offset.next_multiple_of(max_align), max_align)
        }
    }
}

fn parse_msg(msg: &str) -> Vec<(String, String)> {
    msg.lines()
        .map(str::trim)
        .filter(|line| !line.is_empty() && !line.starts_with('#'))
        .map(|line| {
            let (ros_type, name) = line.split_once(' ').expect("`type name` per line");
            (ros_type.to_string(), name.trim().to_string())
        })
        .collect()
}

/// The schema names the same fields, in the same order, with the same sizes, and CDR
/// alignment puts them at the struct's offsets; the struct has no implicit padding.
fn assert_schema_matches<T: Layout>() {
    let parsed = parse_msg(&T::schema_msg());
    assert_eq!(
        parsed.len(),
        T::FIELDS.len(),
        "{}: field count",
        T::SCHEMA_NAME
    );
    let mut cdr_offset = 0usize;
    for ((ros_type, name), field) in parsed.iter().zip(T::FIELDS) {
        assert_eq!(name, field.name, "{}: field order", T::SCHEMA_NAME);
        let (size, align) = ros_type_size_align(ros_type);
        cdr_offset = cdr_offset.next_multiple_of(align);
        assert_eq!(size, field.size, "{}.{}: size", T::SCHEMA_NAME, name);
        assert_eq!(
            cdr_offset,
            field.offset,
            "{}.{}: offset",
            T::SCHEMA_NAME,
            name
        );
        cdr_offset += size;
    }
    assert_eq!(
        cdr_offset,
        size_of::<T>(),
        "{}: implicit padding",
        T::SCHEMA_NAME
    );
}

fn offsets<T: Layout>() -> Vec<(&'static str, usize)> {
    T::FIELDS.iter().map(|f| (f.name, f.offset)).collect()
}

#[test]
fn every_schema_matches_its_struct() {
    assert_schema_matches::<SampleHeader>();
    assert_schema_matches::<Create2Sensors>();
    assert_schema_matches::<WheelSpeedCommand>();
    assert_schema_matches::<Compass>();
    assert_schema_matches::<Pose>();
    assert_schema_matches::<HeadingSetpoint>();
    assert_schema_matches::<SimTruth>();
    assert_schema_matches::<Heartbeat>();
    assert_schema_matches::<ServiceStatusRow>();
    assert_schema_matches::<DaemonStatus>();
    assert_schema_matches::<DaemonEvent>();
    assert_schema_matches::<SimFault>();
    assert_schema_matches::<SafeStop>();
    assert_schema_matches::<ControlRequest>();
    assert_schema_matches::<ControlResponse>();
}

#[test]
fn sizes_and_alignments_are_pinned() {
    let pinned: &[(&str, usize, usize, usize, usize)] = &[
        (
            "SampleHeader",
            size_of::<SampleHeader>(),
            align_of::<SampleHeader>(),
            24,
            8,
        ),
        (
            "Create2Sensors",
            size_of::<Create2Sensors>(),
            align_of::<Create2Sensors>(),
            80,
            8,
        ),
        (
            "WheelSpeedCommand",
            size_of::<WheelSpeedCommand>(),
            align_of::<WheelSpeedCommand>(),
            40,
            8,
        ),
        (
            "Compass",
            size_of::<Compass>(),
            align_of::<Compass>(),
            72,
            8,
        ),
        ("Pose", size_of::<Pose>(), align_of::<Pose>(), 224, 8),
        (
            "HeadingSetpoint",
            size_of::<HeadingSetpoint>(),
            align_of::<HeadingSetpoint>(),
            56,
            8,
        ),
        (
            "SimTruth",
            size_of::<SimTruth>(),
            align_of::<SimTruth>(),
            96,
            8,
        ),
        (
            "Heartbeat",
            size_of::<Heartbeat>(),
            align_of::<Heartbeat>(),
            72,
            8,
        ),
        (
            "ServiceStatusRow",
            size_of::<ServiceStatusRow>(),
            align_of::<ServiceStatusRow>(),
            72,
            8,
        ),
        (
            "DaemonStatus",
            size_of::<DaemonStatus>(),
            align_of::<DaemonStatus>(),
            32 + 16 * 72,
            8,
        ),
        (
            "DaemonEvent",
            size_of::<DaemonEvent>(),
            align_of::<DaemonEvent>(),
            208,
            8,
        ),
        (
            "SimFault",
            size_of::<SimFault>(),
            align_of::<SimFault>(),
            40,
            8,
        ),
        (
            "SafeStop",
            size_of::<SafeStop>(),
            align_of::<SafeStop>(),
            72,
            8,
        ),
        (
            "ControlRequest",
            size_of::<ControlRequest>(),
            align_of::<ControlRequest>(),
            72,
            8,
        ),
        (
            "ControlResponse",
            size_of::<ControlResponse>(),
            align_of::<ControlResponse>(),
            160,
            8,
        ),
    ];
    for (name, size, align, pinned_size, pinned_align) in pinned {
        assert_eq!(size, pinned_size, "size of {name}");
        assert_eq!(align, pinned_align, "alignment of {name}");
    }
}

#[test]
fn field_offsets_are_pinned() {
    assert_eq!(
        offsets::<SampleHeader>(),
        [("sequence", 0), ("acquired_ns", 8), ("published_ns", 16)]
    );
    assert_eq!(
        offsets::<Create2Sensors>(),
        [
            ("header", 0),
            ("good_frames", 24),
            ("bad_frames", 32),
            ("battery_voltage_mv", 40),
            ("battery_current_ma", 42),
            ("battery_charge_mah", 44),
            ("battery_capacity_mah", 46),
            ("left_encoder_counts", 48),
            ("right_encoder_counts", 50),
            ("requested_left_mm_s", 52),
            ("requested_right_mm_s", 54),
            ("requested_velocity_mm_s", 56),
            ("requested_radius_mm", 58),
            ("left_motor_current_ma", 60),
            ("right_motor_current_ma", 62),
            ("bumps_wheel_drops", 64),
            ("cliffs", 65),
            ("oi_mode", 66),
            ("charging_state", 67),
            ("battery_temperature_c", 68),
            ("stasis", 69),
            ("light_bumper", 70),
            ("link_state", 71),
            ("commands_ignored_latched", 72),
            ("safe_stop_latched", 76),
            ("reserved", 77),
        ]
    );
    assert_eq!(
        offsets::<WheelSpeedCommand>(),
        [
            ("header", 0),
            ("valid_until_ns", 24),
            ("left_mm_s", 32),
            ("right_mm_s", 34),
            ("reserved", 36)
        ]
    );
    assert_eq!(
        offsets::<Compass>(),
        [
            ("header", 0),
            ("yaw_rad", 24),
            ("heading_deg", 32),
            ("yaw_variance_rad2", 36),
            ("field_x_gauss", 40),
            ("field_y_gauss", 44),
            ("field_z_gauss", 48),
            ("field_norm_ratio", 52),
            ("overflow_count", 56),
            ("raw_x_counts", 60),
            ("raw_y_counts", 62),
            ("raw_z_counts", 64),
            ("gain_lsb_per_gauss", 66),
            ("valid", 68),
            ("flags", 69),
            ("reserved", 70),
        ]
    );
    assert_eq!(
        offsets::<Pose>(),
        [
            ("header", 0),
            ("x_m", 24),
            ("y_m", 32),
            ("yaw_rad", 40),
            ("linear_speed_m_s", 48),
            ("yaw_rate_rad_s", 56),
            ("covariance", 64),
            ("odometer_m", 136),
            ("compass_innovation_rad", 144),
            ("compass_nis", 152),
            ("diameter_ratio", 160),
            ("diameter_ratio_variance", 168),
            ("wheelbase_scale", 176),
            ("wheelbase_scale_variance", 184),
            ("glitches_rejected", 192),
            ("bound_rejections", 196),
            ("command_rejections", 200),
            ("rebaselines", 204),
            ("compass_accepted", 208),
            ("compass_rejected", 212),
            ("compass_resets", 216),
            ("last_rejection_reason", 220),
            ("valid", 221),
            ("estimator", 222),
            ("reserved", 223),
        ]
    );
    assert_eq!(
        offsets::<HeadingSetpoint>(),
        [
            ("header", 0),
            ("yaw_rad", 24),
            ("speed_mm_s", 32),
            ("deadline_ns", 40),
            ("mode", 48),
            ("reserved", 49)
        ]
    );
    assert_eq!(
        offsets::<SimTruth>(),
        [
            ("header", 0),
            ("x_m", 24),
            ("y_m", 32),
            ("yaw_rad", 40),
            ("left_speed_mm_s", 48),
            ("right_speed_mm_s", 56),
            ("left_travel_mm", 64),
            ("right_travel_mm", 72),
            ("odometer_mm", 80),
            ("left_encoder_counts", 88),
            ("right_encoder_counts", 90),
            ("oi_mode", 92),
            ("bumps_wheel_drops", 93),
            ("client_connected", 94),
            ("reserved", 95),
        ]
    );
    assert_eq!(
        offsets::<Heartbeat>(),
        [
            ("header", 0),
            ("pid", 24),
            ("generation", 28),
            ("state", 32),
            ("reserved", 33),
            ("service", 40)
        ]
    );
    assert_eq!(
        offsets::<ServiceStatusRow>(),
        [
            ("name", 0),
            ("uptime_ms", 32),
            ("last_restart_latency_us", 40),
            ("pid", 48),
            ("restarts", 52),
            ("last_exit_code", 56),
            ("last_exit_signal", 60),
            ("state", 64),
            ("sched_policy", 65),
            ("sched_priority", 66),
            ("nice", 67),
            ("standby_pid", 68),
        ]
    );
    assert_eq!(
        offsets::<DaemonStatus>(),
        [
            ("header", 0),
            ("row_count", 24),
            ("daemon_pid", 28),
            ("rows", 32)
        ]
    );
    assert_eq!(
        offsets::<DaemonEvent>(),
        [
            ("header", 0),
            ("value", 24),
            ("pid", 32),
            ("code", 36),
            ("kind", 40),
            ("level", 41),
            ("reserved", 42),
            ("service", 48),
            ("message", 80),
        ]
    );
    assert_eq!(
        offsets::<SimFault>(),
        [
            ("header", 0),
            ("rate", 24),
            ("duration_ms", 32),
            ("kind", 36),
            ("reserved", 37)
        ]
    );
    assert_eq!(
        offsets::<ControlRequest>(),
        [
            ("header", 0),
            ("signal", 24),
            ("duration_ms", 28),
            ("operation", 32),
            ("reserved", 33),
            ("service", 40)
        ]
    );
    assert_eq!(
        offsets::<ControlResponse>(),
        [("header", 0), ("ok", 24), ("reserved", 25), ("message", 32)]
    );
}

#[test]
#[allow(unsafe_code)]
fn iceoryx2_type_names_are_the_stable_ones() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: `type_name` is unsafe only because a wrong name would break matching.
    let names = unsafe {
        [
            (Pose::type_name(), Pose::TYPE_NAME),
            (Create2Sensors::type_name(), Create2Sensors::TYPE_NAME),
            (Compass::type_name(), Compass::TYPE_NAME),
            (DaemonStatus::type_name(), DaemonStatus::TYPE_NAME),
        ]
    };
    for (derived, declared) in names {
        assert_eq!(derived, declared);
        assert!(declared.starts_with("reckon."));
    }
}

#[test]
fn schema_text_carries_its_dependencies() {
    let text = ros2msg_text::<DaemonStatus>();
    assert!(text.contains("MSG: reckon_msgs/SampleHeader\nuint64 sequence"));
    assert!(text.contains("MSG: reckon_msgs/ServiceStatusRow\nuint8[32] name"));
    assert_eq!(ros2msg_text::<SampleHeader>(), SampleHeader::schema_msg());
}

#[test]
fn registry_names_are_unique_and_found() {
    for (index, topic) in crate::TOPICS.iter().enumerate() {
        assert!(
            crate::TOPICS[index + 1..]
                .iter()
                .all(|other| other.name != topic.name)
        );
        assert_eq!(crate::registry::find(topic.name), Some(*topic));
        assert_eq!(
            crate::registry::find(&format!("/{}", topic.name)),
            Some(*topic)
        );
        if topic.rate_hz > 0.0 && topic.name != "reckon/heartbeat" && topic.name != "daemon/status"
        {
            // The logger needs at least 5 s of history to bridge a restart.
            assert!(
                topic.history_depth as f64 >= 5.0 * topic.rate_hz,
                "{}",
                topic.name
            );
        }
    }
    assert_eq!(crate::registry::find("no/such/topic"), None);
}

#[test]
fn fingerprint_is_stable_within_a_build() {
    assert_eq!(crate::layout_fingerprint(), crate::layout_fingerprint());
    assert_ne!(crate::layout_fingerprint(), 0);
}

#[test]
fn bytes_round_trip_and_equal_the_cdr_body() {
    let mut pose = Pose {
        x_m: 1.5,
        yaw_rad: -0.25,
        compass_accepted: 7,
        valid: 1,
        ..Pose::default()
    };
    pose.header.sequence = 42;
    let bytes = crate::layout::as_bytes(&pose);
    assert_eq!(bytes.len(), core::mem::size_of::<Pose>());
    assert_eq!(&bytes[..8], &42u64.to_le_bytes());
    assert_eq!(&bytes[24..32], &1.5f64.to_le_bytes());
    let back: Pose = crate::layout::from_bytes(bytes).unwrap();
    assert_eq!(back, pose);
    assert!(crate::layout::from_bytes::<Pose>(&bytes[1..]).is_none());
}

/// Every wire type's full ros2msg schema, in one text: pinned in
/// `ipc-types/tests/ros2msg-schemas.txt`, so that no change to a struct (or to how its schema
/// is made) changes a schema unnoticed. After a deliberate change:
/// `RECKON_BLESS_SCHEMAS=1 cargo test -p reckon-ipc-types schemas_are_pinned`.
#[test]
fn schemas_are_pinned() {
    fn one<T: Layout>(text: &mut String) {
        text.push_str(&format!("### {}\n", T::SCHEMA_NAME));
        text.push_str(&ros2msg_text::<T>());
    }
    let mut text = String::new();
    one::<SampleHeader>(&mut text);
    one::<Create2Sensors>(&mut text);
    one::<WheelSpeedCommand>(&mut text);
    one::<Compass>(&mut text);
    one::<Pose>(&mut text);
    one::<HeadingSetpoint>(&mut text);
    one::<SimTruth>(&mut text);
    one::<Heartbeat>(&mut text);
    one::<ServiceStatusRow>(&mut text);
    one::<DaemonStatus>(&mut text);
    one::<DaemonEvent>(&mut text);
    one::<SafeStop>(&mut text);
    one::<SimFault>(&mut text);
    one::<ControlRequest>(&mut text);
    one::<ControlResponse>(&mut text);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2msg-schemas.txt");
    if std::env::var_os("RECKON_BLESS_SCHEMAS").is_some() {
        std::fs::write(path, &text).unwrap();
    }
    let pinned = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        text == pinned,
        "the ros2msg schemas changed; the new text:\n{text}"
    );
}

/// Every enumeration: each value's name reads back, the enum takes each value and refuses
/// every other byte, and no two values share a name.
#[test]
fn every_wire_enum_round_trips_and_refuses_unknown_bytes() {
    macro_rules! check {
        ($($module:ident :: $Enum:ident),+ $(,)?) => {$({
            use crate::samples::$module as m;
            let mut names = std::collections::BTreeSet::new();
            for &value in m::ALL {
                let name = m::name(value);
                assert_ne!(name, "unknown", "{}: {value}", stringify!($module));
                assert!(names.insert(name), "{}: {name} twice", stringify!($module));
                assert_eq!(m::from_name(name), Some(value));
                let typed = m::$Enum::try_from(value).unwrap();
                assert_eq!(u8::from(typed), value);
                assert_eq!(typed.name(), name);
                assert_eq!(typed.to_string(), name);
            }
            for byte in 0..=u8::MAX {
                assert_eq!(m::ALL.contains(&byte), m::$Enum::try_from(byte).is_ok());
                if !m::ALL.contains(&byte) {
                    assert_eq!(m::name(byte), "unknown");
                    assert_eq!(m::$Enum::try_from(byte), Err(byte));
                }
            }
            assert_eq!(m::from_name("no-such-name"), None);
        })+};
    }
    check!(
        link_state::LinkState,
        oi_mode::OiMode,
        estimator_kind::EstimatorKind,
        rejection_reason::RejectionReason,
        setpoint_mode::SetpointMode,
        heartbeat_state::HeartbeatState,
        service_state::ServiceState,
        sched_policy::SchedPolicy,
        event_kind::EventKind,
        log_level::LogLevel,
        sim_fault_kind::SimFaultKind,
        control_operation::ControlOperation,
    );
}
