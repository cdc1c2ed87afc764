//! Simulator + serial driver + a wheel-command publisher (this test process), end to end over
//! a real pty and real shared memory.

use reckon_ipc_types::{Create2Sensors, SimTruth, WheelSpeedCommand, link_state, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

fn start_driver(harness: &Harness, link: &str) -> u32 {
    let mut driver = harness.command("reckon-serial-driver");
    driver.args(["--port", link]);
    harness.spawn(driver)
}

fn all_of<T: reckon_ipc_types::Sample>(subscriber: &TopicSubscriber<T>) -> Vec<T> {
    let mut samples = Vec::new();
    subscriber.drain(|s| samples.push(*s)).expect("drain");
    samples
}

fn everything<T: reckon_ipc_types::Sample>(
    node: &reckon_kit::IpcNode,
    topic: &'static reckon_ipc_types::Topic,
) -> TopicSubscriber<T> {
    TopicSubscriber::<T>::new(node, topic, SubscriberOptions::everything(topic))
        .expect("subscriber")
}

fn drive(
    publisher: &mut TopicPublisher<WheelSpeedCommand>,
    left: i16,
    right: i16,
    seconds: f64,
) -> u64 {
    let mut last = 0;
    let end = monotonic_ns() + (seconds * 1e9) as u64;
    while monotonic_ns() < end {
        let command = WheelSpeedCommand {
            left_mm_s: left,
            right_mm_s: right,
            ..Default::default()
        };
        last = publisher
            .publish(command, monotonic_ns())
            .expect("publish")
            .published_ns;
        std::thread::sleep(Duration::from_millis(15));
    }
    last
}

fn wait_for_link_up(sensors: &TopicSubscriber<Create2Sensors>) {
    let up = wait_until(Duration::from_secs(10), || {
        sensors
            .latest()
            .ok()
            .flatten()
            .is_some_and(|s| s.link_state == link_state::UP)
    });
    assert!(up, "the driver never reported the link up");
}

#[test]
fn encoder_counts_on_the_sensors_topic_match_the_simulators_wheel_travel() {
    let harness = Harness::new("serial_counts", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&[]);
    start_driver(&harness, &link);
    let node = harness.node("test");
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::LATEST,
    )
    .unwrap();
    let truth =
        TopicSubscriber::<SimTruth>::new(&node, registry::SIM_TRUTH, SubscriberOptions::LATEST)
            .unwrap();
    let mut commands =
        TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS).unwrap();
    wait_for_link_up(&sensors);
    drive(&mut commands, 150, 250, 2.0);
    drive(&mut commands, 0, 0, 0.6);
    let sample = sensors.latest().unwrap().expect("sensor sample");
    let world = truth.latest().unwrap().expect("truth sample");
    assert_eq!(sample.left_encoder_counts, world.left_encoder_counts);
    assert_eq!(sample.right_encoder_counts, world.right_encoder_counts);
    let counts_per_mm = reckon_ipc_types::constants::COUNTS_PER_MM;
    let left_mm = f64::from(sample.left_encoder_counts) / counts_per_mm;
    let right_mm = f64::from(sample.right_encoder_counts) / counts_per_mm;
    assert!(
        (left_mm - world.left_travel_mm).abs() < 1.0,
        "left {left_mm} vs {}",
        world.left_travel_mm
    );
    assert!(
        (right_mm - world.right_travel_mm).abs() < 1.0,
        "right {right_mm} vs {}",
        world.right_travel_mm
    );
    assert!(
        right_mm > 400.0 && left_mm > 200.0,
        "the robot drove: {left_mm} {right_mm}"
    );
    assert_eq!(sample.bad_frames, 0);
    assert_eq!(sample.oi_mode, reckon_ipc_types::oi_mode::SAFE);
}

#[test]
fn keeps_publishing_and_counts_bad_frames_under_glitches_and_corruption() {
    let harness = Harness::new("serial_corrupt", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&[
        "--corrupt-rate",
        "0.01",
        "--insert-rate",
        "0.002",
        "--drop-rate",
        "0.002",
        "--glitch-rate",
        "0.02",
    ]);
    start_driver(&harness, &link);
    let node = harness.node("test");
    let sensors = everything::<Create2Sensors>(&node, registry::CREATE2_SENSORS);
    let mut commands =
        TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS).unwrap();
    wait_for_link_up(&sensors);
    let _ = all_of(&sensors);
    drive(&mut commands, 200, 200, 3.0);
    let samples = all_of(&sensors);
    // ~200 frames in 3 s; at 1% corruption per byte about half the 70-byte frames are lost.
    assert!(samples.len() > 40, "only {} samples in 3 s", samples.len());
    let last = samples.last().unwrap();
    assert!(
        last.bad_frames > 10,
        "bad frames counted: {}",
        last.bad_frames
    );
    assert!(last.good_frames > 40);
    let sequences: Vec<u64> = samples.iter().map(|s| s.header.sequence).collect();
    assert!(
        sequences.windows(2).all(|w| w[1] == w[0] + 1),
        "no sample lost between driver and test"
    );
}

#[test]
fn reconnects_by_itself_after_a_two_second_unplug() {
    let harness = Harness::new("serial_unplug", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&["--unplug-at-s", "1.5", "--unplug-for-s", "2"]);
    let driver = start_driver(&harness, &link);
    let node = harness.node("test");
    let sensors = everything::<Create2Sensors>(&node, registry::CREATE2_SENSORS);
    let mut states = Vec::new();
    let recovered = wait_until(Duration::from_secs(15), || {
        for sample in all_of(&sensors) {
            if states.last() != Some(&sample.link_state) {
                states.push(sample.link_state);
            }
        }
        states.contains(&link_state::LOST) && states.last() == Some(&link_state::UP)
    });
    assert!(recovered, "link states seen: {states:?}");
    let up_after_lost = states.iter().position(|s| *s == link_state::LOST).unwrap();
    assert!(states[up_after_lost..].contains(&link_state::UP));
    assert!(
        harness
            .wait_exit(driver, Duration::from_millis(10))
            .is_none(),
        "the driver must not restart to reconnect"
    );
}

