//! The heading controller on the real stack: SIGKILL while driving stops the robot within the
//! serial driver's dead-man timeout; a silent estimator makes the controller command a stop.

use reckon_ipc_types::{
    HeadingSetpoint, Pose, SimTruth, WheelSpeedCommand, registry, setpoint_mode,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

struct Stack {
    controller: u32,
    odometry: u32,
}

fn start_stack(harness: &Harness) -> Stack {
    let (_sim, _lines, link) = harness.start_sim(&[]);
    let mut driver = harness.command("reckon-serial-driver");
    driver.args(["--port", &link, "--dead-man-ms", "250"]);
    harness.spawn(driver);
    let mut odometry = harness.command("reckon-odometry");
    odometry.args([
        "--fresh",
        "--checkpoint",
        &harness
            .dir
            .join("odometry.checkpoint")
            .display()
            .to_string(),
    ]);
    let odometry = harness.spawn(odometry);
    let mut controller = harness.command("reckon-heading-controller");
    controller.args(["--stale-pose-ms", "100"]);
    let controller = harness.spawn(controller);
    Stack {
        controller,
        odometry,
    }
}

fn speed(truth: &SimTruth) -> f64 {
    truth
        .left_speed_mm_s
        .abs()
        .max(truth.right_speed_mm_s.abs())
}

fn drive_ahead(setpoints: &mut TopicPublisher<HeadingSetpoint>, truth: &TopicSubscriber<SimTruth>) {
    let setpoint = HeadingSetpoint {
        mode: setpoint_mode::HOLD_HEADING,
        speed_mm_s: 200.0,
        yaw_rad: 0.0,
        deadline_ns: monotonic_ns() + 60_000_000_000,
        ..HeadingSetpoint::default()
    };
    let moving = wait_until(Duration::from_secs(15), || {
        // Re-send until the controller is up and has it (setpoints keep a history of 1).
        let _ = setpoints.publish(setpoint, monotonic_ns());
        truth
            .latest()
            .ok()
            .flatten()
            .is_some_and(|t| speed(&t) > 150.0)
    });
    assert!(moving, "the robot never drove");
}

#[test]
fn sigkill_of_the_controller_while_driving_stops_the_robot_within_the_dead_man_timeout() {
    let harness = Harness::new("controller_kill", Duration::from_secs(120));
    let stack = start_stack(&harness);
    let node = harness.node("test");
    let truth = TopicSubscriber::<SimTruth>::new(
        &node,
        registry::SIM_TRUTH,
        SubscriberOptions::everything(registry::SIM_TRUTH),
    )
    .unwrap();
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    drive_ahead(&mut setpoints, &truth);
    std::thread::sleep(Duration::from_millis(500));
    let _ = truth.drain(|_| {});
    let killed_ns = monotonic_ns();
    harness.signal(stack.controller, nix::sys::signal::Signal::SIGKILL);
    std::thread::sleep(Duration::from_millis(1200));
    let mut samples = Vec::new();
    truth.drain(|t| samples.push(*t)).unwrap();
    let stopped = samples
        .iter()
        .find(|t| t.header.acquired_ns > killed_ns && speed(t) < 10.0)
        .expect("the robot stopped");
    let after_ms = (stopped.header.acquired_ns - killed_ns) as f64 / 1e6;
    eprintln!("robot stopped (< 10 mm/s) {after_ms:.0} ms after the controller was killed");
    // The dead-man timer (250 ms) — the last command's own validity (150 ms) may end it
    // sooner — plus the motors' 50 ms time constant to spin down below 10 mm/s.
    assert!(
        after_ms < 250.0 + 300.0,
        "stopped {after_ms:.0} ms after the kill"
    );
}

#[test]
fn a_silent_estimator_makes_the_controller_command_a_stop_within_100_ms_of_its_limit() {
    let harness = Harness::new("controller_stale", Duration::from_secs(120));
    let stack = start_stack(&harness);
    let node = harness.node("test");
    let truth =
        TopicSubscriber::<SimTruth>::new(&node, registry::SIM_TRUTH, SubscriberOptions::LATEST)
            .unwrap();
    let poses = TopicSubscriber::<Pose>::new(
        &node,
        registry::FUSED_POSE,
        SubscriberOptions::everything(registry::FUSED_POSE),
    )
    .unwrap();
    let wheels = TopicSubscriber::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions::everything(registry::WHEEL_SPEEDS),
    )
    .unwrap();
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    drive_ahead(&mut setpoints, &truth);
    let mut last_pose_ns = 0;
    poses
        .drain(|p| last_pose_ns = last_pose_ns.max(p.header.published_ns))
        .unwrap();
    let _ = wheels.drain(|_| {});
    harness.signal(stack.odometry, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_millis(800));
    poses
        .drain(|p| last_pose_ns = last_pose_ns.max(p.header.published_ns))
        .unwrap();
    let mut first_stop_ns = None;
    wheels
        .drain(|command| {
            if first_stop_ns.is_none()
                && command.header.published_ns > last_pose_ns
                && command.left_mm_s == 0
                && command.right_mm_s == 0
            {
                first_stop_ns = Some(command.header.published_ns);
            }
        })
        .unwrap();
    harness.signal(stack.odometry, nix::sys::signal::Signal::SIGCONT);
    assert!(last_pose_ns > 0, "poses arrived before the estimator froze");
    let stop_ns = first_stop_ns.expect("the controller commanded a stop");
    let after_ms = (stop_ns - last_pose_ns) as f64 / 1e6;
    eprintln!("stop commanded {after_ms:.0} ms after the last pose");
    assert!(
        after_ms <= 100.0 + 100.0,
        "stop commanded {after_ms:.0} ms after the last pose (limit 100 ms)"
    );
    assert!(
        after_ms >= 90.0,
        "not before the staleness limit: {after_ms:.0} ms"
    );
}
