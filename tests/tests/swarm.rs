//! Several robots and a ground station over Zenoh on loopback: `reckon up --robots 3` (three
//! simulated stacks, each with its bridge) and `reckon swarm --json` as the ground station.
//! The station sees the three poses update; a setpoint sent to one robot turns only that
//! one; killing a robot's bridge or its whole stack shows it lost within 2 s and recovered
//! when it returns. A second test freezes the ground station (a dead network: the robot must
//! not notice) and then a robot's bridge (silence, not a closed session).
//!
//! Everything goes over mutual TLS with the development fleet `reckon up --robots` makes in
//! the stack's runtime directory: in the first test the tools find it, and the robots'
//! endpoints, by themselves (no flags: the default path).

use reckon_tests::{Harness, free_port};
use serde_json::Value;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Loss must show within this.
const LOST_WITHIN_NS: u64 = 2_000_000_000;

/// Zenoh on loopback only, over TLS: listen on 127.0.0.1, reach the station at `port`, with
/// endpoint settings (`#so_sndbuf=…`) on that connection.
fn loopback_with(command: &mut Command, port: u16, settings: &str) {
    command
        .env(
            "RECKON_ZENOH_CONNECT",
            format!("tls/127.0.0.1:{port}{settings}"),
        )
        .env("RECKON_ZENOH_LISTEN", "tls/127.0.0.1:0");
}

/// Waits until `reckon up --robots` has made its development fleet (the station's key).
fn wait_for_dev_fleet(harness: &Harness) {
    let key = harness.run_dir().join("fleet/members/ground/key.pem");
    let end = Instant::now() + Duration::from_secs(20);
    while !key.exists() {
        assert!(
            Instant::now() < end,
            "no development fleet: {}",
            key.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The ground station: `reckon swarm --json`, read line by line.
struct Station {
    lines: reckon_tests::Lines,
    pid: u32,
    events: Vec<Value>,
    snapshot: Value,
}

impl Station {
    /// The station of the development fleet, with no Zenoh flags: it finds the fleet and the
    /// robots' endpoints by itself.
    fn start(harness: &Harness) -> Self {
        Self::spawn(harness, &[])
    }

    /// A station listening on `port` (the robots connect to it).
    fn start_with(harness: &Harness, port: u16, settings: &str) -> Self {
        Self::spawn(
            harness,
            &["--listen", &format!("tls/127.0.0.1:{port}{settings}")],
        )
    }

    fn spawn(harness: &Harness, zenoh: &[&str]) -> Self {
        let mut command = harness.command("reckon");
        command
            .args(["swarm", "--json", "--refresh-ms", "100"])
            .args(zenoh);
        let (pid, lines) = harness.spawn_with_stdout(command);
        Self {
            lines,
            pid,
            events: Vec::new(),
            snapshot: Value::Null,
        }
    }

    /// Reads lines until `condition` holds on the station's state, or `timeout`.
    fn wait(&mut self, timeout: Duration, mut condition: impl FnMut(&Self) -> bool) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if condition(self) {
                return true;
            }
            if let Some(line) = self.lines.next_line(Duration::from_millis(200)) {
                let value: Value = serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("not JSON from reckon swarm: {line}: {e}"));
                if value.get("event").is_some() {
                    self.events.push(value);
                } else {
                    self.snapshot = value;
                }
            }
        }
        condition(self)
    }

    fn robot(&self, id: &str) -> Option<&Value> {
        self.snapshot["robots"]
            .as_array()?
            .iter()
            .find(|r| r["robot"] == id)
    }

    fn field(&self, id: &str, field: &str) -> Option<f64> {
        self.robot(id)?[field].as_f64()
    }

    /// The first `kind` event of `robot` at or after `since_ns`.
    fn event(&self, robot: &str, kind: &str, since_ns: u64) -> Option<&Value> {
        self.events.iter().find(|e| {
            e["robot"] == robot && e["event"] == kind && e["at_ns"].as_u64() >= Some(since_ns)
        })
    }
}

