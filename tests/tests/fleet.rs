//! A fleet across real network namespaces: two robots, an operator station, an observer
//! station and an intruder, each in a namespace of its own, joined by a bridge in a sixth
//! (veth pairs; all made by this test and removed after it, also on failure). Everything
//! between them is mutual TLS with the fleet's certificates and the access rules made from
//! the fleet (deny by default).
//!
//! - The operator's station sees both robots (with their certificates) and turns one of them;
//!   the other does not move.
//! - The observer watches every robot; its setpoints are refused and counted.
//! - The intruder reaches every robot's address. As a bare Zenoh peer (Python
//!   `eclipse-zenoh`, no reckon code) over plain TCP, over TLS without a certificate and over
//!   TLS with a certificate of another CA named like the operator, it gets no session, no
//!   sample, no `@info` reply and no liveliness token, and its setpoints (with the right
//!   layout fingerprint) move no robot (the simulator's truth). A fake robot it declares
//!   never appears in `reckon swarm`.
//! - A fleet member abusing its certificate: the observer declares a fake robot and puts
//!   under the operator's name; robot 2 puts setpoints to robot 1. The access rules drop all
//!   of it.
//!
//! Skipped, with a message, where namespaces cannot be made (not root, no `ip`).

use reckon_ipc_types::{HeadingSetpoint, setpoint_mode};
use reckon_tests::{Harness, bin, python, wait_until};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The members, in address order (10.77.0.1 …) and namespace order.
const MEMBERS: [&str; 5] = ["r1", "r2", "op", "eye", "intruder"];
const PORT: u16 = 7447;

fn address(member: &str) -> String {
    let index = MEMBERS.iter().position(|m| *m == member).unwrap() + 1;
    format!("10.77.0.{index}")
}

fn endpoint(member: &str) -> String {
    format!("tls/{}:{PORT}", address(member))
}

fn ip(args: &[&str]) -> Result<(), String> {
    let output = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&output.stderr).trim()
        ))
    }
}

/// A namespace per member and a hub with a bridge joining them, removed on drop.
struct Network {
    hub: String,
    names: Vec<String>,
}

