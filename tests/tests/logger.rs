//! The MCAP logger checked with an independent reader (PyPI `mcap` + `mcap-ros2-support`):
//! every message decodes as published, and SIGKILLs leave no sequence gap in the union of files.

use reckon_ipc_types::{HeadingSetpoint, registry};
use reckon_kit::{TopicPublisher, monotonic_ns};
use reckon_tests::{Harness, python, python_script, wait_until};
use std::time::Duration;

fn check_files(harness: &Harness, dir: &std::path::Path) -> serde_json::Value {
    let files: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path().display().to_string())
        .collect();
    assert!(
        files.iter().all(|f| f.ends_with(".mcap")),
        "only finished files remain: {files:?}"
    );
    assert!(!files.is_empty());
    let mut check = python();
    check.arg(python_script("mcap_check.py")).args(&files);
    let output = harness.run(check);
    assert!(
        output.status.success(),
        "the independent reader failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("JSON from mcap_check.py")
}

/// SIGTERMs the logger and checks that it ends cleanly (its file finished).
fn stop_cleanly(harness: &Harness, logger: u32) {
    harness.signal(logger, nix::sys::signal::Signal::SIGTERM);
    assert!(
        harness
            .wait_exit(logger, Duration::from_secs(10))
            .is_some_and(|s| s.success()),
        "the logger ends cleanly on SIGTERM"
    );
}

/// Waits until the logger subscribes to the setpoints.
fn wait_for_the_logger(node: &reckon_kit::IpcNode) {
    let subscribed = wait_until(Duration::from_secs(10), || {
        use iceoryx2::service::port_factory::PortFactory;
        reckon_kit::topic::pubsub_service::<HeadingSetpoint>(
            node,
            registry::SETPOINT,
            reckon_kit::topic::Access::OpenOnly,
        )
        .is_ok_and(|s| s.dynamic_config().number_of_subscribers() > 0)
    });
    assert!(subscribed, "the logger never subscribed");
}

