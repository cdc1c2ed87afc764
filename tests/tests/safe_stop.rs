//! The safe-stop latch at the motors: when the daemon escalates a failure to a safe stop, the
//! serial driver drives 0/0 and ignores every wheel command until the latch is cleared; a
//! 200 Hz publisher of wheel commands does not move the simulated robot, the ignored commands
//! are counted and shown by `reckon status`, and only the daemon can publish the latch.

use reckon_ipc_types::{Create2Sensors, SafeStop, SimTruth, WheelSpeedCommand, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

/// The robot's sensors (the driver's latch state) and the simulator's truth, latest only.
fn watch_robot(
    node: &reckon_kit::IpcNode,
) -> (TopicSubscriber<Create2Sensors>, TopicSubscriber<SimTruth>) {
    let sensors =
        TopicSubscriber::new(node, registry::CREATE2_SENSORS, SubscriberOptions::LATEST).unwrap();
    let truth = TopicSubscriber::new(node, registry::SIM_TRUTH, SubscriberOptions::LATEST).unwrap();
    (sensors, truth)
}

/// Waits up to `timeout` for the driver to report `safe_stop_latched == want`; whether it did,
/// and the last sensor sample seen.
fn wait_latch(
    sensors: &TopicSubscriber<Create2Sensors>,
    want: u8,
    timeout: Duration,
) -> (bool, Create2Sensors) {
    let mut last = Create2Sensors::default();
    let reached = wait_until(timeout, || {
        if let Ok(Some(sample)) = sensors.latest() {
            last = sample;
        }
        last.safe_stop_latched == want
    });
    (reached, last)
}

/// Publishes moving wheel commands at about 200 Hz for `seconds` from a publisher of its own
/// (dropped after), waits for the robot to settle; returns how many were sent and how far the
/// simulated robot moved [m] (truth).
fn flood(
    node: &reckon_kit::IpcNode,
    truth: &TopicSubscriber<SimTruth>,
    seconds: u64,
) -> (u32, f64) {
    let mut before = None;
    assert!(wait_until(Duration::from_secs(5), || {
        before = truth.latest().unwrap().or(before);
        before.is_some()
    }));
    let before = before.unwrap();
    let mut wheels =
        TopicPublisher::<WheelSpeedCommand>::new(node, registry::WHEEL_SPEEDS).unwrap();
    let flood_until = monotonic_ns() + seconds * 1_000_000_000;
    let mut sent = 0u32;
    while monotonic_ns() < flood_until {
        let command = WheelSpeedCommand {
            left_mm_s: 200,
            right_mm_s: 200,
            valid_until_ns: monotonic_ns() + 100_000_000,
            ..WheelSpeedCommand::default()
        };
        wheels.publish(command, monotonic_ns()).unwrap();
        sent += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(wheels);
    std::thread::sleep(Duration::from_millis(300));
    let mut after = before;
    assert!(wait_until(Duration::from_secs(2), || {
        truth.latest().unwrap().is_some_and(|t| {
            after = t;
            true
        })
    }));
    (sent, (after.x_m - before.x_m).hypot(after.y_m - before.y_m))
}

#[test]
fn during_a_safe_stop_a_200_hz_wheel_command_flood_does_not_move_the_robot() {
    let harness = Harness::new("safe_stop_latch", Duration::from_secs(120));
    // The shipped stack with a heading controller that crash-loops: after two restarts it is
    // marked failed and its escalation (safe stop) runs.
    let shipped = std::fs::read_to_string(harness.shipped_config(true)).unwrap();
    let start = shipped
        .find("[services.heading-controller]")
        .expect("the controller");
    let end = start + shipped[start..].find("\n\n").expect("its end");
    let block = shipped[start..end]
        .replace(
            "command = \"reckon-heading-controller\"",
            "command = \"/bin/sh\"",
        )
        .replace(
            "args = [\"--stale-pose-ms\", \"100\"]",
            "args = [\"-c\", \"exit 3\"]",
        )
        .replace("max_restarts = 10", "max_restarts = 2");
    assert!(
        block.contains("/bin/sh") && block.contains("max_restarts = 2"),
        "{block}"
    );
    let text = format!("{}{}{}", &shipped[..start], block, &shipped[end..]);
    let config = harness.write_file("crash.toml", &text);
    let mut daemon = harness.command("reckond");
    daemon.arg(&config);
    harness.spawn(daemon);

    let node = harness.node("flood");
    let (sensors, truth) = watch_robot(&node);
    let (latched, latest_sensors) = wait_latch(&sensors, 1, Duration::from_secs(30));
    assert!(
        latched,
        "the serial driver never latched: {latest_sensors:?}; controller {:?}",
        harness.service_status("heading-controller")
    );
    assert_eq!(
        harness.service_status("heading-controller").unwrap()["state"],
        "failed"
    );
    // Only the daemon publishes the latch.
    assert!(
        TopicPublisher::<SafeStop>::new(&node, registry::SAFE_STOP).is_err(),
        "a second publisher of the safe-stop latch was admitted"
    );

    let (sent, moved_m) = flood(&node, &truth, 3);
    eprintln!(
        "{sent} wheel commands at ~200 Hz during the safe stop moved the robot {moved_m:.4} m"
    );
    assert!(moved_m < 0.01, "the safe-stopped robot moved {moved_m} m");

    // The ignored commands are counted and shown.
    let status = harness.status().expect("status");
    let latch = &status["safe_stop"];
    assert_eq!(latch["latched"], true, "{status}");
    assert_eq!(latch["cause"], "heading-controller", "{status}");
    let ignored = latch["commands_ignored"].as_u64().unwrap_or(0);
    assert!(
        ignored > 100,
        "{ignored} ignored commands counted of {sent}: {status}"
    );
    let (ok, stdout, _) = harness.reckon(&["status"]);
    assert!(ok && stdout.contains("SAFE STOP latched"), "{stdout}");
}

#[test]
fn with_the_controller_gone_the_driver_latches_on_its_own_dead_man_until_a_start() {
    let harness = Harness::new("dead_man_latch", Duration::from_secs(120));
    let (_daemon, _config) = harness.start_shipped_stack(true);
    let node = harness.node("stale");
    let (sensors, truth) = watch_robot(&node);
    let latched = |want: u8| wait_latch(&sensors, want, Duration::from_secs(10));
    let (reached, last) = latched(0);
    assert!(reached, "latched at start: {last:?}");

    // The controller goes away: the driver's dead-man fires with nobody left to command it.
    let (ok, stdout, stderr) = harness.reckon(&["stop", "heading-controller"]);
    assert!(ok, "{stdout}{stderr}");
    let (reached, last) = latched(1);
    assert!(
        reached,
        "the driver did not latch after the controller left: {last:?}"
    );

    // A stale or stray publisher now cannot move the robot.
    let (sent, moved_m) = flood(&node, &truth, 2);
    eprintln!("{sent} wheel commands after the controller left moved the robot {moved_m:.4} m");
    assert!(
        moved_m < 0.01,
        "the dead-man-latched robot moved {moved_m} m"
    );
    let status = harness.status().expect("status");
    let ignored = status["safe_stop"]["commands_ignored"]
        .as_u64()
        .unwrap_or(0);
    assert!(ignored > 100, "{ignored} of {sent} counted: {status}");

    // An operator start brings the controller back and the daemon's clear releases the latch.
    let (ok, stdout, stderr) = harness.reckon(&["start", "heading-controller"]);
    assert!(ok, "{stdout}{stderr}");
    let (reached, last) = latched(0);
    assert!(reached, "the latch was not released by the start: {last:?}");
}