fn robot_status(harness: &Harness, robot_prefix: &str) -> Option<Value> {
    let mut command = harness.command("reckon");
    command
        .env("RECKON_PREFIX", robot_prefix)
        .args(["status", "--json"]);
    let output = harness.run(command);
    serde_json::from_str(String::from_utf8_lossy(&output.stdout).trim()).ok()
}

fn service_pid(status: &Value, service: &str) -> Option<u32> {
    status["services"]
        .as_array()?
        .iter()
        .find(|s| s["name"] == service && s["state"] == "running")
        .and_then(|s| s["pid"].as_u64())
        .map(|pid| pid as u32)
}

/// Waits for a lost event of `robot` after `killed_ns`, checks it came within 2 s, then waits
/// for the robot to be recovered. Returns (lost after, recovered after) [s].
fn lost_then_recovered(
    station: &mut Station,
    robot: &str,
    killed_ns: u64,
    recover_within: Duration,
) -> (f64, f64) {
    let seen = station.wait(Duration::from_secs(5), |s| {
        s.event(robot, "lost", killed_ns).is_some()
    });
    assert!(seen, "{robot} not shown lost; events: {:?}", station.events);
    let lost_ns = station.event(robot, "lost", killed_ns).unwrap()["at_ns"]
        .as_u64()
        .unwrap();
    assert!(
        lost_ns - killed_ns <= LOST_WITHIN_NS,
        "{robot} shown lost {:.2} s after the kill",
        (lost_ns - killed_ns) as f64 / 1e9
    );
    let back = station.wait(recover_within, |s| {
        s.event(robot, "recovered", lost_ns).is_some()
    });
    assert!(back, "{robot} not recovered; events: {:?}", station.events);
    let recovered_ns = station.event(robot, "recovered", lost_ns).unwrap()["at_ns"]
        .as_u64()
        .unwrap();
    (
        (lost_ns - killed_ns) as f64 / 1e9,
        (recovered_ns - killed_ns) as f64 / 1e9,
    )
}

