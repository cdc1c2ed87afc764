//! The HMC5883L path end to end: register-level behaviour of the simulated device over the
//! real Unix-socket bus; clear, retried errors for a missing device, a clone, a wrong ID and bus
//! errors; `reckon calibrate compass` on the running stack; EMI bursts rejected by the
//! estimator.

use embedded_hal::i2c::I2c;
use reckon_compass_driver::hmc5883l::{Config, DataRate, Gain, Hmc5883l};
use reckon_compass_driver::sim_bus::SimI2c;
use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::{
    Compass, HeadingSetpoint, Pose, SimTruth, compass_flags, registry, rejection_reason,
    setpoint_mode,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_tests::{Harness, wait_until};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A still robot facing east in a known field: declination 30°, horizontal 0.25 G, vertical
/// 0.433 G, a hard-iron offset of 1.2 G on Z only, no soft iron, no noise.
const KNOWN_FIELD: &[&str] = &[
    "--declination-deg",
    "30",
    "--hard-iron-gauss",
    "0,0,1.2",
    "--soft-iron",
    "1,0,1",
    "--compass-noise-gauss",
    "0",
    "--motor-disturbance-gauss-per-a",
    "0",
];

fn wait_ready(driver: &mut Hmc5883l<SimI2c>) -> reckon_compass_driver::hmc5883l::Reading {
    for _ in 0..200 {
        if let Some(reading) = driver.read_if_ready().expect("read") {
            return reading;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("no measurement within 400 ms");
}

#[test]
fn the_simulated_hmc5883l_behaves_as_the_datasheet_says() {
    let harness = Harness::new("compass_registers", Duration::from_secs(60));
    let (_sim, _lines, socket) = harness.start_sim_with_compass(KNOWN_FIELD);
    let mut bus = SimI2c::new(&socket);

    // Identification "H43" at 0x0A–0x0C; power-on defaults of CRA, CRB, mode.
    let mut id = [0u8; 3];
    bus.write_read(0x1E, &[0x0A], &mut id).unwrap();
    assert_eq!(&id, b"H43");
    let mut registers = [0u8; 3];
    bus.write_read(0x1E, &[0x00], &mut registers).unwrap();
    assert_eq!(registers, [0x10, 0x20, 0x01]);

    // Configuration written in one auto-incrementing write reads back; undefined bits and
    // read-only registers ignore writes.
    bus.write(0x1E, &[0x00, 0x78, 0x3F, 0x00]).unwrap();
    bus.write_read(0x1E, &[0x00], &mut registers).unwrap();
    assert_eq!(registers, [0x78, 0x20, 0x00], "CRB bits 4–0 must stay 0");
    bus.write(0x1E, &[0x0A, 0x00]).unwrap();
    bus.write_read(0x1E, &[0x0A], &mut id).unwrap();
    assert_eq!(&id, b"H43");

    // Reading the mode register set LOCK: the data registers hold still until all six have
    // been read once.
    let mut status = [0u8; 1];
    bus.write_read(0x1E, &[0x09], &mut status).unwrap();
    assert_eq!(
        status[0] & 0x02,
        0x02,
        "LOCK after reading the mode register"
    );
    let mut data = [0u8; 6];
    bus.write_read(0x1E, &[0x03], &mut data).unwrap();
    bus.write_read(0x1E, &[0x09], &mut status).unwrap();
    assert_eq!(status[0] & 0x02, 0, "LOCK clears once all six are read");

    // X, Z, Y, most significant byte first: facing east with declination 30°, the magnetic
    // heading is 60°, so X = 0.125 G (136 counts at 1090/G), Y = −0.2165 G (−236),
    // Z = 0.433 + 1.2 G (1780). Continuous at 75 Hz: the first data after 2/75 s.
    std::thread::sleep(Duration::from_millis(40));
    bus.write_read(0x1E, &[0x09], &mut status).unwrap();
    assert_eq!(status[0] & 0x01, 0x01, "RDY");
    let mut data = [0u8; 12];
    bus.write_read(0x1E, &[0x03], &mut data).unwrap();
    assert_eq!(
        data[..6],
        [0x00, 0x88, 0x06, 0xF4, 0xFF, 0x14],
        "X=136, Z=1780, Y=-236"
    );
    // Reading on past 0x08 wraps the pointer back to 0x03: the same six bytes again.
    assert_eq!(data[6..], data[..6], "pointer wrap 0x08 -> 0x03");

    // The driver: identifies, configures with read-back, decodes.
    let mut driver = Hmc5883l::new(bus);
    let config = Config {
        rate: DataRate::Hz75,
        ..Config::default()
    };
    driver.configure(&config).unwrap();
    let reading = wait_ready(&mut driver);
    assert_eq!(
        (reading.x_counts, reading.y_counts, reading.z_counts),
        (136, -236, 1780)
    );
    assert_eq!(reading.gain, Gain::DEFAULT);
    assert!(!reading.overflow);

    // Gain ±0.88 Ga (1370/G): Z = 1.633 G is beyond its range. The first measurement after
    // the change still has the old gain; from the second on Z overflows to −4096.
    driver.set_gain(Gain::from_code(0).unwrap()).unwrap();
    let lagged = wait_ready(&mut driver);
    assert_eq!(lagged.gain.lsb_per_gauss(), 1090, "one-sample gain lag");
    assert_eq!(
        (lagged.x_counts, lagged.y_counts, lagged.z_counts),
        (136, -236, 1780)
    );
    let overflowed = wait_ready(&mut driver);
    assert_eq!(overflowed.gain.lsb_per_gauss(), 1370);
    assert_eq!(overflowed.z_counts, -4096);
    assert!(overflowed.overflow);
    assert_eq!((overflowed.x_counts, overflowed.y_counts), (171, -297));
    assert_eq!(driver.overflow_count, 1);

    // The datasheet's self test (positive bias at gain 5) passes, and restores the config.
    let (x, y, z) = driver
        .self_test(&config, |ms| {
            std::thread::sleep(Duration::from_millis(u64::from(ms)))
        })
        .unwrap();
    assert!(
        (440..=465).contains(&x) && (440..=465).contains(&y),
        "{x} {y}"
    );
    assert!((410..=430).contains(&z), "{z}");
    let mut bus = driver.release();
    bus.write_read(0x1E, &[0x00], &mut registers).unwrap();
    assert_eq!(registers[0], config.cra());
}

/// Starts the compass driver with its log in a file; returns the pid and the log path.
fn start_driver(harness: &Harness, bus: &str, name: &str) -> (u32, PathBuf) {
    let log = harness.dir.join(format!("{name}.log"));
    let mut driver = harness.command("reckon-compass-driver");
    driver
        .args(["--bus", bus])
        .stderr(std::fs::File::create(&log).unwrap());
    (harness.spawn(driver), log)
}

fn log_contains(path: &Path, text: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|log| log.contains(text))
}

#[test]
fn a_missing_device_a_clone_a_wrong_id_and_bus_errors_are_clear_and_retried() {
    let harness = Harness::new("compass_errors", Duration::from_secs(90));
    let cases = [
        (
            "none",
            "no HMC5883L at I2C address 0x1E: nothing acknowledged",
        ),
        ("qmc5883l", "a QMC5883L clone answers at 0x0D"),
        (
            "wrong-id",
            "is not an HMC5883L: ID registers read [48, 34, 34]",
        ),
    ];
    for (device, message) in cases {
        let socket = harness.dir.join(format!("i2c-{device}"));
        let link = harness.dir.join(format!("create2-{device}"));
        let mut sim = harness.command("reckon-sim");
        sim.args([
            "--link",
            &link.display().to_string(),
            "--i2c-socket",
            &socket.display().to_string(),
            "--compass-device",
            device,
        ]);
        let (sim_pid, lines) = harness.spawn_with_stdout(sim);
        lines.next_line(Duration::from_secs(10)).expect("banner");
        lines
            .next_line(Duration::from_secs(10))
            .expect("I2C banner");
        let (pid, log) = start_driver(
            &harness,
            &format!("sim:{}", socket.display()),
            &format!("driver-{device}"),
        );
        assert!(
            wait_until(Duration::from_secs(10), || log_contains(&log, message)),
            "{device}: expected {message:?} in {:?}",
            std::fs::read_to_string(&log)
        );
        // Still alive a while later: it retries instead of exiting.
        std::thread::sleep(Duration::from_millis(1500));
        assert!(
            harness.wait_exit(pid, Duration::from_millis(10)).is_none(),
            "{device}: the driver exited"
        );
        let text = std::fs::read_to_string(&log).unwrap();
        let line = text.lines().find(|l| l.contains(message)).unwrap_or("");
        eprintln!("{device}: {line}");
        // Repeated errors are not logged again and again.
        assert!(text.matches(message).count() <= 2, "{text}");
        harness.signal(pid, nix::sys::signal::Signal::SIGTERM);
        harness.signal(sim_pid, nix::sys::signal::Signal::SIGTERM);
        harness.wait_exit(sim_pid, Duration::from_secs(5));
        harness.wait_exit(pid, Duration::from_secs(5));
    }

    // No simulator at all: the socket is missing.
    let (pid, log) = start_driver(&harness, "sim:/nonexistent/i2c-9", "driver-nosocket");
    assert!(wait_until(Duration::from_secs(10), || log_contains(
        &log,
        "cannot connect"
    )));
    assert!(log_contains(&log, "is reckon-sim running?"));
    assert!(harness.wait_exit(pid, Duration::from_millis(500)).is_none());
    harness.signal(pid, nix::sys::signal::Signal::SIGTERM);

    // Bus errors on a working device: flagged samples, a clear log line, then recovery.
    let (_sim, _lines, socket) = harness.start_sim_with_compass(&[]);
    let (pid, log) = start_driver(&harness, &format!("sim:{}", socket.display()), "driver-bus");
    let node = harness.node("test");
    let compass = TopicSubscriber::<Compass>::new(
        &node,
        registry::COMPASS_HEADING,
        SubscriberOptions {
            buffer_size: 64,
            history: 0,
        },
    )
    .unwrap();
    let mut samples = Vec::new();
    assert!(wait_until(Duration::from_secs(10), || {
        compass.drain(|s| samples.push(*s)).unwrap();
        !samples.is_empty()
    }));
    let (ok, stdout, stderr) = harness.reckon(&[
        "fault",
        "compass",
        "bus-error",
        "--for",
        "600",
        "--rate",
        "1",
    ]);
    assert!(ok, "{stdout}{stderr}");
    samples.clear();
    let mut recovered = false;
    let mut flagged = 0;
    wait_until(Duration::from_secs(10), || {
        compass
            .drain(|s| {
                if s.flags & compass_flags::BUS_ERROR != 0 {
                    flagged += 1;
                    assert_eq!(s.valid, 0);
                } else if flagged > 0 {
                    recovered = true;
                }
            })
            .unwrap();
        recovered
    });
    assert!(flagged > 0, "bus errors flagged in the samples");
    assert!(recovered, "samples resume after the fault");
    assert!(
        log_contains(&log, "I2C bus error (Bus)"),
        "{:?}",
        std::fs::read_to_string(&log)
    );
    assert!(harness.wait_exit(pid, Duration::from_millis(10)).is_none());
    eprintln!("bus errors: {flagged} samples flagged, then recovered");
}

/// Spins the robot in place for `seconds` and returns the RMS and the largest error of the
/// compass yaw against the simulator's true yaw [deg].
fn heading_error_while_spinning(harness: &Harness, seconds: f64) -> (f64, f64, usize) {
    let node = harness.node("spin");
    let buffer = SubscriberOptions {
        buffer_size: 256,
        history: 0,
    };
    let compass =
        TopicSubscriber::<Compass>::new(&node, registry::COMPASS_HEADING, buffer).unwrap();
    let truth = TopicSubscriber::<SimTruth>::new(&node, registry::SIM_TRUTH, buffer).unwrap();
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    let mut send = |mode, speed| {
        let setpoint = HeadingSetpoint {
            mode,
            speed_mm_s: speed,
            deadline_ns: monotonic_ns() + 400_000_000,
            ..HeadingSetpoint::default()
        };
        setpoints.publish(setpoint, monotonic_ns()).unwrap();
    };
    let mut headings: Vec<(u64, f64)> = Vec::new();
    let mut truths: Vec<(u64, f64)> = Vec::new();
    let start = monotonic_ns();
    let mut last_send = 0;
    while (monotonic_ns() - start) as f64 * 1e-9 < seconds {
        if monotonic_ns() - last_send > 100_000_000 {
            send(setpoint_mode::SPIN, 80.0);
            last_send = monotonic_ns();
        }
        compass
            .drain(|s| headings.push((s.header.acquired_ns, s.yaw_rad)))
            .unwrap();
        truth
            .drain(|s| truths.push((s.header.acquired_ns, s.yaw_rad)))
            .unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    send(setpoint_mode::STOP, 0.0);
    // Only while turning at full rate: skip the first second (spin-up).
    let from = start + 1_000_000_000;
    let mut squares = 0.0;
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for (at, yaw) in headings.iter().filter(|(at, _)| *at > from) {
        let Some(i) = truths.iter().position(|(t, _)| t >= at).filter(|i| *i > 0) else {
            continue;
        };
        let (t0, y0) = truths[i - 1];
        let (t1, y1) = truths[i];
        let fraction = (*at - t0) as f64 / (t1 - t0).max(1) as f64;
        let true_yaw = y0 + wrap_angle(y1 - y0) * fraction;
        let error = wrap_angle(yaw - true_yaw).to_degrees();
        squares += error * error;
        worst = worst.max(error.abs());
        count += 1;
    }
    assert!(count > 100, "{count} compass samples compared");
    ((squares / count as f64).sqrt(), worst, count)
}

#[test]
fn calibration_brings_the_heading_error_below_one_degree() {
    let harness = Harness::new("compass_calibration", Duration::from_secs(240));
    let (_daemon, config) = harness.start_shipped_stack(false);
    // A full turn at 80 mm/s per wheel (0.68 rad/s) takes 9.2 s.
    let (before_rms, before_worst, _) = heading_error_while_spinning(&harness, 10.5);

    let (ok, stdout, stderr) = harness.reckon(&[
        "calibrate",
        "compass",
        "--config",
        &config.display().to_string(),
        "--turns",
        "1.5",
        "--speed",
        "80",
        // Into the file itself (the override is the default: tests/tests/calibration.rs).
        "--write-to",
        "config",
    ]);
    assert!(ok, "calibrate failed: {stdout}{stderr}");
    eprintln!("{stdout}");
    let written = std::fs::read_to_string(&config).unwrap();
    assert!(written.contains("[compass.calibration]"), "{written}");
    // The rest of the file is as it was.
    assert!(written.contains("[services.compass-driver]"));
    assert!(written.contains("# The HMC5883L (read by reckon-compass-driver"));

    // The restarted driver publishes valid headings with the new calibration.
    let node = harness.node("check");
    let compass = TopicSubscriber::<Compass>::new(
        &node,
        registry::COMPASS_HEADING,
        SubscriberOptions::LATEST,
    )
    .unwrap();
    assert!(
        wait_until(Duration::from_secs(10), || compass
            .latest()
            .unwrap()
            .is_some_and(|s| s.valid == 1)),
        "valid compass samples after calibration"
    );
    let (after_rms, after_worst, count) = heading_error_while_spinning(&harness, 10.5);
    eprintln!(
        "heading error over a full turn: before calibration {before_rms:.1}° RMS (worst {before_worst:.1}°), after {after_rms:.2}° RMS (worst {after_worst:.2}°) over {count} samples"
    );
    assert!(
        before_rms > 10.0,
        "the distortion is visible: {before_rms}°"
    );
    assert!(after_rms < 1.0, "after calibration: {after_rms}° RMS");
}

#[test]
fn an_emi_burst_makes_samples_invalid_and_the_estimator_rejects_them() {
    let harness = Harness::new("compass_emi", Duration::from_secs(120));
    harness.start_shipped_stack(true);
    let node = harness.node("emi");
    let compass = TopicSubscriber::<Compass>::new(
        &node,
        registry::COMPASS_HEADING,
        SubscriberOptions {
            buffer_size: 256,
            history: 0,
        },
    )
    .unwrap();
    let fused =
        TopicSubscriber::<Pose>::new(&node, registry::FUSED_POSE, SubscriberOptions::LATEST)
            .unwrap();
    // The shipped calibration fits the simulator's mount: the estimator fuses the compass.
    let mut before = Pose::default();
    assert!(
        wait_until(Duration::from_secs(10), || {
            if let Some(pose) = fused.latest().unwrap() {
                before = pose;
            }
            before.compass_accepted > 20
        }),
        "compass fused before the burst: {before:?}"
    );
    compass.drain(|_| {}).unwrap();
    let (ok, stdout, stderr) = harness.reckon(&["fault", "compass", "emi", "--for", "1500"]);
    assert!(ok, "{stdout}{stderr}");
    let mut disturbed = 0u32;
    let mut valid_during = 0u32;
    let start = monotonic_ns();
    while monotonic_ns() - start < 1_300_000_000 {
        compass
            .drain(|s| {
                if s.flags & (compass_flags::FIELD_DISTURBED | compass_flags::OVERFLOW) != 0 {
                    disturbed += 1;
                    assert_eq!(s.valid, 0, "a disturbed sample is not valid");
                } else if s.valid == 1 {
                    valid_during += 1;
                }
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let during = fused.latest().unwrap().unwrap();
    eprintln!(
        "EMI burst: {disturbed} samples disturbed, {valid_during} passed the field check; estimator rejected {} (accepted {})",
        during.compass_rejected - before.compass_rejected,
        during.compass_accepted - before.compass_accepted
    );
    assert!(
        disturbed > 50,
        "{disturbed} disturbed samples in 1.3 s at 75 Hz"
    );
    // The pose read last may trail the compass samples counted by a few.
    assert!(
        during.compass_rejected - before.compass_rejected >= disturbed * 9 / 10,
        "every disturbed sample rejected: {before:?} → {during:?}"
    );
    // Mostly for the field; a burst sample that happens to have the right strength is gated.
    assert!(
        [
            rejection_reason::COMPASS_FIELD,
            rejection_reason::COMPASS_GATE
        ]
        .contains(&during.last_rejection_reason),
        "rejection reason {}",
        during.last_rejection_reason
    );
    // After the burst the compass is fused again, and the heading held.
    let mut after = during;
    assert!(
        wait_until(Duration::from_secs(5), || {
            if let Some(pose) = fused.latest().unwrap() {
                after = pose;
            }
            after.compass_accepted > during.compass_accepted + 20
        }),
        "compass fused again after the burst: {after:?}"
    );
    assert!(
        wrap_angle(after.yaw_rad - before.yaw_rad).abs() < 2f64.to_radians(),
        "heading held through the burst: {} → {}",
        before.yaw_rad,
        after.yaw_rad
    );
}
