//! `reckon replay`: a recorded run through the estimator core in lock-step is bit-identical;
//! republished, it feeds the tools of another stack; a file that is not MCAP is refused.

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

    // Republished under another prefix, the recording feeds that stack's tools.
    let other = Harness::new("replay_target", Duration::from_secs(90));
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
    let status = other.wait_exit(replaying, Duration::from_secs(30));
    assert!(
        status.is_some_and(|s| s.success()),
        "replay --publish ended: {status:?}"
    );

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
