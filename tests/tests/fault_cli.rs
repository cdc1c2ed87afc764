//! `reckon fault …` on a running stack: process faults through the daemon, link and encoder
//! faults through the simulator; each has its effect, and each injection is an event on
//! `daemon/events` that the logger records.

use reckon_ipc_types::{Create2Sensors, DaemonEvent, Pose, event_kind, link_state, registry};
use reckon_kit::TopicSubscriber;
use reckon_kit::topic::SubscriberOptions;
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

#[test]
fn every_fault_command_has_its_effect_and_is_logged_as_an_event() {
    let harness = Harness::new("fault_cli", Duration::from_secs(150));
    let (daemon, _config) = harness.start_shipped_stack(true);
    let node = harness.node("faults");
    let events = TopicSubscriber::<DaemonEvent>::new(
        &node,
        registry::DAEMON_EVENTS,
        SubscriberOptions::everything(registry::DAEMON_EVENTS),
    )
    .unwrap();
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::LATEST,
    )
    .unwrap();
    let fused =
        TopicSubscriber::<Pose>::new(&node, registry::FUSED_POSE, SubscriberOptions::LATEST)
            .unwrap();
    let mut injected: Vec<String> = Vec::new();
    let mut wait_event = |what: &str| {
        let found = wait_until(Duration::from_secs(5), || {
            events
                .drain(|e| {
                    if e.kind == event_kind::FAULT_INJECTED {
                        injected.push(format!("{}: {}", e.service.as_str(), e.message.as_str()));
                    }
                })
                .unwrap();
            injected.iter().any(|e| e.contains(what))
        });
        assert!(found, "event for {what:?} in {injected:?}");
    };
    let reckon = |args: &[&str]| {
        let (ok, stdout, stderr) = harness.reckon(args);
        assert!(ok, "reckon {args:?}: {stdout}{stderr}");
    };

    // Process faults through the daemon.
    let before = harness.service_status("odometry").unwrap();
    reckon(&["fault", "kill", "odometry", "--signal", "KILL"]);
    wait_event("odometry");
    assert!(wait_until(Duration::from_secs(10), || harness
        .service_status("odometry")
        .is_some_and(
            |r| r["state"] == "running" && r["pid"] != before["pid"]
        )));
    reckon(&["fault", "hang", "logger", "--for", "500"]);
    wait_event("logger");

    // Serial garbage: the driver counts bad frames and keeps publishing.
    let bad_before = sensors.latest().unwrap().map_or(0, |s| s.bad_frames);
    reckon(&[
        "fault", "serial", "garbage", "--for", "1000", "--rate", "0.05",
    ]);
    wait_event("serial-corrupt");
    let mut latest = Create2Sensors::default();
    assert!(wait_until(Duration::from_secs(5), || {
        if let Some(s) = sensors.latest().unwrap() {
            latest = s;
        }
        latest.bad_frames > bad_before
    }));

    // Unplug: the link goes down and comes back.
    reckon(&["fault", "serial", "unplug", "--for", "1500"]);
    wait_event("serial-unplug");
    let mut went_down = false;
    assert!(
        wait_until(Duration::from_secs(15), || {
            if let Some(s) = sensors.latest().unwrap() {
                went_down |= s.link_state != link_state::UP;
                return went_down && s.link_state == link_state::UP;
            }
            false
        }),
        "the link went down ({went_down}) and came back"
    );

    // An encoder glitch is rejected by the estimator.
    let mut pose = Pose::default();
    wait_until(Duration::from_secs(5), || {
        if let Some(p) = fused.latest().unwrap() {
            pose = p;
        }
        pose.valid == 1
    });
    let glitches_before = pose.glitches_rejected;
    reckon(&["fault", "encoder", "glitch"]);
    wait_event("encoder-glitch");
    assert!(
        wait_until(Duration::from_secs(5), || {
            if let Some(p) = fused.latest().unwrap() {
                pose = p;
            }
            pose.glitches_rejected > glitches_before
        }),
        "glitch rejected: {pose:?}"
    );

    // Bad input: an unknown service is refused in one line.
    let (ok, _, stderr) = harness.reckon(&["fault", "kill", "no-such-service"]);
    assert!(!ok);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("no-such-service"), "{stderr}");

    // Every injection is in the log.
    let (ok, _, stderr) = harness.reckon(&["down"]);
    assert!(ok, "{stderr}");
    harness.wait_exit(daemon, Duration::from_secs(20));
    let files = harness.recordings();
    let mut args = vec!["log", "info", "--json"];
    args.extend(files.iter().map(String::as_str));
    let (ok, stdout, stderr) = harness.reckon(&args);
    assert!(ok, "{stderr}");
    let events_logged: u64 = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["topics"]["/daemon/events"]["count"].as_u64())
        .sum();
    eprintln!("injected: {injected:?}; daemon/events messages logged: {events_logged}");
    assert!(events_logged >= 5, "{stdout}");
}

/// Under a configuration without `allow_fault_injection` (the robot's), `reckon fault kill`
/// and `hang` are refused with a clear error and the service keeps running; stop, start and
/// restart still work.
#[test]
fn fault_injection_is_refused_unless_the_configuration_allows_it() {
    let harness = Harness::new("fault_policy", Duration::from_secs(90));
    let shipped = std::fs::read_to_string(harness.shipped_config(true)).expect("config");
    assert!(shipped.contains("allow_fault_injection = true"));
    let config = harness.write_file(
        "robot-like.toml",
        &shipped.replace(
            "allow_fault_injection = true",
            "allow_fault_injection = false",
        ),
    );
    let mut daemon = harness.command("reckond");
    daemon.arg(&config);
    harness.spawn(daemon);
    let pid_of = |service: &str| {
        harness
            .service_status(service)
            .filter(|row| row["state"] == "running")
            .and_then(|row| row["pid"].as_u64())
    };
    assert!(
        wait_until(Duration::from_secs(20), || pid_of("odometry").is_some()),
        "the stack did not come up"
    );
    let before = pid_of("odometry");
    for args in [
        &["fault", "kill", "odometry", "--signal", "KILL"][..],
        &["fault", "hang", "odometry", "--for", "2000"][..],
    ] {
        let (ok, stdout, stderr) = harness.reckon(args);
        assert!(!ok, "{args:?} was accepted: {stdout}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(stderr.contains("allow_fault_injection"), "{stderr}");
    }
    std::thread::sleep(Duration::from_millis(1500));
    let row = harness.service_status("odometry").expect("status");
    assert_eq!(row["state"], "running", "{row}");
    assert_eq!(
        pid_of("odometry"),
        before,
        "the refused kill changed the process"
    );
    assert_eq!(row["restarts"], 0, "{row}");
    // What stays: restart.
    let (ok, _, stderr) = harness.reckon(&["restart", "odometry"]);
    assert!(ok, "{stderr}");
    assert!(
        wait_until(Duration::from_secs(10), || pid_of("odometry")
            .is_some_and(|pid| Some(pid) != before)),
        "restart did not replace the process"
    );
}
