//! `reckon echo` and `reckon list` against a real publisher process.

use reckon_tests::Harness;
use std::time::Duration;

#[test]
fn echo_json_prints_five_consecutive_samples_as_published() {
    let harness = Harness::new("echo_json", Duration::from_secs(60));
    // Tools attach to a stack: this node stands for one.
    let _stack = harness.node("stack");
    let mut publisher = harness.command("reckon");
    publisher.args([
        "pub",
        "control/setpoint",
        r#"{"mode":1,"yaw_rad":0.75,"speed_mm_s":120.5,"deadline_ns":42}"#,
        "--rate",
        "50",
        "--count",
        "500",
        "--wait-for-subscribers",
        "1",
    ]);
    harness.spawn(publisher);

    let mut echo = harness.command("reckon");
    echo.args([
        "echo",
        "control/setpoint",
        "--json",
        "--count",
        "5",
        "--timeout-s",
        "10",
    ]);
    let output = harness.run(echo);
    assert!(
        output.status.success(),
        "echo failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8(output.stdout).unwrap();
    let samples: Vec<serde_json::Value> = text
        .lines()
        .map(|line| serde_json::from_str(line).expect("one JSON object per line"))
        .collect();
    assert_eq!(samples.len(), 5, "{text}");
    let first = samples[0]["header"]["sequence"].as_u64().unwrap();
    for (index, sample) in samples.iter().enumerate() {
        assert_eq!(
            sample["header"]["sequence"].as_u64().unwrap(),
            first + index as u64
        );
        assert_eq!(sample["mode"], 1);
        assert_eq!(sample["yaw_rad"], 0.75);
        assert_eq!(sample["speed_mm_s"], 120.5);
        assert_eq!(sample["deadline_ns"], 42);
        let acquired = sample["header"]["acquired_ns"].as_u64().unwrap();
        let published = sample["header"]["published_ns"].as_u64().unwrap();
        assert!(acquired > 0 && published >= acquired);
    }
}

#[test]
fn echo_of_an_unknown_topic_names_the_known_ones() {
    let harness = Harness::new("echo_unknown", Duration::from_secs(30));
    let mut echo = harness.command("reckon");
    echo.args(["echo", "no/such/topic"]);
    let output = harness.run(echo);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("unknown topic \"no/such/topic\""),
        "{stderr}"
    );
    assert!(stderr.contains("odometry/fused"), "{stderr}");
}

#[test]
fn echo_without_a_publisher_says_so() {
    let harness = Harness::new("echo_nopub", Duration::from_secs(30));
    let echo = |harness: &Harness| {
        let mut echo = harness.command("reckon");
        echo.args([
            "--prefix",
            &harness.prefix,
            "echo",
            "odometry/fused",
            "--timeout-s",
            "0.5",
        ]);
        let output = harness.run(echo);
        assert!(!output.status.success());
        String::from_utf8_lossy(&output.stderr).to_string()
    };
    // No stack under the prefix: the tool says so and creates nothing (no run dir, no
    // iceoryx2 management segment in /dev/shm).
    let stderr = echo(&harness);
    assert!(
        stderr.contains("no reckon stack runs under prefix"),
        "{stderr}"
    );
    assert!(
        !harness.run_dir().exists(),
        "{}",
        harness.run_dir().display()
    );
    assert!(harness.shm_files().is_empty(), "{:?}", harness.shm_files());
    // A stack without the topic's publisher.
    let stack = harness.node("stack");
    let stderr = echo(&harness);
    assert!(
        stderr.contains("no publisher on odometry/fused"),
        "{stderr}"
    );
    // The topic made by something else with another payload: said as such, not "no publisher".
    let name = iceoryx2::prelude::ServiceName::new("odometry/fused").unwrap();
    let _foreign = stack
        .node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .open_or_create()
        .unwrap();
    let stderr = echo(&harness);
    assert!(
        stderr.contains("topic odometry/fused (service): it exists with another type"),
        "{stderr}"
    );
}