#[test]
fn wheels_stop_within_the_dead_man_timeout_after_commands_stop() {
    let harness = Harness::new("serial_deadman", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&[]);
    start_driver(&harness, &link);
    let node = harness.node("test");
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::LATEST,
    )
    .unwrap();
    let truth = everything::<SimTruth>(&node, registry::SIM_TRUTH);
    let mut commands =
        TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS).unwrap();
    wait_for_link_up(&sensors);
    let last_command_ns = drive(&mut commands, 200, 200, 1.5);
    std::thread::sleep(Duration::from_millis(1000));
    let samples = all_of(&truth);
    let after: Vec<&SimTruth> = samples
        .iter()
        .filter(|s| s.header.acquired_ns > last_command_ns)
        .collect();
    let speed = |s: &SimTruth| s.left_speed_mm_s.abs().max(s.right_speed_mm_s.abs());
    let ms_after = |s: &SimTruth| (s.header.acquired_ns - last_command_ns) as f64 / 1e6;
    // Still driving 200 ms after the last command (inside the 250 ms dead-man window)...
    let at_200 = after
        .iter()
        .find(|s| ms_after(s) >= 200.0)
        .expect("truth at +200 ms");
    assert!(
        speed(at_200) > 150.0,
        "stopped too early: {} mm/s at {:.0} ms",
        speed(at_200),
        ms_after(at_200)
    );
    // ...and stopped once the dead-man fired (plus the motors' 50 ms lag to spin down).
    let stopped = after
        .iter()
        .find(|s| speed(s) < 10.0)
        .expect("the robot stopped");
    assert!(
        ms_after(stopped) < 250.0 + 300.0,
        "stopped {:.0} ms after the last command",
        ms_after(stopped)
    );
}

/// The seed paper's Arduino lines (`heading,left,right`, AVR `int` counters that wrap at
/// 2^16) written into a real pty: the driver publishes the wrapped counts as the Create's
/// encoder registers and the heading as a compass sample, and counts a garbage line as bad.
#[test]
fn the_papers_ascii_lines_become_encoder_registers_and_compass_headings() {
    use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
    let harness = Harness::new("serial_ascii", Duration::from_secs(90));
    let pair = nix::pty::openpty(None, None).expect("openpty");
    let mut termios = tcgetattr(&pair.slave).expect("tcgetattr");
    cfmakeraw(&mut termios);
    tcsetattr(&pair.slave, SetArg::TCSANOW, &termios).expect("tcsetattr");
    let slave = nix::unistd::ttyname(&pair.slave).expect("ttyname");
    let mut driver = harness.command("reckon-serial-driver");
    driver.arg("--port").arg(&slave).args(["--input", "ascii"]);
    harness.spawn(driver);
    let node = harness.node("test");
    let sensors = everything::<Create2Sensors>(&node, registry::CREATE2_SENSORS);
    let compass = everything::<reckon_ipc_types::Compass>(&node, registry::COMPASS_HEADING);

    // Lines until the driver has the port open and reports the link up; the left counter
    // steps +10000, so it wraps as an AVR int every few lines, the right one steps -20.
    let line = |index: i64| {
        let left = (10_000 * index + 32_768).rem_euclid(65_536) - 32_768;
        format!("45.0,{left},{}\n", -20 * index)
    };
    let mut index = 0i64;
    let mut first: Option<Create2Sensors> = None;
    let write = |text: &str| {
        let _ = nix::unistd::write(&pair.master, text.as_bytes());
    };
    let up = wait_until(Duration::from_secs(10), || {
        write(&line(index));
        index += 1;
        std::thread::sleep(Duration::from_millis(15));
        first = all_of(&sensors).last().copied().or(first);
        first.is_some_and(|s| s.link_state == link_state::UP)
    });
    assert!(up, "the driver never reported the link up");
    std::thread::sleep(Duration::from_millis(100));
    let first = all_of(&sensors).last().copied().or(first).unwrap();
    let _ = all_of(&compass);
    write("12,34\n");
    for _ in 0..20 {
        write(&line(index));
        index += 1;
        std::thread::sleep(Duration::from_millis(15));
    }
    std::thread::sleep(Duration::from_millis(200));
    let frames = all_of(&sensors);
    let last = frames
        .last()
        .copied()
        .expect("frames after the link came up");
    assert_eq!(frames.len(), 20, "one frame per line");
    // 20 lines after `first`: +200000 counts left (across three wraps), -400 right.
    assert_eq!(
        last.left_encoder_counts,
        first
            .left_encoder_counts
            .wrapping_add((200_000 % 65_536) as u16)
    );
    assert_eq!(
        last.right_encoder_counts,
        first.right_encoder_counts.wrapping_sub(400)
    );
    assert_eq!(last.bad_frames, first.bad_frames + 1, "the garbage line");
    let headings = all_of(&compass);
    assert_eq!(headings.len(), 20, "one compass sample per line");
    let sample = headings.last().unwrap();
    assert_eq!(sample.valid, 1);
    assert!((sample.heading_deg - 45.0).abs() < 1e-4);
    assert!(
        (sample.yaw_rad - std::f64::consts::FRAC_PI_4).abs() < 1e-9,
        "heading 45° (north-east) is yaw +45°: {}",
        sample.yaw_rad
    );
}
