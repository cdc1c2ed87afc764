//! The simulator against two Python clients someone else wrote (pycreate2 and yarc, from PyPI):
//! they must find it indistinguishable from a robot for what they do.

use reckon_tests::{Harness, python, python_script};
use std::time::Duration;

fn truth(harness: &Harness) -> serde_json::Value {
    let mut echo = harness.command("reckon");
    echo.args(["echo", "sim/truth", "--json", "--count", "1"]);
    let output = harness.run(echo);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("truth JSON")
}

#[test]
fn pycreate2_drives_the_simulator_and_reads_the_predicted_encoder_counts() {
    let harness = Harness::new("pycreate2", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&[]);
    let mut client = python();
    client.arg(python_script("pycreate2_client.py")).arg(&link);
    let output = harness.run(client);
    assert!(
        output.status.success(),
        "pycreate2 failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    let seen: serde_json::Value = serde_json::from_str(
        text.lines()
            .rfind(|l| l.starts_with('{'))
            .expect("a JSON line"),
    )
    .expect("JSON");
    assert_eq!(seen["mode"], 2, "Safe mode: {seen}");
    assert_eq!(seen["requested_right"], 0);
    let left = seen["left"].as_u64().unwrap() as f64;
    let right = seen["right"].as_u64().unwrap() as f64;
    // Physics: 200 mm/s quantises to 199.5, 100 to 114; counts = mm × 2.2494 for the time driven.
    let drove_s = seen["drove_s"].as_f64().unwrap();
    let counts_per_mm = reckon_ipc_types::constants::COUNTS_PER_MM;
    let predicted_right = 199.5 * drove_s * counts_per_mm;
    let predicted_left = 114.0 * drove_s * counts_per_mm;
    assert!(
        (right - predicted_right).abs() / predicted_right < 0.1,
        "right {right} vs {predicted_right:.0}"
    );
    assert!(
        (left - predicted_left).abs() / predicted_left < 0.1,
        "left {left} vs {predicted_left:.0}"
    );
    // The robot is stopped: the counts it reported are the simulator's true registers.
    let truth = truth(&harness);
    assert_eq!(
        truth["left_encoder_counts"].as_u64().unwrap() as f64,
        left,
        "{truth}"
    );
    assert_eq!(
        truth["right_encoder_counts"].as_u64().unwrap() as f64,
        right,
        "{truth}"
    );
}

#[test]
fn yarc_streams_100_clean_frames_at_15_ms_and_queries_a_list() {
    let harness = Harness::new("yarc", Duration::from_secs(90));
    let (_sim, _lines, link) = harness.start_sim(&[]);
    let mut client = python();
    client.arg(python_script("yarc_client.py")).arg(&link);
    let output = harness.run(client);
    assert!(
        output.status.success(),
        "yarc failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    let seen: serde_json::Value = serde_json::from_str(
        text.lines()
            .rfind(|l| l.starts_with('{'))
            .expect("a JSON line"),
    )
    .expect("JSON");
    assert_eq!(seen["frames"], 100, "{seen}");
    let mean = seen["mean_spacing_s"].as_f64().unwrap();
    assert!((mean - 0.015).abs() < 0.002, "mean frame spacing {mean}");
    assert_eq!(seen["query_mode"], 1, "Passive after Start: {seen}");
    assert!(seen["query_voltage_mv"].as_u64().unwrap() > 10_000);
}