#[test]
fn an_independent_reader_decodes_every_message_as_it_was_published() {
    let harness = Harness::new("logger_decode", Duration::from_secs(120));
    let dir = harness.dir.join("mcap");
    let (_sim, _lines, _link) = harness.start_sim(&[]);
    let mut logger = harness.command("reckon-logger");
    logger.args(["--dir", &dir.display().to_string()]);
    let logger = harness.spawn(logger);
    let node = harness.node("test");
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    // Wait until the logger subscribes, then publish known samples.
    wait_for_the_logger(&node);
    let mut published = Vec::new();
    for i in 0..50u64 {
        let sample = HeadingSetpoint {
            yaw_rad: 0.01 * i as f64,
            speed_mm_s: 100.0 + i as f64,
            deadline_ns: 1_000 + i,
            mode: (i % 3) as u8,
            ..HeadingSetpoint::default()
        };
        let header = setpoints.publish(sample, monotonic_ns()).unwrap();
        published.push((header.sequence, sample));
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    stop_cleanly(&harness, logger);
    let report = check_files(&harness, &dir);
    let decoded = report["setpoints"].as_array().unwrap();
    assert_eq!(decoded.len(), published.len(), "{report}");
    for (row, (sequence, sample)) in decoded.iter().zip(&published) {
        assert_eq!(row["sequence"], *sequence);
        assert_eq!(row["yaw_rad"].as_f64().unwrap(), sample.yaw_rad);
        assert_eq!(row["speed_mm_s"].as_f64().unwrap(), sample.speed_mm_s);
        assert_eq!(row["deadline_ns"], sample.deadline_ns);
        assert_eq!(row["mode"], sample.mode);
    }
    assert!(
        report["counts"]["/sim/truth"].as_u64().unwrap() > 20,
        "{report}"
    );
    assert_eq!(report["counts"], report["decoded"], "every message decoded");
}

/// A logger that falls behind (stopped here with SIGSTOP while setpoints flood its queue)
/// loses the oldest samples; it records the loss as a structured `reckon.DataLoss` record,
/// which `reckon log check` and the independent reader both read back as data.
#[test]
fn a_loss_the_logger_could_not_avoid_is_recorded_as_data_and_checked() {
    use nix::sys::signal::Signal;
    let harness = Harness::new("logger_loss", Duration::from_secs(120));
    let dir = harness.dir.join("mcap");
    let mut logger = harness.command("reckon-logger");
    logger.args(["--dir", &dir.display().to_string()]);
    let logger = harness.spawn(logger);
    let node = harness.node("test");
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    wait_for_the_logger(&node);
    let mut publish = |count: u64| {
        for _ in 0..count {
            setpoints
                .publish(HeadingSetpoint::default(), monotonic_ns())
                .unwrap();
        }
    };
    publish(5);
    std::thread::sleep(Duration::from_millis(500));
    harness.signal(logger, Signal::SIGSTOP);
    // Far more than the logger's queue holds: the oldest of these are lost.
    let flood = 4 * reckon_kit::topic::max_buffer_size(registry::SETPOINT) as u64;
    publish(flood);
    harness.signal(logger, Signal::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    publish(5);
    std::thread::sleep(Duration::from_millis(500));
    stop_cleanly(&harness, logger);

    let report = check_files(&harness, &dir);
    let losses = report["losses"].as_array().unwrap();
    assert_eq!(losses.len(), 1, "one loss record: {report}");
    let loss = &losses[0];
    assert_eq!(loss["topic"], "control/setpoint");
    let gaps = report["gaps"]["/control/setpoint"].as_array().unwrap();
    assert_eq!(gaps.len(), 1, "{report}");
    // The reader's own gap (last seen, next seen) is the record's range.
    assert_eq!(loss["first_missing"], gaps[0][0].as_u64().unwrap() + 1);
    assert_eq!(loss["last_missing"], gaps[0][1].as_u64().unwrap() - 1);
    let lost = loss["count"].as_u64().unwrap();
    assert!(lost >= flood / 2 && lost < flood, "lost {lost} of {flood}");
    assert_eq!(
        report["counts"]["/control/setpoint"],
        5 + 5 + flood - lost,
        "every setpoint is either recorded or in the loss record"
    );

    let files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path().display().to_string())
        .collect();
    let mut args = vec!["log", "check", "--json"];
    args.extend(files.iter().map(String::as_str));
    let (ok, stdout, stderr) = harness.reckon(&args);
    assert!(ok, "every missing sample is recorded: {stdout} {stderr}");
    let check: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(check["gaps"].as_array().unwrap().len(), 1, "{check}");
    assert_eq!(check["gaps"][0]["recorded"], true);
    assert_eq!(check["gaps"][0]["first_missing"], loss["first_missing"]);
    assert_eq!(check["gaps"][0]["last_missing"], loss["last_missing"]);
}

#[test]
fn three_sigkills_of_the_logger_in_a_30_s_run_leave_no_sequence_gap() {
    let harness = Harness::new("logger_sigkill", Duration::from_secs(180));
    let dir = harness.dir.join("mcap");
    let config = format!(
        r#"log_dir = "{log}"

[services.simulator]
command = "reckon-sim"
args = ["--link", "{{run_dir}}/create2"]

[services.serial-driver]
command = "reckon-serial-driver"
args = ["--port", "{{run_dir}}/create2"]
depends_on = ["simulator"]

[services.odometry]
command = "reckon-odometry"
args = ["--fresh", "--checkpoint", "{{run_dir}}/odometry.checkpoint"]
depends_on = ["serial-driver"]

[services.logger]
command = "reckon-logger"
args = ["--dir", "{dir}"]
backoff_initial_ms = 20
backoff_jitter = 0.0
stop_timeout_ms = 5000
"#,
        log = harness.dir.join("log").display(),
        dir = dir.display()
    );
    let config = harness.write_file("stack.toml", &config);
    let mut daemon = harness.command("reckond");
    daemon.arg(&config);
    let daemon = harness.spawn(daemon);
    let logger_pid = || {
        harness
            .service_status("logger")
            .filter(|r| r["state"] == "running")
            .and_then(|r| r["pid"].as_u64())
    };
    assert!(wait_until(Duration::from_secs(20), || logger_pid()
        .is_some()
        && harness
            .service_status("odometry")
            .is_some_and(|r| r["state"] == "running")));
    let start = std::time::Instant::now();
    for kill in 1..=3u64 {
        while start.elapsed() < Duration::from_secs(7 * kill) {
            std::thread::sleep(Duration::from_millis(100));
        }
        let pid = logger_pid().expect("logger running");
        harness.signal(pid as u32, nix::sys::signal::Signal::SIGKILL);
        assert!(
            wait_until(Duration::from_secs(10), || logger_pid()
                .is_some_and(|p| p != pid)),
            "logger restarted after kill {kill}"
        );
    }
    while start.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(100));
    }
    harness.signal(daemon, nix::sys::signal::Signal::SIGTERM);
    assert!(
        harness.wait_exit(daemon, Duration::from_secs(30)).is_some(),
        "the daemon stops"
    );
    let report = check_files(&harness, &dir);
    assert!(
        report["files"].as_array().unwrap().len() >= 4,
        "{}",
        report["files"]
    );
    assert_eq!(
        report["gaps"],
        serde_json::json!({}),
        "sequence gaps: {}",
        report["gaps"]
    );
    let sensors = report["counts"]["/create2/sensors"].as_u64().unwrap();
    // 30 s at 66.7 Hz; the stack started a little before the clock did.
    assert!(sensors > 1800, "sensor frames recorded: {sensors}");
    assert!(report["poses_in_frame"].as_u64().unwrap() > 1800);
}
