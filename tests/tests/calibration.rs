//! `reckon calibrate odometry` on the shipped simulator stack: UMBmark squares measured by the
//! simulator's truth; the values written into `[odometry.calibration]` match the simulator's
//! systematic errors (from its command line in the same file), E_max,syst shrinks at least
//! tenfold, and the restarted estimator drives with the new calibration.

use reckon_ipc_types::{Pose, registry};
use reckon_kit::TopicSubscriber;
use reckon_kit::topic::SubscriberOptions;
use reckon_tests::{Harness, wait_until};
use std::time::Duration;

/// The value after `flag` in the simulator's argument list of `config`.
fn simulator_arg(config: &toml::Table, flag: &str) -> f64 {
    let args = config["services"]["simulator"]["args"]
        .as_array()
        .expect("simulator args");
    let index = args
        .iter()
        .position(|a| a.as_str() == Some(flag))
        .unwrap_or_else(|| panic!("the simulator has no {flag}"));
    args[index + 1]
        .as_str()
        .and_then(|v| v.parse().ok())
        .expect("a number")
}

#[test]
fn calibrate_odometry_measures_the_simulators_systematic_errors() {
    let harness = Harness::new("odometry_calibration", Duration::from_secs(420));
    // The shipped configuration without its odometry calibration: the estimator starts nominal.
    let shipped = harness.shipped_config(true);
    let mut text = std::fs::read_to_string(&shipped).unwrap();
    if let Some(start) = text.find("\n# Written by `reckon calibrate odometry`") {
        let header = start
            + text[start..]
                .find("[odometry.calibration]")
                .expect("the table");
        let end = text[header..]
            .find("\n[")
            .map_or(text.len(), |e| header + e + 1);
        text.replace_range(start..end, "\n");
    }
    assert!(
        !text.lines().any(|l| l.trim() == "[odometry.calibration]"),
        "{text}"
    );
    let config = harness.write_file("uncalibrated.toml", &text);
    let table: toml::Table = text.parse().unwrap();
    let truth_ratio = simulator_arg(&table, "--right-diameter-scale")
        / simulator_arg(&table, "--left-diameter-scale");
    let truth_wheelbase = simulator_arg(&table, "--wheelbase-scale");
    assert!(
        (truth_wheelbase - 1.0).abs() > 0.01,
        "the simulator has a wheelbase error"
    );
    harness.start_stack(&config);
    let config_before = std::fs::read_to_string(&config).unwrap();

    // By default the result goes into the stack's calibration override (the configuration
    // file stays as it is, as /etc/reckon on the robot), which the daemon merges over it.
    let (ok, stdout, stderr) = harness.reckon(&[
        "calibrate",
        "odometry",
        "--config",
        &config.display().to_string(),
        "--square",
        "1.5",
        "--runs",
        "1",
        "--speed",
        "300",
    ]);
    assert!(ok, "calibrate failed: {stdout}{stderr}");
    eprintln!("{stdout}");
    // "E_max,syst 0.2157 m → 0.0063 m (34.2× smaller, …)"
    let ratio: f64 = stdout
        .split("m (")
        .nth(1)
        .and_then(|rest| rest.split('×').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no E_max,syst ratio in {stdout}"));
    assert!(ratio >= 10.0, "E_max,syst only {ratio}× smaller");

    let override_path = harness.run_dir().join("calibration.toml");
    let written: toml::Table = std::fs::read_to_string(&override_path)
        .unwrap_or_else(|e| panic!("{}: {e}", override_path.display()))
        .parse()
        .unwrap();
    assert_eq!(written.len(), 1, "only [odometry.calibration]: {written:?}");
    let calibration = &written["odometry"]["calibration"];
    let ratio_written = calibration["diameter_ratio"].as_float().unwrap();
    let wheelbase_written = calibration["wheelbase_scale"].as_float().unwrap();
    eprintln!(
        "written E_d {ratio_written:.5} (simulator {truth_ratio:.5}), E_b {wheelbase_written:.5} (simulator {truth_wheelbase:.5})"
    );
    assert!(
        (ratio_written / truth_ratio - 1.0).abs() < 0.003,
        "E_d {ratio_written} vs the simulator's {truth_ratio}"
    );
    assert!(
        (wheelbase_written / truth_wheelbase - 1.0).abs() < 0.01,
        "E_b {wheelbase_written} vs the simulator's {truth_wheelbase}"
    );
    // The configuration file is as it was.
    assert_eq!(std::fs::read_to_string(&config).unwrap(), config_before);

    // The estimator was restarted, the daemon merged the override, and the estimator's dead
    // reckoning applies the new calibration.
    let node = harness.node("check");
    let poses =
        TopicSubscriber::<Pose>::new(&node, registry::DEAD_RECKONING, SubscriberOptions::LATEST)
            .unwrap();
    assert!(
        wait_until(Duration::from_secs(10), || poses
            .latest()
            .unwrap()
            .is_some_and(|p| (p.diameter_ratio - ratio_written).abs() < 1e-9
                && (p.wheelbase_scale - wheelbase_written).abs() < 1e-9)),
        "the estimator does not drive with the written calibration"
    );
}

#[test]
fn calibrate_odometry_refuses_bad_input_before_moving_the_robot() {
    let harness = Harness::new("odometry_calibration_input", Duration::from_secs(60));
    let missing = harness.dir.join("missing.toml");
    for (args, expected) in [
        (vec!["--square", "nan"], "--square"),
        (vec!["--square", "0"], "--square"),
        (vec!["--runs", "0"], "--runs"),
        (vec!["--speed=-5"], "--speed"),
    ] {
        let mut all = vec!["calibrate", "odometry", "--config", "x.toml"];
        all.extend(args.iter());
        let (ok, _, stderr) = harness.reckon(&all);
        assert!(!ok && stderr.contains(expected), "{all:?}: {stderr}");
    }
    let (ok, _, stderr) = harness.reckon(&[
        "calibrate",
        "odometry",
        "--config",
        &missing.display().to_string(),
    ]);
    assert!(!ok && stderr.contains("cannot read"), "{stderr}");
    // No stack under this prefix: a clear error, nothing written.
    let config = harness.write_file("c.toml", "[odometry]\n");
    let (ok, _, stderr) = harness.reckon(&[
        "calibrate",
        "odometry",
        "--config",
        &config.display().to_string(),
    ]);
    assert!(!ok && stderr.contains("no reckon stack runs"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&config).unwrap(), "[odometry]\n");
}