#[test]
fn list_shows_every_registered_topic_and_a_live_publisher() {
    let harness = Harness::new("list", Duration::from_secs(60));
    let _stack = harness.node("stack");
    let mut publisher = harness.command("reckon");
    publisher.args(["pub", "control/setpoint", "{}", "--rate", "20"]);
    harness.spawn(publisher);
    let found = reckon_tests::wait_until(Duration::from_secs(10), || {
        let mut list = harness.command("reckon");
        // --prefix after the subcommand works too.
        list.args(["list", "--json", "--prefix", &harness.prefix]);
        let output = harness.run(list);
        let text = String::from_utf8_lossy(&output.stdout).to_string();
        let rows: Vec<serde_json::Value> = text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        rows.len() == reckon_ipc_types::TOPICS.len()
            && rows
                .iter()
                .any(|row| row["topic"] == "control/setpoint" && row["publishers"] == 1)
    });
    assert!(found, "reckon list did not show the publisher");
}

#[test]
fn hz_measures_the_simulators_66_hz_truth_without_gaps() {
    let harness = Harness::new("hz", Duration::from_secs(60));
    harness.start_sim(&[]);
    let (ok, stdout, stderr) = harness.reckon(&["hz", "sim/truth", "--window-s", "2", "--json"]);
    assert!(ok, "{stderr}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
    let rate = report["rate_hz"].as_f64().unwrap();
    // A correctness check (the 15 ms stream), not a timing limit: the band is wide.
    assert!((40.0..90.0).contains(&rate), "{report}");
    assert_eq!(report["gaps"], 0, "{report}");
    assert!(report["samples"].as_u64().unwrap() > 60);
}

/// `--history` prints what the publisher still holds, oldest first, before anything new;
/// `--wake` (a listener per sample) prints the same samples as the default timer.
#[test]
fn echo_history_and_wake_print_the_held_samples_in_order() {
    use reckon_ipc_types::{HeadingSetpoint, registry};
    let harness = Harness::new("echo_history", Duration::from_secs(60));
    let node = harness.node("stack");
    let mut publisher =
        reckon_kit::TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT).unwrap();
    for i in 1..=10u32 {
        let sample = HeadingSetpoint {
            speed_mm_s: f64::from(i),
            ..HeadingSetpoint::default()
        };
        publisher
            .publish(sample, reckon_kit::monotonic_ns())
            .unwrap();
    }
    for wake in [false, true] {
        let mut args = vec![
            "echo",
            "control/setpoint",
            "--history",
            "--json",
            "-n",
            "4",
            "--timeout-s",
            "2",
        ];
        if wake {
            args.push("--wake");
        }
        let mut echo = harness.command("reckon");
        echo.args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = echo.spawn().unwrap();
        // An idle publisher hands its history to a new subscriber at its next send or
        // connection update (as the daemon's event publisher does on its tick).
        let waited = reckon_tests::wait_until(Duration::from_secs(10), || {
            publisher.update_connections();
            child.try_wait().unwrap().is_some()
        });
        assert!(waited, "echo ended");
        let output = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "--wake {wake}: {stderr}");
        let speeds: Vec<f64> = stdout
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["speed_mm_s"]
                    .as_f64()
                    .unwrap()
            })
            .collect();
        assert_eq!(speeds, [1.0, 2.0, 3.0, 4.0], "--wake {wake}");
    }
    // Without --history nothing old is printed: it times out on a silent publisher.
    let (ok, _, stderr) = harness.reckon(&["echo", "control/setpoint", "--timeout-s", "0.5"]);
    assert!(
        !ok && stderr.contains("no sample on control/setpoint"),
        "{stderr}"
    );
}

/// A reader that closes the pipe (`reckon echo … | head -n 2`) ends echo quietly, exit 0.
#[test]
fn echo_into_a_closed_pipe_ends_quietly() {
    use std::io::{BufRead, BufReader};
    let harness = Harness::new("echo_pipe", Duration::from_secs(60));
    let _stack = harness.node("stack");
    let mut publisher = harness.command("reckon");
    publisher.args(["pub", "control/setpoint", "{}", "--rate", "100"]);
    harness.spawn(publisher);
    let mut echo = harness.command("reckon");
    echo.args(["echo", "control/setpoint", "--timeout-s", "10"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut child = echo.spawn().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for _ in 0..2 {
        assert!(lines.next().is_some_and(|l| l.is_ok()));
    }
    drop(lines);
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    // Killed by SIGPIPE like any Unix tool (the CLI restores its default), or ended at the
    // write error: either way quietly.
    use std::os::unix::process::ExitStatusExt;
    assert!(
        output.status.success() || output.status.signal() == Some(libc::SIGPIPE),
        "exit {:?}: {stderr}",
        output.status
    );
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