impl Network {
    fn new() -> Result<Self, String> {
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let number = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tag = format!("rkf{:x}{number}", std::process::id());
        let mut network = Network {
            hub: format!("{tag}hub"),
            names: Vec::new(),
        };
        ip(&["netns", "add", &network.hub])?;
        ip(&["-n", &network.hub, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &network.hub, "link", "set", "br0", "up"])?;
        for (index, member) in MEMBERS.iter().enumerate() {
            let name = format!("{tag}{member}");
            ip(&["netns", "add", &name])?;
            network.names.push(name.clone());
            let port = format!("p{index}");
            ip(&[
                "link",
                "add",
                "eth0",
                "netns",
                &name,
                "type",
                "veth",
                "peer",
                "name",
                &port,
                "netns",
                &network.hub,
            ])?;
            ip(&["-n", &network.hub, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", &network.hub, "link", "set", &port, "up"])?;
            let cidr = format!("{}/24", address(member));
            ip(&["-n", &name, "addr", "add", &cidr, "dev", "eth0"])?;
            ip(&["-n", &name, "link", "set", "eth0", "up"])?;
            ip(&["-n", &name, "link", "set", "lo", "up"])?;
        }
        Ok(network)
    }

    /// The network, or `None` with a SKIPPED message where namespaces cannot be made.
    fn or_skip() -> Option<Self> {
        Network::new()
            .map_err(|error| eprintln!("SKIPPED: cannot make network namespaces here ({error})"))
            .ok()
    }

    fn namespace(&self, member: &str) -> &str {
        let index = MEMBERS.iter().position(|m| *m == member).unwrap();
        &self.names[index]
    }

    /// `program` inside `member`'s namespace.
    fn command(&self, member: &str, program: &Path) -> Command {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", self.namespace(member)])
            .arg(program);
        command
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        // Deleting a namespace deletes its end of each veth pair, and with it the other end.
        for name in self.names.iter().chain([&self.hub]) {
            let _ = ip(&["netns", "delete", name]);
        }
    }
}

fn reckon_in(harness: &Harness, network: &Network, member: &str, fleet: &Path) -> Command {
    let mut command = network.command(member, &bin("reckon"));
    command
        .env("RECKON_PREFIX", format!("{}{member}_", harness.prefix))
        .env("RECKON_FLEET", fleet)
        .env("RECKON_FLEET_AS", member)
        .env("RUST_LOG", "warn")
        .current_dir(&harness.dir);
    command
}

fn fleet_cli(harness: &Harness, args: &[&str]) {
    let (ok, stdout, stderr) = harness.reckon(args);
    assert!(ok, "reckon {args:?}: {stdout}{stderr}");
}

/// A new fleet in `dir` (its name `name`) with `members` (name, role) issued.
fn make_fleet(harness: &Harness, dir: &Path, name: &str, members: &[(&str, &str)]) {
    let dir = dir.to_string_lossy().to_string();
    fleet_cli(harness, &["fleet", "init", &dir, "--name", name]);
    for (member, role) in members {
        let mut args = vec!["fleet", "issue"];
        match *role {
            "robot" => args.extend(["robot", member]),
            role => args.extend(["station", member, "--role", role]),
        }
        args.extend(["--fleet", &dir]);
        fleet_cli(harness, &args);
    }
}

/// Robot `robot`'s simulator stack with its bridge in its namespace, listening on its own
/// address; its daemon's output in `<robot>.log`.
fn start_robot(harness: &Harness, network: &Network, fleet: &Path, robot: &str) {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim.toml");
    let log = std::fs::File::create(harness.dir.join(format!("{robot}.log"))).unwrap();
    let mut daemon = network.command(robot, &bin("reckond"));
    daemon
        .env("RECKON_PREFIX", format!("{}{robot}_", harness.prefix))
        .env("RECKON_FLEET", fleet)
        .env("RECKON_ZENOH_LISTEN", endpoint(robot))
        .env("RUST_LOG", "warn")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("RECKON_RUN_DIR")
        .args(["--enable", "bridge", "--robot-id", robot, config])
        .current_dir(&harness.dir)
        .stdout(Stdio::null())
        .stderr(Stdio::from(log));
    harness.spawn(daemon);
}

/// The simulator's truth of robot `member`: (x, y, yaw).
fn truth(harness: &Harness, member: &str) -> (f64, f64, f64) {
    let mut command = harness.command("reckon");
    command
        .env("RECKON_PREFIX", format!("{}{member}_", harness.prefix))
        .args(["echo", "sim/truth", "-n", "1", "--json", "--timeout-s", "5"]);
    let output = harness.run(command);
    let value: Value = serde_json::from_slice(&output.stdout).unwrap_or_else(|_| {
        panic!(
            "sim/truth of {member}: {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    let number = |key: &str| value[key].as_f64().unwrap_or(f64::NAN);
    (number("x_m"), number("y_m"), number("yaw_rad"))
}

fn moved(a: (f64, f64, f64), b: (f64, f64, f64)) -> (f64, f64) {
    let distance = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    let turn = (b.2 - a.2).sin().atan2((b.2 - a.2).cos()).abs();
    (distance, turn)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A setpoint in this build's layout, as hex.
fn setpoint_hex(mode: u8, yaw_rad: f64, speed_mm_s: f64) -> String {
    let setpoint = HeadingSetpoint {
        mode,
        yaw_rad,
        speed_mm_s,
        ..HeadingSetpoint::default()
    };
    hex(reckon_ipc_types::layout::as_bytes(&setpoint))
}

/// A spin at full speed: what an attacker would send, in this build's layout, and the
/// layout fingerprint (no credential: every message of the robot carries it).
fn spin_bytes() -> (String, String) {
    (
        setpoint_hex(setpoint_mode::SPIN, 0.0, 300.0),
        hex(&reckon_ipc_types::layout_fingerprint().to_le_bytes()),
    )
}

/// The restarts of each service of robot `member`'s daemon, by name (a failure names which).
fn restarts(harness: &Harness, member: &str) -> std::collections::BTreeMap<String, u64> {
    let mut command = harness.command("reckon");
    command
        .env("RECKON_PREFIX", format!("{}{member}_", harness.prefix))
        .args(["status", "--json"]);
    let output = harness.run(command);
    let status: Value = serde_json::from_slice(&output.stdout).unwrap_or_else(|_| {
        panic!(
            "reckon status of {member}: {}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    status["services"]
        .as_array()
        .expect("services")
        .iter()
        .map(|s| {
            (
                s["name"].as_str().unwrap_or("?").to_string(),
                s["restarts"].as_u64().unwrap_or(0),
            )
        })
        .collect()
}

/// Runs the bare Zenoh peer in `member`'s namespace; its JSON report.
fn bare_peer(network: &Network, member: &str, args: &[String]) -> Value {
    let python = python();
    let program = PathBuf::from(python.get_program());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/zenoh_peer.py");
    let mut command = network.command(member, &program);
    command.arg(script).args(args).stderr(Stdio::piped());
    let output = command.output().expect("python");
    let stdout = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(stdout.lines().last().unwrap_or("")).unwrap_or_else(|_| {
        panic!(
            "zenoh_peer.py: {stdout}{}",
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

/// `reckon pub control/setpoint JSON --remote ROBOT` from `station`'s namespace, to its end.
#[allow(clippy::too_many_arguments)]
fn send_setpoints(
    harness: &Harness,
    network: &Network,
    fleet: &Path,
    station: &str,
    robot: &str,
    json: &str,
    rate: &str,
    count: &str,
) {
    let mut send = reckon_in(harness, network, station, fleet);
    send.args([
        "pub",
        "control/setpoint",
        json,
        "--remote",
        robot,
        "--rate",
        rate,
        "--count",
        count,
        "--connect",
        &endpoint(robot),
    ]);
    let output = harness.run(send);
    assert!(
        output.status.success(),
        "reckon pub as {station}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The bridge's `@info` of `robot` as the operator's tools see it.
fn info(harness: &Harness, network: &Network, fleet: &Path, robot: &str) -> Value {
    let mut command = reckon_in(harness, network, "op", fleet);
    command.args([
        "list",
        "--remote",
        robot,
        "--json",
        "--connect",
        &endpoint(robot),
    ]);
    let output = harness.run(command);
    serde_json::from_slice(&output.stdout).unwrap_or_else(|_| {
        panic!(
            "reckon list --remote {robot}: {}",
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

#[test]
fn only_the_fleet_gets_a_session_and_only_operators_command() {
    let harness = Harness::new("fleet_netns", Duration::from_secs(240));
    let Some(network) = Network::or_skip() else {
        return;
    };
    let fleet = harness.dir.join("fleet");
    make_fleet(
        &harness,
        &fleet,
        "test",
        &[
            ("r1", "robot"),
            ("r2", "robot"),
            ("op", "operator"),
            ("eye", "observer"),
        ],
    );
    // The intruder's own CA, with a station named like the operator.
    let foreign = harness.dir.join("foreign");
    make_fleet(&harness, &foreign, "evil", &[("op", "operator")]);
    for robot in ["r1", "r2"] {
        start_robot(&harness, &network, &fleet, robot);
    }

    // The operator's ground station.
    let mut swarm = reckon_in(&harness, &network, "op", &fleet);
    swarm.args([
        "swarm",
        "--json",
        "--refresh-ms",
        "200",
        "--connect",
        &format!("{},{}", endpoint("r1"), endpoint("r2")),
    ]);
    let (_, lines) = harness.spawn_with_stdout(swarm);
    let mut snapshot = Value::Null;
    let mut read_until = |timeout: Duration, done: &dyn Fn(&Value) -> bool| -> Value {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Some(line) = lines.next_line(Duration::from_millis(300))
                && let Ok(value) = serde_json::from_str::<Value>(&line)
                && value.get("robots").is_some()
            {
                snapshot = value;
                if done(&snapshot) {
                    break;
                }
            }
        }
        snapshot.clone()
    };
    let both = |s: &Value| {
        ["r1", "r2"].iter().all(|id| {
            s["robots"].as_array().is_some_and(|robots| {
                robots.iter().any(|r| {
                    r["robot"] == *id
                        && r["pose_sequence"].as_u64().is_some()
                        && r["certificate"] == *id
                })
            })
        })
    };
    let seen = read_until(Duration::from_secs(90), &both);
    assert!(
        both(&seen),
        "the operator does not see both robots with their certificates: {seen}\nr1.log:\n{}",
        std::fs::read_to_string(harness.dir.join("r1.log")).unwrap_or_default()
    );

    // The intruder, three ways, while the truth is watched.
    let before = (truth(&harness, "r1"), truth(&harness, "r2"));
    let (payload, attachment) = spin_bytes();
    let mut attack = vec![
        "--payload".to_string(),
        payload.clone(),
        "--attachment".to_string(),
        attachment.clone(),
    ];
    for robot in ["r1", "r2"] {
        for sender in ["op", "intruder"] {
            attack.extend([
                "--put".into(),
                format!("reckon/{robot}/control/setpoint/{sender}"),
            ]);
        }
        attack.extend(["--put".into(), format!("reckon/{robot}/control/setpoint")]);
    }
    let foreign_op = foreign.join("members/op");
    let ways: Vec<(&str, Vec<String>)> = vec![
        (
            "plain TCP",
            vec![
                "--connect".into(),
                format!("tcp/{}:{PORT}", address("r1")),
                "--connect".into(),
                format!("tcp/{}:{PORT}", address("r2")),
            ],
        ),
        (
            "TLS with another CA's certificate named op",
            vec![
                "--connect".into(),
                endpoint("r1"),
                "--connect".into(),
                endpoint("r2"),
                "--ca".into(),
                foreign.join("ca.pem").to_string_lossy().into(),
                "--cert".into(),
                foreign_op.join("cert.pem").to_string_lossy().into(),
                "--key".into(),
                foreign_op.join("key.pem").to_string_lossy().into(),
            ],
        ),
        (
            "TLS trusting the fleet's CA, with another CA's certificate",
            vec![
                "--connect".into(),
                endpoint("r1"),
                "--ca".into(),
                fleet.join("ca.pem").to_string_lossy().into(),
                "--cert".into(),
                foreign_op.join("cert.pem").to_string_lossy().into(),
                "--key".into(),
                foreign_op.join("key.pem").to_string_lossy().into(),
            ],
        ),
    ];
    for (way, connect) in &ways {
        let mut args = connect.clone();
        args.extend(attack.iter().cloned());
        let got = bare_peer(&network, "intruder", &args);
        eprintln!("intruder over {way}: {got}");
        assert_eq!(got["peers"], 0, "{way}: a session: {got}");
        assert_eq!(got["robot_samples"], 0, "{way}: samples: {got}");
        assert_eq!(got["info_replies"], 0, "{way}: info: {got}");
        assert_eq!(got["tokens"], serde_json::json!([]), "{way}: tokens: {got}");
    }

    // Fleet members abusing their certificates: the observer poses as a robot and puts under
    // the operator's name; robot 2's certificate puts setpoints to robot 1.
    let member = |name: &str| {
        let dir = fleet.join("members").join(name);
        vec![
            "--ca".to_string(),
            fleet.join("ca.pem").to_string_lossy().into(),
            "--cert".into(),
            dir.join("cert.pem").to_string_lossy().into(),
            "--key".into(),
            dir.join("key.pem").to_string_lossy().into(),
        ]
    };
    let mut args = vec!["--connect".to_string(), endpoint("r1")];
    args.extend(member("eye"));
    args.extend([
        "--fake-robot".into(),
        "ghost".into(),
        "--put".into(),
        "reckon/r1/control/setpoint/op".into(),
        "--put".into(),
        "reckon/r1/control/setpoint".into(),
        "--payload".into(),
        payload.clone(),
        "--attachment".into(),
        attachment.clone(),
    ]);
    let observer = bare_peer(&network, "eye", &args);
    eprintln!("observer's certificate, misused: {observer}");
    assert!(
        observer["peers"].as_u64() >= Some(1),
        "the observer gets a session: {observer}"
    );
    assert!(
        observer["robot_samples"].as_u64() > Some(0) && observer["info_replies"].as_u64() > Some(0),
        "an observer watches: {observer}"
    );
    let mut args = vec!["--connect".to_string(), endpoint("r1")];
    args.extend(member("r2"));
    args.extend([
        "--fake-robot".into(),
        "r2".into(),
        "--put".into(),
        "reckon/r1/control/setpoint/r2".into(),
        "--put".into(),
        "reckon/r1/control/setpoint/op".into(),
        "--payload".into(),
        payload.clone(),
        "--attachment".into(),
        attachment.clone(),
    ]);
    let robot = bare_peer(&network, "r2", &args);
    eprintln!("robot 2's certificate against robot 1: {robot}");
    assert_eq!(
        robot["robot_samples"], 0,
        "robots see nothing of robots: {robot}"
    );

    let after = (truth(&harness, "r1"), truth(&harness, "r2"));
    for (name, a, b) in [("r1", before.0, after.0), ("r2", before.1, after.1)] {
        let (distance_m, turn_rad) = moved(a, b);
        assert!(
            distance_m < 0.01 && turn_rad < 0.02,
            "{name} moved {distance_m:.3} m / {turn_rad:.3} rad under attack"
        );
    }
    let ghost = read_until(Duration::from_secs(3), &|_| false);
    let text = ghost.to_string();
    assert!(
        !text.contains("ghost") && !text.contains("intruder"),
        "a fake robot appears in the swarm: {ghost}"
    );
    let r1 = info(&harness, &network, &fleet, "r1");
    let senders = &r1["in"][0]["senders"];
    assert!(
        senders.get("op").is_none()
            && senders.get("r2").is_none()
            && senders.get("intruder").is_none(),
        "setpoints under another's name, or from a robot, reached the bridge: {senders}"
    );
    assert!(
        senders["eye"].is_null(),
        "the observer's puts under other names were dropped before the bridge: {senders}"
    );

    // The observer's own setpoints: refused and counted by reason and sender.
    send_setpoints(
        &harness,
        &network,
        &fleet,
        "eye",
        "r1",
        r#"{"mode":3,"speed_mm_s":300}"#,
        "20",
        "20",
    );
    let r1 = info(&harness, &network, &fleet, "r1");
    let eye = &r1["in"][0]["senders"]["eye"];
    assert!(
        eye["refused"]["not-an-operator"].as_u64() >= Some(15) && eye["published"] == 0,
        "the observer's setpoints are refused and counted: {eye}"
    );

    // The operator's own hostile payloads: NaN, ±inf, out of range, an unknown mode, wrong
    // sizes, 256 KiB and 1 MiB. The big ones never reach the bridge (Zenoh drops them at
    // 8 KiB); every other one is refused and counted by reason; nothing restarts.
    let op_before = info(&harness, &network, &fleet, "r1")["in"][0]["senders"]["op"].clone();
    assert!(op_before.is_null(), "{op_before}");
    let mut args = vec!["--connect".to_string(), endpoint("r1")];
    args.extend(member("op"));
    args.extend(["--put".into(), "reckon/r1/control/setpoint/op".into()]);
    for payload in [
        setpoint_hex(setpoint_mode::HOLD_HEADING, f64::NAN, 100.0),
        setpoint_hex(setpoint_mode::HOLD_HEADING, f64::NEG_INFINITY, 100.0),
        setpoint_hex(setpoint_mode::SPIN, 0.0, f64::INFINITY),
        setpoint_hex(setpoint_mode::SPIN, 0.0, 900.0),
        setpoint_hex(setpoint_mode::HOLD_HEADING, 1e6, 100.0),
        setpoint_hex(7, 0.0, 100.0),
    ] {
        args.extend(["--payload".into(), payload]);
    }
    for size in ["100", "262144", "1048576"] {
        args.extend(["--payload-size".into(), size.into()]);
    }
    args.extend([
        "--attachment".into(),
        attachment.clone(),
        "--seconds".into(),
        "1".into(),
    ]);
    let restarts_before = restarts(&harness, "r1");
    let r1_before = truth(&harness, "r1");
    bare_peer(&network, "op", &args);
    let op = info(&harness, &network, &fleet, "r1")["in"][0]["senders"]["op"].clone();
    for reason in [
        "non-finite-yaw",
        "non-finite-speed",
        "speed-out-of-range",
        "yaw-out-of-range",
        "unknown-mode",
        "malformed",
    ] {
        assert!(
            op["refused"][reason].as_u64() > Some(0),
            "{reason} not refused and counted: {op}"
        );
    }
    let refused: u64 = op["refused"]
        .as_object()
        .unwrap()
        .values()
        .filter_map(Value::as_u64)
        .sum();
    assert!(
        op["published"] == 0 && op["received"].as_u64() == Some(refused),
        "every hostile payload refused, none published: {op}"
    );
    // Six setpoints and the 100-byte one per round arrive; the big ones never do.
    assert_eq!(
        op["refused"]["malformed"].as_u64().unwrap() * 6,
        refused - op["refused"]["malformed"].as_u64().unwrap(),
        "a payload above 8 KiB reached the bridge: {op}"
    );
    assert_eq!(
        restarts(&harness, "r1"),
        restarts_before,
        "a process restarted (restarts by service, after vs before)"
    );
    let (distance_m, turn_rad) = moved(r1_before, truth(&harness, "r1"));
    assert!(
        distance_m < 0.01 && turn_rad < 0.02,
        "r1 moved {distance_m:.3} m"
    );
    eprintln!("the operator's hostile payloads: {op}");

    // The operator turns r2; r1 stays.
    let r1_before = truth(&harness, "r1");
    let r2_before = truth(&harness, "r2");
    send_setpoints(
        &harness,
        &network,
        &fleet,
        "op",
        "r2",
        r#"{"mode":2,"yaw_rad":1.5708}"#,
        "5",
        "25",
    );
    let turned = wait_until(Duration::from_secs(20), || {
        moved(r2_before, truth(&harness, "r2")).1 > 0.5
    });
    let r2_after = truth(&harness, "r2");
    assert!(
        turned,
        "the operator's setpoints did not turn r2: {r2_before:?} -> {r2_after:?}"
    );
    let (distance_m, turn_rad) = moved(r1_before, truth(&harness, "r1"));
    assert!(
        distance_m < 0.01 && turn_rad < 0.02,
        "r1 moved {distance_m:.3} m / {turn_rad:.3} rad"
    );
    let r2 = info(&harness, &network, &fleet, "r2");
    assert!(
        r2["in"][0]["senders"]["op"]["published"].as_u64() > Some(0),
        "{r2}"
    );
    eprintln!(
        "r2 turned {:.1}° on the operator's setpoints; the observer's refused: {eye}",
        moved(r2_before, r2_after).1.to_degrees()
    );
}

/// The simulator's wheel speeds on robot `member` [mm/s].
fn wheel_speeds(harness: &Harness, member: &str) -> (f64, f64) {
    let mut command = harness.command("reckon");
    command
        .env("RECKON_PREFIX", format!("{}{member}_", harness.prefix))
        .args(["echo", "sim/truth", "-n", "1", "--json", "--timeout-s", "5"]);
    let output = harness.run(command);
    let value: Value = serde_json::from_slice(&output.stdout).unwrap_or(Value::Null);
    (
        value["left_speed_mm_s"].as_f64().unwrap_or(f64::NAN),
        value["right_speed_mm_s"].as_f64().unwrap_or(f64::NAN),
    )
}

fn nft(network: &Network, member: &str, rule: &[&str]) {
    let output = Command::new("ip")
        .args(["netns", "exec", network.namespace(member), "nft"])
        .args(rule)
        .output()
        .expect("nft");
    assert!(
        output.status.success(),
        "nft {rule:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn a_lossy_then_partitioned_station_link_never_disturbs_the_robot_and_setpoints_expire() {
    let harness = Harness::new("fleet_partition", Duration::from_secs(240));
    if Command::new("nft").arg("--version").output().is_err() {
        eprintln!("SKIPPED: nft (nftables) is not installed");
        return;
    }
    let Some(network) = Network::or_skip() else {
        return;
    };
    let fleet = harness.dir.join("fleet");
    make_fleet(
        &harness,
        &fleet,
        "test",
        &[("r1", "robot"), ("op", "operator")],
    );
    start_robot(&harness, &network, &fleet, "r1");

    let mut swarm = reckon_in(&harness, &network, "op", &fleet);
    swarm.args([
        "swarm",
        "--json",
        "--refresh-ms",
        "100",
        "--connect",
        &endpoint("r1"),
    ]);
    let (_, lines) = harness.spawn_with_stdout(swarm);
    let mut events: Vec<Value> = Vec::new();
    let mut snapshot = Value::Null;
    let mut read_until =
        |timeout: Duration, events: &mut Vec<Value>, done: &dyn Fn(&Value, &[Value]) -> bool| {
            let end = Instant::now() + timeout;
            while Instant::now() < end && !done(&snapshot, events) {
                if let Some(line) = lines.next_line(Duration::from_millis(200))
                    && let Ok(value) = serde_json::from_str::<Value>(&line)
                {
                    if value.get("event").is_some() {
                        events.push(value);
                    } else {
                        snapshot = value;
                    }
                }
            }
            done(&snapshot, events)
        };
    let seen = |s: &Value, _: &[Value]| {
        s["robots"].as_array().is_some_and(|r| {
            r.iter()
                .any(|r| r["robot"] == "r1" && r["pose_sequence"].is_u64())
        })
    };
    assert!(
        read_until(Duration::from_secs(90), &mut events, &seen),
        "the station does not see r1"
    );

    // The robot's own loop, watched locally for the whole disturbance.
    let mut hz = harness.command("reckon");
    hz.env("RECKON_PREFIX", format!("{}r1_", harness.prefix))
        .args(["hz", "odometry/fused", "--window-s", "22", "--json"]);
    let (_, hz_lines) = harness.spawn_with_stdout(hz);
    // The operator spins r1 at 10 Hz throughout.
    let mut send = reckon_in(&harness, &network, "op", &fleet);
    send.args([
        "pub",
        "control/setpoint",
        r#"{"mode":3,"speed_mm_s":150}"#,
        "--remote",
        "r1",
        "--rate",
        "10",
        "--count",
        "600",
        "--connect",
        &endpoint("r1"),
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    harness.spawn(send);
    assert!(
        wait_until(Duration::from_secs(15), || wheel_speeds(&harness, "r1")
            .0
            .abs()
            > 50.0),
        "the operator's spin does not reach r1"
    );

    // 30 % loss on the station's side for 5 s: the robot keeps spinning (setpoints still get
    // through within their validity).
    let loss_ns = reckon_kit::monotonic_ns();
    nft(&network, "op", &["add", "table", "inet", "rkloss"]);
    for hook in ["input", "output"] {
        nft(
            &network,
            "op",
            &[
                "add",
                "chain",
                "inet",
                "rkloss",
                hook,
                &format!("{{ type filter hook {hook} priority 0; }}"),
            ],
        );
        nft(
            &network,
            "op",
            &[
                "add", "rule", "inet", "rkloss", hook, "numgen", "random", "mod", "100", "lt",
                "30", "drop",
            ],
        );
    }
    std::thread::sleep(Duration::from_secs(5));
    nft(&network, "op", &["delete", "table", "inet", "rkloss"]);
    let spinning = wheel_speeds(&harness, "r1");
    eprintln!("after 5 s of 30 % loss, r1's wheels: {spinning:?} mm/s");

    // A 10 s partition: the station's link goes down.
    ip(&["-n", network.namespace("op"), "link", "set", "eth0", "down"]).unwrap();
    let cut = Instant::now();
    let cut_ns = reckon_kit::monotonic_ns();
    let stopped = wait_until(Duration::from_secs(5), || {
        let (left, right) = wheel_speeds(&harness, "r1");
        left.abs() < 1.0 && right.abs() < 1.0
    });
    let stop_s = cut.elapsed().as_secs_f64();
    assert!(stopped, "r1 kept driving after the station was cut off");
    eprintln!("partition: r1 stopped {stop_s:.2} s after the cut (command_validity_ms = 1000)");
    assert!(
        stop_s < 2.5,
        "the remote setpoint outlived its validity by far: {stop_s:.2} s"
    );
    // Lost by the end of the partition's first seconds: already under the loss (TCP backs off
    // at 30 % loss, and the station hears nothing for a second), or at the cut.
    let lost = |s: &Value, events: &[Value]| {
        let last = events
            .iter()
            .rfind(|e| e["robot"] == "r1" && e["at_ns"].as_u64() >= Some(loss_ns));
        last.is_some_and(|e| e["event"] == "lost")
            && s["robots"]
                .as_array()
                .is_some_and(|r| r.iter().any(|r| r["robot"] == "r1" && r["state"] == "lost"))
    };
    assert!(
        read_until(Duration::from_secs(5), &mut events, &lost),
        "the station does not show r1 lost: {events:?}"
    );
    let lost_at_ns = events
        .iter()
        .rfind(|e| e["event"] == "lost")
        .and_then(|e| e["at_ns"].as_u64())
        .unwrap_or(0);
    eprintln!(
        "the station shows r1 lost {:+.2} s from the cut",
        (lost_at_ns as f64 - cut_ns as f64) / 1e9
    );
    std::thread::sleep(Duration::from_secs(10).saturating_sub(cut.elapsed()));
    ip(&["-n", network.namespace("op"), "link", "set", "eth0", "up"]).unwrap();
    let healed_ns = reckon_kit::monotonic_ns();
    let recovered = |_: &Value, events: &[Value]| {
        events.iter().any(|e| {
            e["robot"] == "r1"
                && e["event"] == "recovered"
                && e["at_ns"].as_u64() >= Some(healed_ns)
        })
    };
    assert!(
        read_until(Duration::from_secs(30), &mut events, &recovered),
        "the station does not show r1 recovered: {events:?}"
    );
    let back_s = events
        .iter()
        .find(|e| e["event"] == "recovered" && e["at_ns"].as_u64() >= Some(healed_ns))
        .and_then(|e| e["at_ns"].as_u64())
        .map_or(f64::NAN, |at| (at - healed_ns) as f64 / 1e9);
    eprintln!("healed: r1 recovered at the station {back_s:.2} s after the link came back");

    let line = hz_lines
        .next_line(Duration::from_secs(30))
        .expect("reckon hz on the robot");
    let local: Value = serde_json::from_str(&line).expect("hz JSON");
    eprintln!("r1's own loop through loss and partition: {local}");
    assert_eq!(local["gaps"], 0, "{local}");
    let rate = local["rate_hz"].as_f64().unwrap_or(0.0);
    assert!((60.0..75.0).contains(&rate), "{local}");
}
