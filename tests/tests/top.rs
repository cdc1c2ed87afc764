//! `reckon top` on a pseudo-terminal (rendered by pyte, a VT100 emulator, from PyPI): the
//! screen shows every service and a pose that changes while the robot drives; q quits.

use reckon_tests::{Harness, bin, python, python_script};
use std::time::Duration;

#[test]
fn top_shows_the_services_and_a_changing_pose_and_quits_on_q() {
    let harness = Harness::new("top", Duration::from_secs(90));
    harness.start_shipped_stack(true);
    let mut drive = harness.command("reckon");
    drive.args(["drive", "--heading", "0", "--speed", "200", "--time", "10"]);
    harness.spawn(drive);

    let mut screen = python();
    screen
        .arg(python_script("top_screen.py"))
        .args(["3", "5.5"])
        .arg(bin("reckon"))
        .args(["top", "--period-ms", "250"])
        .env("RECKON_PREFIX", &harness.prefix);
    let output = harness.run(screen);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("screenshots as JSON");
    let shot = |i: usize| -> String {
        report["shots"][i]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l.as_str().unwrap().trim_end().to_string())
            .collect::<Vec<_>>()
            .join("\n")
    };
    let (first, second) = (shot(0), shot(1));
    eprintln!("{second}");
    for service in [
        "simulator",
        "serial-driver",
        "compass-driver",
        "odometry",
        "heading-controller",
        "logger",
    ] {
        assert!(second.contains(service), "{service} on screen:\n{second}");
    }
    assert!(second.contains("running"), "{second}");
    assert!(second.contains("create2/sensors"), "{second}");
    let pose = |screen: &str| {
        screen
            .lines()
            .find(|l| l.contains("pose  x"))
            .map(str::to_string)
            .unwrap_or_default()
    };
    assert!(!pose(&first).is_empty(), "a pose line:\n{first}");
    assert_ne!(
        pose(&first),
        pose(&second),
        "the pose changes while driving"
    );
    assert_eq!(report["status"], 0, "q quits cleanly: {report}");
}
