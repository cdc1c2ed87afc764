//! `reckon replay`: a recorded run through the estimator core in lock-step is bit-identical;
//! republished, it feeds the tools of another stack; a file that is not MCAP is refused.

use reckon_ipc_types::{WheelSpeedCommand, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicSubscriber, monotonic_ns};
use reckon_tests::Harness;
use std::time::Duration;

#[test]
fn a_recorded_run_replays_bit_identically_and_republishes() {
    let harness = Harness::new("replay", Duration::from_secs(150));
    let (daemon, config) = harness.start_shipped_stack(true);
    let (ok, stdout, stderr) =
        harness.reckon(&["drive", "--heading", "15", "--speed", "150", "--time", "4"]);
    assert!(ok, "{stdout}{stderr}");
    let (ok, _, stderr) = harness.reckon(&["down"]);
    assert!(ok, "{stderr}");
    assert!(harness.wait_exit(daemon, Duration::from_secs(20)).is_some());

    let files = harness.recordings();
    assert!(!files.is_empty(), "recordings");

    let mut args = vec!["replay"];
    args.extend(files.iter().map(String::as_str));
    let config = config.display().to_string();
    args.extend(["--through", "odometry", "--check", "--config", &config]);
    let (ok, stdout, stderr) = harness.reckon(&args);
    eprintln!("{stdout}");
    if !ok {
        // What the logger wrote, to tell a recording problem from a replay one.
        let mut info = vec!["log", "info"];
        info.extend(files.iter().map(String::as_str));
        eprintln!("{}", harness.reckon(&info).1);
    }
    assert!(ok, "{stdout}{stderr}");
    assert!(stdout.contains("bit-identical"), "{stdout}");
    let compass: usize = stdout
        .split(" compass samples")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(
        compass > 100,
        "compass samples were part of the replay: {stdout}"
    );

    // Republished under another prefix, the recording feeds that stack's tools, but not its
    // motors: the command topics stay out unless asked for.
    let other = Harness::new("replay_target", Duration::from_secs(150));
    let node = other.node("commands");
    let wheels = TopicSubscriber::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions {
            buffer_size: 1024,
            history: 0,
        },
    )
    .unwrap();
    let mut publish = other.command("reckon");
    publish
        .arg("replay")
        .args(&files)
        .args(["--publish", "--rate", "2"]);
    let replay_log = other.dir.join("replay.log");
    publish.stderr(std::fs::File::create(&replay_log).unwrap());
    let replaying = other.spawn(publish);
    let (ok, stdout, stderr) = other.reckon(&[
        "echo",
        "odometry/fused",
        "--count",
        "3",
        "--json",
        // The replay first reads the whole recording: on a loaded machine that takes a while.
        "--timeout-s",
        "30",
    ]);
    assert!(
        ok,
        "{stdout}{stderr}; the replay said: {}",
        std::fs::read_to_string(&replay_log).unwrap_or_default()
    );
    assert_eq!(stdout.lines().count(), 3, "{stdout}");
    // Drained while the replay runs (a sample of a publisher that is gone is gone).
    let mut commands = 0;
    let mut status = None;
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while status.is_none() && std::time::Instant::now() < deadline {
        wheels.drain(|_| commands += 1).unwrap();
        status = other.wait_exit(replaying, Duration::from_millis(50));
    }
    assert!(
        status.is_some_and(|s| s.success()),
        "replay --publish ended: {status:?}"
    );
    assert_eq!(commands, 0, "wheel commands were republished by default");
    let (ok, _, stderr) = other.reckon(&[
        "replay",
        &files[0],
        "--publish",
        "--topic",
        "control/wheel_speeds",
    ]);
    assert!(!ok && stderr.contains("--include-commands"), "{stderr}");
    // Asked for, they come with their deadlines moved to now (not the recording's times).
    let mut args = vec!["replay"];
    args.extend(files.iter().map(String::as_str));
    args.extend([
        "--publish",
        "--rate",
        "4",
        "--include-commands",
        "--topic",
        "control/wheel_speeds",
    ]);
    let started_ns = monotonic_ns();
    let mut command = other.command("reckon");
    command.args(&args);
    let replaying = other.spawn(command);
    // Drained while the replay runs (a sample of a publisher that is gone is gone).
    let mut restamped = 0;
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while restamped < 20 && std::time::Instant::now() < deadline {
        wheels
            .drain(|command| {
                assert!(
                    command.valid_until_ns >= started_ns
                        && command.valid_until_ns >= command.header.acquired_ns
                        && command.valid_until_ns < monotonic_ns() + 5_000_000_000,
                    "{command:?} (replay started at {started_ns})"
                );
                restamped += 1;
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = other.wait_exit(replaying, Duration::from_secs(30));
    assert!(status.is_some_and(|s| s.success()), "{status:?}");
    assert!(restamped >= 20, "{restamped} wheel commands republished");

    // Not MCAP: a one-line reason, non-zero exit.
    let bogus = harness.write_file("not.mcap", "hello");
    let (ok, _, stderr) = harness.reckon(&[
        "replay",
        &bogus.display().to_string(),
        "--through",
        "odometry",
        "--check",
    ]);
    assert!(!ok);
    assert!(stderr.contains("not a readable MCAP recording"), "{stderr}");
}
