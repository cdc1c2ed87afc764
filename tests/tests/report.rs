//! `reckon report` of a simulated Table I Test 1 run (75 mm/s for 65 s through the
//! controller): Table II, the regression, Table III, the heading error, SVG and PNG plots.

use reckon_tests::Harness;
use std::time::Duration;

#[test]
fn a_report_of_table_i_test_1_is_produced() {
    let harness = Harness::new("report", Duration::from_secs(200));
    let (daemon, _config) = harness.start_shipped_stack(true);
    let (ok, stdout, stderr) = harness.reckon(&["mission", "table1", "--test", "1"]);
    assert!(ok, "{stdout}{stderr}");
    let (ok, _, stderr) = harness.reckon(&["down"]);
    assert!(ok, "{stderr}");
    assert!(harness.wait_exit(daemon, Duration::from_secs(20)).is_some());

    let files = harness.recordings();
    let out = harness.dir.join("report");
    let mut args = vec!["report".to_string()];
    args.extend(files);
    args.extend(["--out".into(), out.display().to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, stdout, stderr) = harness.reckon(&args);
    assert!(ok, "{stdout}{stderr}");
    assert!(stderr.contains("reading "), "progress is shown: {stderr}");

    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    eprintln!("{md}");
    // One run of 65 s at 75 mm/s: theoretical 4.875 m; the Create's 28.5 mm/s speed steps make
    // the robot go faster, which the encoders and the truth both see.
    let row = md
        .lines()
        .find(|l| l.starts_with("| 1 | "))
        .expect("a Table II row");
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    let number = |i: usize| cells[i].parse::<f64>().unwrap();
    assert!((number(3) - 65.0).abs() < 1.0, "time: {row}");
    assert!((number(6) - 4.875).abs() < 0.1, "theoretical: {row}");
    let (actual, measured) = (number(5), number(7));
    assert!(
        actual > 4.0 && (measured - actual).abs() / actual < 0.01,
        "{row}"
    );
    assert!(md.contains("R² = "), "regression: {md}");
    assert!(md.contains("the paper's Table III"), "{md}");
    let fused_rms: f64 = md
        .lines()
        .find(|l| l.starts_with("| fused (EKF) |"))
        .and_then(|l| l.split('|').nth(2))
        .and_then(|c| c.trim().parse().ok())
        .expect("heading error row");
    assert!(fused_rms < 1.0, "fused heading RMS {fused_rms}°");
    for plot in ["trajectory", "regression", "heading_error"] {
        let svg = std::fs::read_to_string(out.join(format!("{plot}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("<polyline"),
            "{plot}.svg"
        );
        let png = std::fs::read(out.join(format!("{plot}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{plot}.png");
    }

    // Not MCAP: a one-line reason.
    let bogus = harness.write_file("bogus.mcap", "not mcap");
    let (ok, _, stderr) = harness.reckon(&["report", &bogus.display().to_string()]);
    assert!(!ok);
    assert!(stderr.contains("not a readable MCAP recording"), "{stderr}");
}
