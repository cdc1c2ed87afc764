//! reckond supervising the real services on the simulator: restarts after SIGKILL and SIGSTOP,
//! a crash loop that fails and escalates, the daemon's own death, and bad configurations.

use reckon_ipc_types::{FixedText, Heartbeat, WheelSpeedCommand, heartbeat_state, registry};
use reckon_kit::TopicSubscriber;
use reckon_kit::topic::SubscriberOptions;
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

fn stack_config(harness: &Harness, extra: &str) -> std::path::PathBuf {
    let text = format!(
        r#"log_dir = "{dir}/log"

[services.simulator]
command = "reckon-sim"
args = ["--link", "{{run_dir}}/create2"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
heartbeat_timeout_ms = 600
max_restarts = 20

[services.serial-driver]
command = "reckon-serial-driver"
args = ["--port", "{{run_dir}}/create2"]
depends_on = ["simulator"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
heartbeat_timeout_ms = 600
max_restarts = 20
{extra}
"#,
        dir = harness.dir.display()
    );
    harness.write_file("stack.toml", &text)
}

fn start_daemon(harness: &Harness, config: &std::path::Path) -> u32 {
    let mut daemon = harness.command("reckond");
    daemon.arg(config);
    harness.spawn(daemon)
}

fn wait_running(harness: &Harness, service: &str) -> serde_json::Value {
    let mut row = None;
    let ok = wait_until(Duration::from_secs(15), || {
        row = harness.service_status(service);
        row.as_ref().is_some_and(|r| r["state"] == "running")
    });
    assert!(ok, "{service} not running: {row:?}");
    row.unwrap()
}

/// Waits up to 15 s for `service` to run again under another pid than `pid`; whether it did,
/// and its last status row.
fn wait_replaced(harness: &Harness, service: &str, pid: u32) -> (bool, Option<serde_json::Value>) {
    let mut row = None;
    let replaced = wait_until(Duration::from_secs(15), || {
        row = harness.service_status(service);
        row.as_ref()
            .is_some_and(|r| r["state"] == "running" && r["pid"].as_u64() != Some(u64::from(pid)))
    });
    (replaced, row)
}

fn pid_alive(pid: u32) -> bool {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), None).is_ok()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.contains(") Z "))
}