#[test]
fn three_robots_and_a_ground_station_commands_losses_and_returns() {
    let harness = Harness::new("swarm", Duration::from_secs(180));
    let mut up = harness.command("reckon");
    up.args(["up", "--robots", "3"]);
    let log = std::fs::File::create(harness.dir.join("up.log")).unwrap();
    up.stdout(Stdio::from(log.try_clone().unwrap()))
        .stderr(Stdio::from(log));
    let launcher = harness.spawn(up);
    wait_for_dev_fleet(&harness);
    let mut station = Station::start(&harness);
    let robots = ["sim1", "sim2", "sim3"];
    let prefix_of = |robot: &str| format!("{}{robot}_", harness.prefix);

    // All three seen, then each pose updates.
    assert!(
        station.wait(Duration::from_secs(60), |s| robots
            .iter()
            .all(|r| s.field(r, "pose_sequence").is_some())),
        "not all robots seen: {}; up.log:\n{}",
        station.snapshot,
        std::fs::read_to_string(harness.dir.join("up.log")).unwrap_or_default()
    );
    let first: Vec<f64> = robots
        .iter()
        .map(|r| station.field(r, "pose_sequence").unwrap())
        .collect();
    assert!(
        station.wait(Duration::from_secs(10), |s| robots.iter().zip(&first).all(
            |(r, f)| s.field(r, "pose_sequence").unwrap_or(0.0) > *f + 5.0
                && s.field(r, "battery_pct").is_some()
                && s.field(r, "services_up") >= Some(7.0)
        )),
        "poses do not update: {}",
        station.snapshot
    );
    for robot in robots {
        let row = station.robot(robot).unwrap();
        assert_eq!(row["state"], "ok", "{row}");
        assert!(row["battery_pct"].as_f64().is_some(), "{row}");
        assert!(row["services_up"].as_u64() >= Some(7), "{row}");
    }
    let yaw_before: Vec<f64> = robots
        .iter()
        .map(|r| station.field(r, "yaw_deg").unwrap())
        .collect();

    // The remote tools: status, list, hz.
    let remote = |args: &[&str]| {
        let mut command = harness.command("reckon");
        command.args(args);
        let output = harness.run(command);
        let stdout = String::from_utf8_lossy(&output.stdout).to_string();
        let stderr = String::from_utf8_lossy(&output.stderr).to_string();
        assert!(output.status.success(), "reckon {args:?}: {stdout}{stderr}");
        stdout
    };
    let status: Value =
        serde_json::from_str(remote(&["status", "--remote", "sim2", "--json"]).trim()).unwrap();
    assert_eq!(status["robot"], "sim2");
    assert!(service_pid(&status, "bridge").is_some(), "{status}");
    let echoed = remote(&[
        "echo",
        "odometry/fused",
        "--remote",
        "sim3",
        "-n",
        "2",
        "--json",
    ]);
    let poses: Vec<Value> = echoed
        .lines()
        .map(|line| serde_json::from_str(line).unwrap())
        .collect();
    assert_eq!(poses.len(), 2, "{echoed}");
    assert!(
        poses
            .iter()
            .all(|p| p["robot"] == "sim3" && p["header"]["sequence"].as_u64() > Some(0)),
        "{echoed}"
    );
    let (ok, _, refused) = harness.reckon(&["pub", "sim/faults", "{}", "--remote", "sim1"]);
    assert!(
        !ok && refused.contains("cannot be sent to a robot over the network"),
        "{refused}"
    );
    let rate: Value = serde_json::from_str(
        remote(&[
            "hz",
            "odometry/fused",
            "--remote",
            "sim1",
            "--window-s",
            "2",
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    let rate_hz = rate["rate_hz"].as_f64().unwrap();
    assert!(rate_hz > 3.0 && rate_hz < 12.0, "limited to 10 Hz: {rate}");

    // A heading setpoint to sim2 only: turn in place to 90°.
    let mut send = harness.command("reckon");
    send.args([
        "pub",
        "control/setpoint",
        r#"{"mode":2,"yaw_rad":1.5708}"#,
        "--remote",
        "sim2",
        "--rate",
        "5",
        "--count",
        "40",
    ]);
    harness.spawn(send);
    let turned = station.wait(Duration::from_secs(25), |s| {
        s.field("sim2", "yaw_deg")
            .is_some_and(|yaw| (yaw - 90.0).abs() < 5.0)
    });
    assert!(turned, "sim2 did not turn to 90°: {}", station.snapshot);
    for (robot, before) in [("sim1", yaw_before[0]), ("sim3", yaw_before[2])] {
        let yaw = station.field(robot, "yaw_deg").unwrap();
        assert!(
            (yaw - before).abs() < 3.0,
            "{robot} turned too: {before:.1}° -> {yaw:.1}°"
        );
    }
    let listing = remote(&["list", "--remote", "sim2", "--json"]);
    let info: Value = serde_json::from_str(listing.trim()).unwrap();
    assert!(
        info["in"][0]["senders"]["ground"]["published"].as_u64() > Some(0),
        "the bridge counts the station's setpoints: {info}"
    );
    assert_eq!(info["certificate"], "sim2", "{info}");
    assert_eq!(info["security"], "mutual-tls", "{info}");
    eprintln!(
        "sim2 turned to {:.1}°; sim1 {:.1}°, sim3 {:.1}°",
        station.field("sim2", "yaw_deg").unwrap(),
        station.field("sim1", "yaw_deg").unwrap(),
        station.field("sim3", "yaw_deg").unwrap()
    );

    // Kill sim1's bridge: its daemon restarts it.
    let bridge = service_pid(
        &robot_status(&harness, &prefix_of("sim1")).unwrap(),
        "bridge",
    )
    .expect("sim1's bridge runs");
    let killed_ns = reckon_kit::monotonic_ns();
    harness.signal(bridge, nix::sys::signal::Signal::SIGKILL);
    let (lost_s, back_s) =
        lost_then_recovered(&mut station, "sim1", killed_ns, Duration::from_secs(20));
    eprintln!("sim1's bridge killed: lost after {lost_s:.2} s, recovered after {back_s:.2} s");

    // Kill all of sim3 (its daemon; the services die with it): `reckon up` starts it again.
    let daemon = robot_status(&harness, &prefix_of("sim3")).unwrap()["daemon_pid"]
        .as_u64()
        .unwrap() as u32;
    let killed_ns = reckon_kit::monotonic_ns();
    harness.signal(daemon, nix::sys::signal::Signal::SIGKILL);
    let (lost_s, back_s) =
        lost_then_recovered(&mut station, "sim3", killed_ns, Duration::from_secs(60));
    eprintln!("sim3's daemon killed: lost after {lost_s:.2} s, recovered after {back_s:.2} s");
    let sequence = station.field("sim3", "pose_sequence").unwrap_or(0.0);
    assert!(
        station.wait(Duration::from_secs(30), |s| s
            .field("sim3", "pose_sequence")
            .is_some_and(|q| q > sequence + 5.0)),
        "sim3's pose does not update after its return: {}",
        station.snapshot
    );
    // The others were never lost.
    assert!(
        station.event("sim2", "lost", 0).is_none(),
        "{:?}",
        station.events
    );

    // `reckon down` under the launcher's prefix stops every robot, and the launcher with them.
    let (ok, stdout, stderr) = harness.reckon(&["down"]);
    assert!(ok, "reckon down: {stdout}{stderr}");
    assert!(
        harness
            .wait_exit(launcher, Duration::from_secs(30))
            .is_some(),
        "reckon up --robots did not end after reckon down"
    );
    harness.signal(station.pid, nix::sys::signal::Signal::SIGTERM);
}

#[test]
fn swarm_once_prints_one_snapshot_and_exits() {
    let harness = Harness::new("swarm_once", Duration::from_secs(30));
    for json in [true, false] {
        // No fleet here: the loopback development mode.
        let mut args = vec![
            "swarm",
            "--once",
            "--wait-s",
            "0.5",
            "--insecure",
            "--listen",
            "tcp/127.0.0.1:0",
        ];
        if json {
            args.push("--json");
        }
        let (ok, stdout, stderr) = harness.reckon(&args);
        assert!(ok, "{stdout}{stderr}");
        if json {
            let lines: Vec<&str> = stdout.lines().collect();
            assert_eq!(lines.len(), 1, "one snapshot: {stdout}");
            let snapshot: Value = serde_json::from_str(lines[0]).expect("JSON");
            assert_eq!(snapshot["robots"], serde_json::json!([]));
        } else {
            assert!(!stdout.is_empty(), "a table");
        }
    }
}

#[test]
fn a_frozen_ground_station_does_not_hold_the_robot_back_and_a_frozen_bridge_is_lost() {
    let harness = Harness::new("freeze", Duration::from_secs(120));
    let port = free_port();
    // Small socket buffers both ends: a station that stops reading fills them in about a
    // second, after which the bridge's messages have nowhere to go.
    let mut up = harness.command("reckon");
    up.args(["up", "--robots", "1", "--robot-name", "solo"]);
    loopback_with(&mut up, port, "#so_sndbuf=4096");
    up.stdout(Stdio::null()).stderr(Stdio::null());
    harness.spawn(up);
    wait_for_dev_fleet(&harness);
    let mut station = Station::start_with(&harness, port, "#so_rcvbuf=4096");
    let robot_prefix = format!("{}solo1_", harness.prefix);
    assert!(
        station.wait(Duration::from_secs(45), |s| s
            .field("solo1", "pose_sequence")
            .is_some()),
        "solo1 not seen: {}",
        station.snapshot
    );

    // The station freezes (its socket stops reading: a dead network) for 6 s, under Zenoh's
    // 10 s lease. The robot's pose must keep coming at its rate, and the bridge must not hang
    // (the daemon would restart it); afterwards the station sees the robot again.
    harness.signal(station.pid, nix::sys::signal::Signal::SIGSTOP);
    let mut hz = harness.command("reckon");
    hz.env("RECKON_PREFIX", &robot_prefix).args([
        "hz",
        "odometry/fused",
        "--window-s",
        "6",
        "--json",
    ]);
    let output = harness.run(hz);
    harness.signal(station.pid, nix::sys::signal::Signal::SIGCONT);
    let thawed_ns = reckon_kit::monotonic_ns();
    let local: Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|_| panic!("reckon hz: {}", String::from_utf8_lossy(&output.stderr)));
    assert_eq!(local["gaps"], 0, "{local}");
    assert!(local["rate_hz"].as_f64().unwrap() > 50.0, "{local}");
    let status = robot_status(&harness, &robot_prefix).unwrap();
    let bridge = status["services"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "bridge")
        .unwrap()
        .clone();
    assert_eq!(bridge["restarts"], 0, "the bridge hung: {bridge}");
    assert!(
        station.wait(Duration::from_secs(10), |s| s.robot("solo1").is_some_and(
            |r| r["state"] == "ok" && r["last_seen_s"].as_f64() < Some(0.5)
        ) && s.snapshot["at_ns"]
            .as_u64()
            > Some(thawed_ns + 1_000_000_000)),
        "the station does not see solo1 again: {}",
        station.snapshot
    );
    eprintln!("station frozen 6 s: the robot's pose {local}");

    // The bridge freezes: nothing heard (its session stays open), then the daemon kills the
    // hung bridge and starts a new one.
    let pid = service_pid(&status, "bridge").unwrap();
    let frozen_ns = reckon_kit::monotonic_ns();
    harness.signal(pid, nix::sys::signal::Signal::SIGSTOP);
    let (lost_s, back_s) =
        lost_then_recovered(&mut station, "solo1", frozen_ns, Duration::from_secs(20));
    let reason = station.event("solo1", "lost", frozen_ns).unwrap()["detail"].clone();
    eprintln!(
        "solo1's bridge frozen: lost after {lost_s:.2} s ({reason}), recovered after {back_s:.2} s"
    );
}

#[test]
fn one_robot_up_with_its_bridge_is_reached_over_tls_by_the_tools_on_its_machine() {
    let harness = Harness::new("up_bridge", Duration::from_secs(90));
    let mut up = harness.command("reckon");
    up.env("RECKON_ROBOT_ID", "solo")
        .args(["up", "--bridge"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let daemon = harness.spawn(up);
    // No Zenoh flags: the tools find the development fleet and the robot's endpoint.
    let mut status = Value::Null;
    let found = reckon_tests::wait_until(Duration::from_secs(45), || {
        let (ok, stdout, _) = harness.reckon(&["status", "--remote", "solo", "--json"]);
        if ok && let Ok(value) = serde_json::from_str::<Value>(stdout.trim()) {
            status = value;
        }
        ok
    });
    assert!(found, "reckon status --remote solo did not reach the robot");
    assert_eq!(status["bridge"]["certificate"], "solo", "{status}");
    assert_eq!(status["bridge"]["security"], "mutual-tls", "{status}");
    let (ok, stdout, stderr) = harness.reckon(&["down"]);
    assert!(ok, "reckon down: {stdout}{stderr}");
    assert!(
        harness.wait_exit(daemon, Duration::from_secs(30)).is_some(),
        "the daemon did not stop"
    );
}
