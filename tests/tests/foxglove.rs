//! The live view against Foxglove's own client libraries: the shipped stack with
//! `reckon-foxglove` enabled, and `tests/node/foxglove_client.mjs` (`@foxglove/ws-protocol`,
//! `@foxglove/rosmsg2-serialization`, protobufjs) as the client. It must find a channel for
//! every registry topic with its ros2msg schema, decode 50 consecutive fused poses with the
//! advertised schema, get the scene and the transforms; with `allow_commands = false` a
//! client's setpoint is refused and the robot does not turn; with it on the simulated robot
//! turns (truth) and NaN, infinite, unknown-mode and short setpoints are refused, nothing
//! restarts.

use reckon_ipc_types::registry::{self, TopicVisitor};
use reckon_ipc_types::{Sample, Topic};
use reckon_tests::{Harness, free_port, node_script, wait_until};
use serde_json::Value;
use std::time::Duration;

struct SchemaName;
impl TopicVisitor for SchemaName {
    type Output = &'static str;
    fn visit<T: Sample>(self, _: &'static Topic) -> &'static str {
        T::SCHEMA_NAME
    }
}

/// The shipped simulation stack with the live view on `port`, commands as given.
fn start(harness: &Harness, port: u16, allow_commands: bool) {
    let config = harness.shipped_config(true);
    let text = std::fs::read_to_string(&config).expect("config");
    let text = text
        .replace("port = 8765", &format!("port = {port}"))
        .replace(
            "allow_commands = true",
            &format!("allow_commands = {allow_commands}"),
        );
    let config = harness.write_file("sim.toml", &text);
    let mut daemon = harness.command("reckond");
    daemon.arg(&config).args(["--enable", "foxglove"]);
    harness.spawn(daemon);
    assert!(
        wait_until(Duration::from_secs(30), || {
            ["heading-controller", "foxglove"].iter().all(|name| {
                harness
                    .service_status(name)
                    .is_some_and(|row| row["state"] == "running")
            })
        }),
        "the stack with the live view did not come up"
    );
}

/// Runs the Foxglove client against `port`; its JSON report.
fn client(harness: &Harness, port: u16, publish: &str) -> Value {
    let mut wanted: Vec<String> = registry::TOPICS
        .iter()
        .map(|topic| format!("/{}", topic.name))
        .collect();
    wanted.extend(
        [
            "/odometry/fused/pose",
            "/odometry/dead_reckoning/pose",
            "/tf",
            "/daemon/events/log",
            "/odometry/heading_error",
            "/scene",
        ]
        .map(String::from),
    );
    let mut command = node_script("foxglove_client.mjs");
    command.args([
        "--url",
        &format!("ws://127.0.0.1:{port}"),
        "--topics",
        &wanted.join(","),
        "--count",
        "50",
        "--publish",
        publish,
        "--timeout-s",
        "45",
    ]);
    let output = harness.run(command);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let report: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|error| {
        panic!(
            "the Foxglove client printed no report ({error}); stdout: {stdout}\nstderr: {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    eprintln!("Foxglove client report: {report}");
    assert!(output.status.success(), "client failed: {report}");
    assert_eq!(report["errors"], serde_json::json!([]), "{report}");
    report
}

/// What every client must see, commands or not.
fn check_streams(report: &Value) {
    assert_eq!(report["missing"], serde_json::json!([]), "channels missing");
    for topic in registry::TOPICS {
        let channel = &report["channels"][format!("/{}", topic.name)];
        assert_eq!(
            channel["schemaName"],
            registry::visit(topic, SchemaName),
            "{}",
            topic.name
        );
        assert_eq!(channel["encoding"], "cdr", "{}", topic.name);
        assert_eq!(channel["schemaEncoding"], "ros2msg", "{}", topic.name);
        assert_eq!(channel["hasSchema"], true, "{}", topic.name);
    }
    for (topic, schema) in [
        ("/odometry/fused/pose", "foxglove_msgs/msg/PoseInFrame"),
        ("/tf", "foxglove_msgs/msg/FrameTransform"),
        ("/daemon/events/log", "foxglove_msgs/msg/Log"),
        ("/scene", "foxglove.SceneUpdate"),
    ] {
        assert_eq!(report["channels"][topic]["schemaName"], schema, "{topic}");
    }
    let fused = &report["fused"];
    assert_eq!(fused["schemaName"], "reckon_msgs/msg/Pose");
    let sequences = fused["sequences"].as_array().expect("sequences");
    assert_eq!(sequences.len(), 50, "fused poses decoded: {fused}");
    assert_eq!(fused["consecutive"], true, "sequence gaps: {sequences:?}");
    let entities: Vec<&str> = report["scene"]["entities"]
        .as_array()
        .expect("entities")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for entity in [
        "robot@base_link",
        "trajectory/fused@odom",
        "trajectory/truth@odom",
    ] {
        assert!(entities.contains(&entity), "{entity} not in {entities:?}");
    }
    assert_eq!(report["tf"]["parent"], "odom");
    assert!(
        report["tf"]["children"]
            .as_array()
            .is_some_and(|c| c.iter().any(|c| c == "base_link")),
        "{}",
        report["tf"]
    );
    assert!(report["headingError"]["received"].as_u64() > Some(0));
}

fn restarts(harness: &Harness, service: &str) -> u64 {
    harness
        .service_status(service)
        .and_then(|row| row["restarts"].as_u64())
        .expect("status row")
}

fn wrap_deg(angle: f64) -> f64 {
    (angle + 180.0).rem_euclid(360.0) - 180.0
}

#[test]
fn foxglove_client_sees_every_topic_and_cannot_command_when_commands_are_off() {
    let harness = Harness::new("foxglove_off", Duration::from_secs(150));
    let port = free_port();
    start(&harness, port, false);
    // A viewer that stops reading (SIGSTOP: its socket fills) must hold back neither the
    // server nor the other viewer: the second one's 50 poses below stay consecutive.
    let mut stalled = node_script("foxglove_client.mjs");
    stalled.args([
        "--url",
        &format!("ws://127.0.0.1:{port}"),
        "--watch-s",
        "120",
    ]);
    stalled.stdout(std::process::Stdio::null());
    let stalled = harness.spawn(stalled);
    std::thread::sleep(Duration::from_secs(2));
    harness.signal(stalled, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_secs(3));
    let report = client(&harness, port, "off");
    check_streams(&report);
    let capabilities = report["server"]["capabilities"].to_string();
    assert!(
        !capabilities.contains("clientPublish"),
        "commands are off, yet the server offers clientPublish: {capabilities}"
    );
    assert!(
        report["statuses"].to_string().contains("clientPublish"),
        "the refusal was not reported to the client: {}",
        report["statuses"]
    );
    let before = report["truth"]["before_deg"]
        .as_f64()
        .expect("truth before");
    let after = report["truth"]["after_deg"].as_f64().expect("truth after");
    assert!(
        wrap_deg(after - before).abs() < 2.0,
        "the robot turned from {before:.1}° to {after:.1}° on a refused setpoint"
    );
    assert_eq!(
        restarts(&harness, "foxglove"),
        0,
        "the stalled viewer restarted the server"
    );
    harness.signal(stalled, nix::sys::signal::Signal::SIGKILL);
}

#[test]
fn foxglove_setpoints_turn_the_robot_and_hostile_values_are_refused() {
    let harness = Harness::new("foxglove_on", Duration::from_secs(150));
    let port = free_port();
    start(&harness, port, true);
    let report = client(&harness, port, "on");
    check_streams(&report);
    assert!(
        report["server"]["capabilities"]
            .to_string()
            .contains("clientPublish")
    );
    let target = report["truth"]["target_deg"].as_f64().expect("target");
    let after = report["truth"]["after_deg"].as_f64().expect("truth after");
    assert!(
        wrap_deg(after - target).abs() < 5.0,
        "the robot should have turned to {target:.1}°, truth says {after:.1}°"
    );
    let refusals = report["refusals"].to_string();
    for reason in [
        "yaw_rad is not a finite number",
        "speed_mm_s is not a finite number",
        "mode is not stop",
        "not one reckon.HeadingSetpoint",
    ] {
        assert!(refusals.contains(reason), "{reason} not in {refusals}");
    }
    assert_eq!(
        report["refusals"].as_array().map(Vec::len),
        Some(5),
        "every hostile setpoint refused once: {refusals}"
    );
    let moved = report["truth"]["max_change_after_nan_deg"]
        .as_f64()
        .expect("truth after the hostile setpoints");
    assert!(
        moved < 1.0,
        "the robot moved {moved:.2}° on refused setpoints"
    );
    for service in [
        "heading-controller",
        "foxglove",
        "serial-driver",
        "odometry",
    ] {
        assert_eq!(restarts(&harness, service), 0, "{service} restarted");
    }
}