/// The rest of the stack, for the tests that kill every service.
fn whole_stack(harness: &Harness) -> String {
    format!(
        r#"
[services.odometry]
command = "reckon-odometry"
args = ["--checkpoint", "{{run_dir}}/odometry.checkpoint", "--fresh-on-first-start"]
depends_on = ["serial-driver"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 20

[services.heading-controller]
command = "reckon-heading-controller"
depends_on = ["odometry"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 20

[services.compass-driver]
command = "reckon-compass-driver"
args = ["--bus", "sim:{{run_dir}}/i2c-1"]
depends_on = ["simulator"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 20

[services.logger]
command = "reckon-logger"
args = ["--dir", "{dir}/mcap"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 20
"#,
        dir = harness.dir.display()
    )
}

#[test]
fn restarts_each_sigkilled_service_and_reports_its_restart_latency() {
    let harness = Harness::new("daemon_sigkill", Duration::from_secs(150));
    let config = stack_config(&harness, &whole_stack(&harness));
    start_daemon(&harness, &config);
    for service in [
        "serial-driver",
        "odometry",
        "heading-controller",
        "compass-driver",
        "logger",
        "simulator",
    ] {
        wait_running(&harness, "serial-driver");
        let before = wait_running(&harness, service);
        let pid = before["pid"].as_u64().unwrap() as u32;
        harness.signal(pid, nix::sys::signal::Signal::SIGKILL);
        let mut row = None;
        let restarted = wait_until(Duration::from_secs(15), || {
            row = harness.service_status(service);
            row.as_ref().is_some_and(|r| {
                r["state"] == "running"
                    && r["pid"].as_u64() != Some(u64::from(pid))
                    && r["restarts"].as_u64() >= Some(1)
            })
        });
        assert!(restarted, "{service} was not restarted: {row:?}");
        let row = row.unwrap();
        assert_eq!(row["last_exit_signal"], 9, "{row}");
        let latency_us = row["last_restart_latency_us"].as_u64().unwrap();
        assert!(latency_us > 0, "restart latency recorded: {row}");
        eprintln!(
            "{service}: restarted, restart latency {:.1} ms",
            latency_us as f64 / 1000.0
        );
    }
}

/// Waits up to 15 s for `service` to run with a ready standby; its status row.
fn wait_standby(harness: &Harness, service: &str) -> serde_json::Value {
    let mut row = None;
    let ok = wait_until(Duration::from_secs(15), || {
        row = harness.service_status(service);
        row.as_ref()
            .is_some_and(|r| r["state"] == "running" && r["standby_pid"].as_u64() > Some(0))
    });
    assert!(ok, "{service} has no ready standby: {row:?}");
    row.unwrap()
}

fn pids(row: &serde_json::Value) -> (u32, u32) {
    let pid = |key: &str| row[key].as_u64().unwrap_or(0) as u32;
    (pid("pid"), pid("standby_pid"))
}

#[test]
fn a_warm_standby_takes_over_a_killed_service_resumes_its_state_and_is_replaced() {
    let harness = Harness::new("daemon_standby", Duration::from_secs(150));
    let rest = whole_stack(&harness)
        .replace(
            "depends_on = [\"serial-driver\"]",
            "depends_on = [\"serial-driver\"]\nstandby = true",
        )
        .replace(
            "depends_on = [\"odometry\"]",
            "depends_on = [\"odometry\"]\nstandby = true",
        );
    let config = stack_config(&harness, &format!("standby = true\n{rest}"));
    start_daemon(&harness, &config);
    let node = harness.node("standby-test");
    let sensors = TopicSubscriber::<reckon_ipc_types::Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::LATEST,
    )
    .unwrap();
    let fused = TopicSubscriber::<reckon_ipc_types::Pose>::new(
        &node,
        registry::FUSED_POSE,
        SubscriberOptions::LATEST,
    )
    .unwrap();

    // Only the daemon promotes: SIGUSR1 from anyone else (here the test) changes nothing.
    let (active, standby) = pids(&wait_standby(&harness, "serial-driver"));
    harness.signal(standby, nix::sys::signal::Signal::SIGUSR1);
    std::thread::sleep(Duration::from_millis(500));
    let row = wait_standby(&harness, "serial-driver");
    assert_eq!(pids(&row), (active, standby), "{row}");
    assert!(pid_alive(active) && pid_alive(standby));

    for service in ["serial-driver", "odometry", "heading-controller"] {
        let (pid, standby) = pids(&wait_standby(&harness, service));
        assert!(pid_alive(standby), "{service}: its standby {standby} runs");
        let mut last_pose = None;
        assert!(wait_until(Duration::from_secs(10), || {
            last_pose = fused.latest().unwrap().or(last_pose);
            last_pose.is_some()
        }));
        let sequence_before = last_pose.unwrap().header.sequence;
        let killed_at = reckon_kit::monotonic_ns();
        harness.signal(pid, nix::sys::signal::Signal::SIGKILL);
        let (replaced, row) = wait_replaced(&harness, service, pid);
        assert!(replaced, "{service}: not replaced: {row:?}");
        let row = row.unwrap();
        assert_eq!(
            pids(&row).0,
            standby,
            "{service}: the standby took over: {row}"
        );
        let latency_us = row["last_restart_latency_us"].as_u64().unwrap();
        eprintln!(
            "{service}: standby promoted, restart latency {:.2} ms",
            latency_us as f64 / 1000.0
        );
        // The robot is read again (the promoted driver opened the port) and the pose goes on
        // from the checkpoint: its sequence continues, it does not start again at 1.
        let mut frame = None;
        assert!(
            wait_until(Duration::from_secs(10), || {
                frame = sensors.latest().unwrap().or(frame);
                frame.is_some_and(|f| {
                    f.header.acquired_ns > killed_at
                        && f.link_state == reckon_ipc_types::link_state::UP
                })
            }),
            "{service}: no sensor frame after the takeover: {frame:?}"
        );
        let mut pose = None;
        assert!(wait_until(Duration::from_secs(10), || {
            pose = fused.latest().unwrap().or(pose);
            pose.is_some_and(|p| p.header.acquired_ns > killed_at)
        }));
        assert!(
            pose.unwrap().header.sequence > sequence_before,
            "{service}: the pose sequence went from {sequence_before} to {:?}",
            pose.map(|p| p.header.sequence)
        );
        // A new standby, another process.
        let (now_pid, new_standby) = pids(&wait_standby(&harness, service));
        assert_eq!(now_pid, standby);
        assert!(new_standby != pid && new_standby != standby);
    }

    // A standby that dies is replaced; the service it stands by is not disturbed.
    let (pid, standby) = pids(&wait_standby(&harness, "odometry"));
    harness.signal(standby, nix::sys::signal::Signal::SIGKILL);
    let mut row = None;
    assert!(
        wait_until(Duration::from_secs(15), || {
            row = harness.service_status("odometry");
            row.as_ref().is_some_and(|r| {
                let (now, next) = pids(r);
                next > 0 && next != standby && now == pid
            })
        }),
        "no new standby, or the service was disturbed: {row:?}"
    );
    assert_eq!(row.unwrap()["restarts"], 1);

    // A held standby goes on SIGTERM (its default action: no handler is installed before the
    // promotion), at once, not at the daemon's SIGKILL.
    for service in ["serial-driver", "odometry", "heading-controller"] {
        let (_, standby) = pids(&wait_standby(&harness, service));
        harness.signal(standby, nix::sys::signal::Signal::SIGTERM);
        assert!(
            wait_until(Duration::from_secs(3), || !pid_alive(standby)),
            "{service}: the standby {standby} outlived a SIGTERM by 3 s"
        );
    }

    // Stopping the service stops its standby too.
    let (_, standby) = pids(&wait_standby(&harness, "heading-controller"));
    let (ok, out, err) = harness.reckon(&["stop", "heading-controller"]);
    assert!(ok, "{out}{err}");
    assert!(
        wait_until(Duration::from_secs(10), || !pid_alive(standby)),
        "the standby {standby} outlived its stopped service"
    );
}

#[test]
fn a_sigstopped_service_is_detected_by_its_heartbeat_and_restarted() {
    let harness = Harness::new("daemon_sigstop", Duration::from_secs(120));
    let config = stack_config(&harness, "");
    start_daemon(&harness, &config);
    let before = wait_running(&harness, "serial-driver");
    let pid = before["pid"].as_u64().unwrap() as u32;
    harness.signal(pid, nix::sys::signal::Signal::SIGSTOP);
    let (restarted, row) = wait_replaced(&harness, "serial-driver", pid);
    assert!(restarted, "not restarted: {row:?}");
    assert!(!pid_alive(pid), "the hung process was killed");
}

#[test]
fn forged_heartbeats_with_a_hung_services_pid_do_not_keep_it_alive() {
    let harness = Harness::new("daemon_forged_beats", Duration::from_secs(120));
    let config = stack_config(&harness, "");
    start_daemon(&harness, &config);
    let before = wait_running(&harness, "serial-driver");
    let pid = before["pid"].as_u64().unwrap() as u32;
    // Another process beats for the service with its pid (and guesses of the generation) while
    // the service itself hangs.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let forger = {
        let stop = std::sync::Arc::clone(&stop);
        let prefix = harness.prefix.clone();
        std::thread::spawn(move || {
            let node =
                reckon_kit::IpcNode::new(&reckon_kit::Prefix::new(&prefix).unwrap(), "forger")
                    .unwrap();
            let mut beats =
                reckon_kit::TopicPublisher::<Heartbeat>::new(&node, registry::HEARTBEAT).unwrap();
            let mut guess = 0u32;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                for generation in [0, guess, u32::MAX] {
                    let _ = beats.publish(
                        Heartbeat {
                            pid,
                            generation,
                            state: heartbeat_state::RUNNING,
                            service: FixedText::new("serial-driver"),
                            ..Heartbeat::default()
                        },
                        reckon_kit::monotonic_ns(),
                    );
                }
                guess = guess.wrapping_add(1);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    harness.signal(pid, nix::sys::signal::Signal::SIGSTOP);
    let (restarted, row) = wait_replaced(&harness, "serial-driver", pid);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = forger.join();
    assert!(
        restarted,
        "the forged beats kept the hung service alive: {row:?}"
    );
    assert!(!pid_alive(pid), "the hung process was killed");
}

#[test]
fn a_crash_loop_backs_off_then_fails_and_the_safe_stop_escalation_runs() {
    let harness = Harness::new("daemon_crashloop", Duration::from_secs(120));
    let text = format!(
        r#"log_dir = "{dir}/log"

[services.heading-controller]
command = "/bin/sh"
args = ["-c", "exit 3"]
backoff_initial_ms = 50
backoff_max_ms = 400
backoff_jitter = 0.0
max_restarts = 4
period_s = 30
"#,
        dir = harness.dir.display()
    );
    let config = harness.write_file("crash.toml", &text);
    let node = harness.node("test");
    let wheels = TopicSubscriber::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions::everything(registry::WHEEL_SPEEDS),
    )
    .unwrap();
    let events = TopicSubscriber::<reckon_ipc_types::DaemonEvent>::new(
        &node,
        registry::DAEMON_EVENTS,
        SubscriberOptions::everything(registry::DAEMON_EVENTS),
    )
    .unwrap();
    start_daemon(&harness, &config);
    let mut row = None;
    let failed = wait_until(Duration::from_secs(20), || {
        row = harness.service_status("heading-controller");
        row.as_ref().is_some_and(|r| r["state"] == "failed")
    });
    assert!(failed, "never failed: {row:?}");
    let row = row.unwrap();
    assert_eq!(row["restarts"], 4, "{row}");
    assert_eq!(row["last_exit_code"], 3, "{row}");
    // Backoff grew: 50, 100, 200, 400 ms.
    let mut delays_ms = Vec::new();
    let mut escalated = false;
    events
        .drain(|event| {
            if event.kind == reckon_ipc_types::event_kind::RESTARTING {
                delays_ms.push(event.value);
            }
            escalated |= event.kind == reckon_ipc_types::event_kind::ESCALATED;
        })
        .unwrap();
    assert_eq!(delays_ms, [50, 100, 200, 400]);
    assert!(escalated, "the escalation event was published");
    // Safe stop: zero wheel commands keep coming.
    std::thread::sleep(Duration::from_millis(300));
    let mut zero_commands = 0;
    wheels
        .drain(|command| {
            assert_eq!((command.left_mm_s, command.right_mm_s), (0, 0));
            zero_commands += 1;
        })
        .unwrap();
    assert!(
        zero_commands >= 3,
        "safe stop publishes zero speed: {zero_commands}"
    );
}

#[test]
fn after_the_daemon_is_sigkilled_no_service_survives_and_a_new_daemon_starts_cleanly() {
    let harness = Harness::new("daemon_kill9", Duration::from_secs(120));
    let config = stack_config(&harness, "");
    let daemon = start_daemon(&harness, &config);
    let simulator = wait_running(&harness, "simulator")["pid"].as_u64().unwrap() as u32;
    let driver = wait_running(&harness, "serial-driver")["pid"]
        .as_u64()
        .unwrap() as u32;
    harness.signal(daemon, nix::sys::signal::Signal::SIGKILL);
    assert!(harness.wait_exit(daemon, Duration::from_secs(5)).is_some());
    let gone = wait_until(Duration::from_secs(5), || {
        !pid_alive(simulator) && !pid_alive(driver)
    });
    assert!(gone, "services outlived the daemon");
    // A new daemon on the same prefix takes the lock and runs the stack again.
    start_daemon(&harness, &config);
    let new_driver = wait_running(&harness, "serial-driver");
    assert_ne!(new_driver["pid"].as_u64(), Some(u64::from(driver)));
    // And a second daemon on the same prefix is refused, naming the holder.
    let mut second = harness.command("reckond");
    second.arg(&config);
    let output = harness.run(second);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("another reckond (pid"), "{stderr}");
}

#[test]
fn bad_configurations_are_refused_with_file_line_and_key_and_nothing_starts() {
    let harness = Harness::new("daemon_badconfig", Duration::from_secs(60));
    let cases = [
        (
            "unknown.toml",
            "[services.a]\ncommand = \"reckon-sim\"\nrestart_policy = \"always\"\n",
            "unknown.toml:3",
            "services.a.restart_policy",
        ),
        (
            "value.toml",
            "[services.a]\ncommand = \"reckon-sim\"\nrestart = \"sometimes\"\n",
            "value.toml:3",
            "services.a.restart",
        ),
        (
            "cycle.toml",
            "[services.a]\ncommand = \"x\"\ndepends_on = [\"b\"]\n\n[services.b]\ncommand = \"y\"\ndepends_on = [\"a\"]\n",
            "cycle.toml:3",
            "dependency cycle",
        ),
        (
            "syntax.toml",
            "[services.a\ncommand = \"x\"\n",
            "syntax.toml:1",
            "",
        ),
    ];
    for (name, text, location, key) in cases {
        let path = harness.write_file(name, text);
        let mut daemon = harness.command("reckond");
        daemon.arg(&path);
        let output = harness.run(daemon);
        assert_eq!(output.status.code(), Some(2), "{name}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(location), "{name}: {stderr}");
        assert!(stderr.contains(key), "{name}: {stderr}");
        assert!(stderr.contains("nothing was started"), "{name}: {stderr}");
    }
    assert!(harness.status().is_none(), "no daemon runs");
}

#[test]
fn check_refuses_a_bad_service_table_naming_file_line_and_key() {
    let harness = Harness::new("daemon_badtables", Duration::from_secs(60));
    let shipped = std::fs::read_to_string(harness.shipped_config(true)).expect("shipped config");
    // The shipped file passes; each broken table is refused by `--check` and at start.
    let path = harness.write_file("good.toml", &shipped);
    let output = harness.run({
        let mut daemon = harness.command("reckond");
        daemon.arg(&path).arg("--check");
        daemon
    });
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let cases = [
        (
            "[pid]
max_yaw_rate_rad_s = -1
",
            "pid.max_yaw_rate_rad_s",
        ),
        (
            "[pid]
kp = nan
",
            "pid.kp",
        ),
        (
            "[serial]
dead_man_ms = 0
",
            "serial.dead_man_ms",
        ),
        (
            "[serial]
baud = 9600
",
            "baud",
        ),
        (
            "[bridge]
command_validity_ms = 1000
out = [{ topic = \"nope\" }]
",
            "bridge.out",
        ),
        (
            "[foxglove_x]
",
            "foxglove_x",
        ),
    ];
    for (table, key) in cases {
        // Appended after the shipped tables (a table may appear once: the shipped [bridge] is
        // replaced, not doubled).
        let mut text = shipped.clone();
        if table.starts_with("[bridge]") {
            let start = text.find("[bridge]").expect("a [bridge] table");
            let end = text[start..]
                .find("\n# The Foxglove")
                .map_or(text.len(), |e| start + e);
            text.replace_range(start..end, "");
        }
        // After a blank line: the table header, then the key.
        let line = text.lines().count() + 3;
        text.push('\n');
        text.push_str(table);
        let path = harness.write_file("bad.toml", &text);
        for extra in [&["--check"][..], &[][..]] {
            let mut daemon = harness.command("reckond");
            daemon.arg(&path).args(extra);
            let output = harness.run(daemon);
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert_eq!(output.status.code(), Some(2), "{table} {extra:?}: {stderr}");
            assert!(stderr.contains(key), "{table}: {stderr}");
            assert!(stderr.contains("bad.toml:"), "{table}: {stderr}");
            if !key.starts_with("foxglove_x")
                && !key.starts_with("baud")
                && !key.starts_with("bridge")
            {
                assert!(
                    stderr.contains(&format!("bad.toml:{line}")),
                    "{table} (line {line}): {stderr}"
                );
            }
        }
    }
    // The compass table too (its own crate).
    let text = shipped.replace("averaging = 8", "averaging = 3");
    let path = harness.write_file("bad.toml", &text);
    let output = harness.run({
        let mut daemon = harness.command("reckond");
        daemon.arg(&path).arg("--check");
        daemon
    });
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("compass.averaging"), "{stderr}");
    assert!(harness.status().is_none(), "nothing started");
}

/// The supervisor itself frozen for 3 s (SIGSTOP, as a debugger or an overloaded machine would
/// do): on resume it blames nobody for the heartbeats it could not read, kills nothing, keeps
/// running (the interrupted wait is no termination) and logs the stall.
#[test]
fn a_frozen_supervisor_blames_no_service_and_keeps_supervising() {
    let harness = Harness::new("daemon_stall", Duration::from_secs(90));
    let config = stack_config(&harness, "");
    let daemon = start_daemon(&harness, &config);
    let before = wait_running(&harness, "serial-driver");
    wait_running(&harness, "simulator");
    harness.signal(daemon, nix::sys::signal::Signal::SIGSTOP);
    std::thread::sleep(Duration::from_secs(3));
    harness.signal(daemon, nix::sys::signal::Signal::SIGCONT);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        harness
            .wait_exit(daemon, Duration::from_millis(10))
            .is_none(),
        "the daemon ended after SIGCONT"
    );
    for service in ["simulator", "serial-driver"] {
        let row = wait_running(&harness, service);
        assert_eq!(
            row["restarts"], 0,
            "{service} was blamed for the stall: {row}"
        );
    }
    assert_eq!(
        harness.service_status("serial-driver").unwrap()["pid"],
        before["pid"]
    );
    let log = std::fs::read_to_string(
        harness
            .dir
            .join(format!("log/reckond-{}.log", harness.prefix)),
    )
    .unwrap_or_default();
    assert!(log.contains("supervisor itself stalled for"), "{log}");
    assert!(!log.contains("killing it"), "{log}");
}
