//! `reckon doctor`: builds alike, stale shared memory of a SIGKILLed process found and
//! removed, configurations validated.

use reckon_tests::{Harness, wait_until};
use std::time::Duration;

#[test]
fn doctor_checks_binaries_finds_and_cleans_stale_memory_and_validates_configs() {
    let harness = Harness::new("doctor", Duration::from_secs(60));
    let (ok, stdout, stderr) = harness.reckon(&["doctor", "--json"]);
    assert!(ok, "{stdout}{stderr}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let checks = report["checks"].as_array().unwrap();
    let binaries: Vec<_> = checks
        .iter()
        .filter(|c| c["check"].as_str().unwrap().starts_with("binary "))
        .collect();
    // reckond, the simulator and the seven services (every binary of a stack but reckon).
    assert_eq!(binaries.len(), 9, "{stdout}");
    assert!(binaries.iter().all(|c| c["verdict"] == "ok"), "{stdout}");

    // A SIGKILLed simulator leaves its node behind.
    let (sim, _lines, _) = harness.start_sim(&[]);
    harness.signal(sim, nix::sys::signal::Signal::SIGKILL);
    harness.wait_exit(sim, Duration::from_secs(5));
    let mut text = String::new();
    assert!(wait_until(Duration::from_secs(5), || {
        let (_, stdout, _) = harness.reckon(&["doctor"]);
        text = stdout;
        text.contains("dead process")
    }));
    assert!(text.contains("simulator (pid"), "{text}");
    let (ok, cleaned, stderr) = harness.reckon(&["doctor", "--clean"]);
    assert!(ok, "{cleaned}{stderr}");
    assert!(
        cleaned.contains("removed the resources of 1 dead process"),
        "{cleaned}"
    );
    let (ok, after, _) = harness.reckon(&["doctor"]);
    assert!(
        ok && after.contains("no dead process left resources behind"),
        "{after}"
    );

    // A bad configuration fails the doctor with file, line and key.
    let bad = harness.write_file(
        "bad.toml",
        "[services.a]\ncommand = \"x\"\n\n[compass]\nrate_hz = 60\n",
    );
    let (ok, stdout, stderr) = harness.reckon(&["doctor", "--config", &bad.display().to_string()]);
    assert!(!ok, "{stdout}");
    assert!(
        stdout.contains("bad.toml:5") && stdout.contains("compass.rate_hz"),
        "{stdout}"
    );
    assert!(stderr.contains("check(s) failed"), "{stderr}");
}
