//! The shipped systemd unit, scored by `systemd-analyze security --offline=true`: an exposure
//! of 2.5 or less, and every setting it still flags explained in a comment of the unit.

use std::path::Path;
use std::process::Command;

#[test]
fn the_shipped_unit_is_hardened_and_explains_what_it_leaves_open() {
    let unit = Path::new(env!("CARGO_MANIFEST_DIR")).join("../daemon/reckond.service");
    let output = match Command::new("systemd-analyze")
        .args(["security", "--offline=true", "--no-pager"])
        .arg(&unit)
        .output()
    {
        Ok(output) => output,
        Err(error) => {
            eprintln!("SKIP: systemd-analyze is not available here ({error})");
            return;
        }
    };
    let report = String::from_utf8_lossy(&output.stdout).to_string();
    let exposure: f64 = report
        .lines()
        .find_map(|line| line.split_once("Overall exposure level for reckond.service:"))
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| {
            panic!(
                "no exposure in the report:\n{report}\n{}",
                String::from_utf8_lossy(&output.stderr)
            )
        });
    assert!(exposure <= 2.5, "exposure {exposure} > 2.5:\n{report}");

    let text = std::fs::read_to_string(&unit).unwrap();
    let comments: Vec<&str> = text.lines().filter(|l| l.starts_with('#')).collect();
    let mut unexplained = Vec::new();
    for line in report.lines().filter(|l| l.starts_with('✗')) {
        let setting = line
            .trim_start_matches('✗')
            .split_whitespace()
            .next()
            .unwrap_or_default();
        // "RestrictAddressFamilies=~AF_UNIX", "RootDirectory=/RootImage=": the first name.
        let name = setting.split('=').next().unwrap_or_default();
        if !comments.iter().any(|c| c.contains(&format!("{name}="))) {
            unexplained.push(setting.to_string());
        }
    }
    assert!(
        unexplained.is_empty(),
        "flagged but not explained in a comment of the unit: {unexplained:?}"
    );
    // The directories the stack's paths rely on, and the realtime limit.
    for needed in [
        "RuntimeDirectory=reckon",
        "StateDirectory=reckon",
        "LogsDirectory=reckon",
        "UMask=0027",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "CapabilityBoundingSet=\n",
        "DevicePolicy=closed",
        "LimitRTPRIO=",
    ] {
        assert!(text.contains(needed), "the unit lacks {needed:?}");
    }
}
