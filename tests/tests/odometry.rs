//! The estimator process on the real stack: its poses follow the robot, and a SIGKILL in the
//! middle of a run loses no distance (hot restart from the checkpoint).

use reckon_ipc_types::{Create2Sensors, Pose, SimTruth, WheelSpeedCommand, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_odometry::estimator::Estimator;
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

fn drive_for(
    commands: &mut TopicPublisher<WheelSpeedCommand>,
    left: i16,
    right: i16,
    seconds: f64,
    mut each: impl FnMut(),
) {
    let end = monotonic_ns() + (seconds * 1e9) as u64;
    while monotonic_ns() < end {
        let command = WheelSpeedCommand {
            left_mm_s: left,
            right_mm_s: right,
            ..Default::default()
        };
        commands.publish(command, monotonic_ns()).unwrap();
        each();
        std::thread::sleep(Duration::from_millis(15));
    }
}

#[test]
fn sigkill_of_the_estimator_mid_run_loses_no_distance() {
    let harness = Harness::new("odometry_hot", Duration::from_secs(120));
    let (_sim, _lines, link) = harness.start_sim(&["--left-diameter-scale", "1.003"]);
    let mut driver = harness.command("reckon-serial-driver");
    driver.args(["--port", &link]);
    harness.spawn(driver);
    let checkpoint = harness
        .dir
        .join("odometry.checkpoint")
        .display()
        .to_string();
    let odometry = |fresh: bool| {
        let mut command = harness.command("reckon-odometry");
        command.args(["--checkpoint", &checkpoint]);
        if fresh {
            command.arg("--fresh");
        }
        harness.spawn(command)
    };
    let node = harness.node("test");
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::everything(registry::CREATE2_SENSORS),
    )
    .unwrap();
    let fused = TopicSubscriber::<Pose>::new(
        &node,
        registry::FUSED_POSE,
        SubscriberOptions::everything(registry::FUSED_POSE),
    )
    .unwrap();
    let truth =
        TopicSubscriber::<SimTruth>::new(&node, registry::SIM_TRUTH, SubscriberOptions::LATEST)
            .unwrap();
    let mut commands =
        TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS).unwrap();
    let first = odometry(true);
    assert!(
        wait_until(Duration::from_secs(10), || fused
            .latest()
            .ok()
            .flatten()
            .is_some()),
        "no fused pose"
    );

    // Everything the estimator saw, to replay it uninterrupted afterwards.
    let mut recorded: Vec<Create2Sensors> = Vec::new();
    let record = |recorded: &mut Vec<Create2Sensors>| sensors.drain(|s| recorded.push(*s)).unwrap();
    record(&mut recorded);
    recorded.clear();
    let _ = fused.latest();
    let mut last_pose = None;
    drive_for(&mut commands, 200, 260, 2.0, || {});
    record(&mut recorded);
    harness.signal(first, nix::sys::signal::Signal::SIGKILL);
    assert!(harness.wait_exit(first, Duration::from_secs(5)).is_some());
    // Keep driving while it is down, then restart it from its checkpoint.
    drive_for(&mut commands, 200, 260, 0.7, || {});
    record(&mut recorded);
    odometry(false);
    drive_for(&mut commands, 250, 200, 2.0, || {});
    drive_for(&mut commands, 0, 0, 0.6, || {});
    record(&mut recorded);
    fused.drain(|p| last_pose = Some(*p)).unwrap();
    let restarted = last_pose.expect("poses after the restart");

    // The same samples, uninterrupted, through the same estimator core. The robot stood at
    // the origin until the recording began, so replaying from there is the uninterrupted run.
    let mut estimator = Estimator::default();
    let mut uninterrupted = None;
    for sample in &recorded {
        if let Some(estimates) = estimator.on_sensors(sample) {
            uninterrupted = Some(estimates.fused);
        }
    }
    let uninterrupted = uninterrupted.unwrap();
    assert!(
        uninterrupted.odometer_m > 0.8,
        "the robot drove: {} m",
        uninterrupted.odometer_m
    );
    let gap_m = ((restarted.x_m - uninterrupted.x_m).powi(2)
        + (restarted.y_m - uninterrupted.y_m).powi(2))
    .sqrt();
    assert!(
        gap_m < 0.01,
        "restarted ({:.4}, {:.4}) vs uninterrupted ({:.4}, {:.4}): {:.1} mm apart",
        restarted.x_m,
        restarted.y_m,
        uninterrupted.x_m,
        uninterrupted.y_m,
        gap_m * 1000.0
    );
    // And both follow the robot.
    let world = truth.latest().unwrap().unwrap();
    let to_truth =
        ((restarted.x_m - world.x_m).powi(2) + (restarted.y_m - world.y_m).powi(2)).sqrt();
    assert!(to_truth < 0.05, "{to_truth} m from the simulator's truth");
}
