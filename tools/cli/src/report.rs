//! `reckon report FILE… [--out DIR]`: the paper's analysis of a recorded run. Table II (actual
//! distance from the simulator's truth, theoretical = speed × time, measured by the encoders),
//! the trajectory (Fig. 3), the regression of measured on actual distance with R² (Fig. 4),
//! the rejected glitches (Table III) and the heading error over time; SVG and PNG plots and a
//! Markdown summary.

use crate::replay::{decode, read_messages};
use crate::svg::{Chart, Series, png, render};
use anyhow::{Context, bail};
use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::registry;
use reckon_ipc_types::{Create2Sensors, Pose, SimTruth};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// MCAP files of one run, in order.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Where the plots and report.md go.
    #[arg(long, default_value = "reckon-report")]
    out: PathBuf,
}

/// What the analysis reads from a recording (times in s from the first sample).
#[derive(Debug, Default, Clone)]
pub struct Run {
    /// (t, sensors).
    pub sensors: Vec<(f64, Create2Sensors)>,
    /// (t, fused pose).
    pub fused: Vec<(f64, Pose)>,
    /// (t, dead-reckoning pose).
    pub dead_reckoning: Vec<(f64, Pose)>,
    /// (t, simulator truth).
    pub truth: Vec<(f64, SimTruth)>,
}

/// One motion segment: a row of Table II and Table III.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Start and end of the commanded motion [s].
    pub start_s: f64,
    /// End [s].
    pub end_s: f64,
    /// Mean commanded speed [mm/s].
    pub speed_mm_s: f64,
    /// Speed × time [m].
    pub theoretical_m: f64,
    /// Distance by the encoders (dead reckoning) [m].
    pub measured_m: f64,
    /// Distance by the simulator's truth [m], when recorded.
    pub actual_m: Option<f64>,
    /// Fused position error at the end [m], when truth is recorded.
    pub final_error_m: Option<f64>,
    /// Encoder readings rejected in the segment.
    pub glitches: u32,
    /// … beyond the physical bound.
    pub bound: u32,
    /// … inconsistent with the command.
    pub command: u32,
    /// Persistent jumps re-baselined.
    pub rebaselines: u32,
    /// Bad serial frames in the segment.
    pub bad_frames: u64,
}

/// The value of `series` at or just before `t`.
fn at<T: Copy>(series: &[(f64, T)], t: f64) -> Option<T> {
    let index = series.partition_point(|(time, _)| *time <= t);
    series.get(index.checked_sub(1)?).map(|(_, v)| *v)
}

/// Motion segments from the commanded wheel speeds: moving frames joined across pauses
/// shorter than 0.5 s, at least 1 s long. Each ends 1 s after the command stopped (coasting).
pub fn segments(run: &Run) -> Vec<Segment> {
    let mut spans: Vec<(f64, f64)> = Vec::new();
    for (t, s) in &run.sensors {
        if s.requested_left_mm_s == 0 && s.requested_right_mm_s == 0 {
            continue;
        }
        match spans.last_mut() {
            Some((_, end)) if t - *end < 0.5 => *end = *t,
            _ => spans.push((*t, *t)),
        }
    }
    spans.retain(|(a, b)| b - a >= 1.0);
    let mut result = Vec::new();
    for (index, (start, end)) in spans.iter().enumerate() {
        let settle = spans
            .get(index + 1)
            .map_or(end + 1.0, |(next, _)| next.min(end + 1.0));
        let mut theoretical_m = 0.0;
        let mut previous: Option<f64> = None;
        for (t, s) in run.sensors.iter().filter(|(t, _)| t >= start && t <= end) {
            if let Some(p) = previous {
                let mean =
                    (f64::from(s.requested_left_mm_s) + f64::from(s.requested_right_mm_s)) / 2.0;
                theoretical_m += mean.abs() / 1000.0 * (t - p);
            }
            previous = Some(*t);
        }
        let duration = end - start;
        let odometer = |series: &[(f64, Pose)], t: f64| at(series, t).map_or(0.0, |p| p.odometer_m);
        let measured_m =
            odometer(&run.dead_reckoning, settle) - odometer(&run.dead_reckoning, *start);
        let truth_start = at(&run.truth, *start);
        let truth_end = at(&run.truth, settle);
        let actual_m = match (truth_start, truth_end) {
            (Some(a), Some(b)) => Some((b.odometer_mm - a.odometer_mm) / 1000.0),
            _ => None,
        };
        let final_error_m = match (at(&run.fused, settle), truth_end) {
            (Some(pose), Some(truth)) => {
                // Both start at the origin facing +x: compare in the same frame.
                Some((pose.x_m - truth.x_m).hypot(pose.y_m - truth.y_m))
            }
            _ => None,
        };
        let counters = |t: f64| at(&run.fused, t).unwrap_or_default();
        let (a, b) = (counters(*start), counters(settle));
        let frames = |t: f64| at(&run.sensors, t).map_or(0, |s| s.bad_frames);
        result.push(Segment {
            start_s: *start,
            end_s: *end,
            speed_mm_s: if duration > 0.0 {
                theoretical_m * 1000.0 / duration
            } else {
                0.0
            },
            theoretical_m,
            measured_m,
            actual_m,
            final_error_m,
            glitches: b.glitches_rejected.saturating_sub(a.glitches_rejected),
            bound: b.bound_rejections.saturating_sub(a.bound_rejections),
            command: b.command_rejections.saturating_sub(a.command_rejections),
            rebaselines: b.rebaselines.saturating_sub(a.rebaselines),
            bad_frames: frames(settle).saturating_sub(frames(*start)),
        });
    }
    result
}

/// Least-squares line y = a + b·x and its R².
pub fn regression(points: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let r2 = if syy > 0.0 {
        (sxy * sxy) / (sxx * syy)
    } else {
        1.0
    };
    Some((intercept, slope, r2))
}

fn read(args: &ReportArgs) -> anyhow::Result<Run> {
    let mut run = Run::default();
    let messages = read_messages(&args.files)?;
    let first_ns = messages.first().map_or(0, |m| m.1);
    for (topic, log_ns, payload) in &messages {
        let t = log_ns.saturating_sub(first_ns) as f64 * 1e-9;
        match topic.name {
            n if n == registry::CREATE2_SENSORS.name => {
                run.sensors.push((t, decode(payload, topic)?))
            }
            n if n == registry::FUSED_POSE.name => run.fused.push((t, decode(payload, topic)?)),
            n if n == registry::DEAD_RECKONING.name => {
                run.dead_reckoning.push((t, decode(payload, topic)?))
            }
            n if n == registry::SIM_TRUTH.name => run.truth.push((t, decode(payload, topic)?)),
            _ => {}
        }
    }
    for series in [&mut run.fused, &mut run.dead_reckoning] {
        series.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    run.sensors.sort_by(|a, b| a.0.total_cmp(&b.0));
    run.truth.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(run)
}

fn write_chart(dir: &Path, name: &str, chart: &Chart) -> anyhow::Result<()> {
    let svg = render(chart);
    std::fs::write(dir.join(format!("{name}.svg")), &svg)
        .with_context(|| format!("writing {name}.svg"))?;
    std::fs::write(dir.join(format!("{name}.png")), png(&svg)?)
        .with_context(|| format!("writing {name}.png"))?;
    Ok(())
}

fn decimate<T: Copy>(series: &[(f64, T)], every_s: f64) -> Vec<(f64, T)> {
    let mut out: Vec<(f64, T)> = Vec::new();
    for (t, v) in series {
        if out.last().is_none_or(|(last, _)| t - last >= every_s) {
            out.push((*t, *v));
        }
    }
    out
}

pub fn report(args: &ReportArgs) -> anyhow::Result<()> {
    let run = read(args)?;
    if run.sensors.is_empty() || run.dead_reckoning.is_empty() {
        bail!(
            "the recording has no create2/sensors or odometry/dead_reckoning: nothing to analyse"
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let segments = segments(&run);
    let has_truth = !run.truth.is_empty();
    let mut md = String::new();
    let _ = writeln!(md, "# reckon report\n");
    let files: Vec<String> = args
        .files
        .iter()
        .map(|f| format!("`{}`", f.display()))
        .collect();
    let duration = run.sensors.last().map_or(0.0, |(t, _)| *t);
    let _ = writeln!(
        md,
        "Recording: {} — {:.1} s, {} sensor frames, {} fused poses{}.\n",
        files.join(", "),
        duration,
        run.sensors.len(),
        run.fused.len(),
        if has_truth {
            ", with the simulator's ground truth"
        } else {
            " (no ground truth: a real robot)"
        }
    );

    // Table II.
    let _ = writeln!(md, "## Distances (the paper's Table II)\n");
    let _ = writeln!(
        md,
        "| run | start [s] | time [s] | speed [mm/s] | actual [m] | theoretical [m] | measured [m] | measured error | theoretical error | fused end error [m] |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    let percent = |value: f64, reference: Option<f64>| match reference {
        Some(r) if r > 0.0 => format!("{:+.2} %", (value - r) / r * 100.0),
        _ => "–".into(),
    };
    for (index, s) in segments.iter().enumerate() {
        let _ = writeln!(
            md,
            "| {} | {:.1} | {:.1} | {:.0} | {} | {:.3} | {:.3} | {} | {} | {} |",
            index + 1,
            s.start_s,
            s.end_s - s.start_s,
            s.speed_mm_s,
            s.actual_m.map_or("–".into(), |a| format!("{a:.3}")),
            s.theoretical_m,
            s.measured_m,
            percent(s.measured_m, s.actual_m),
            percent(s.theoretical_m, s.actual_m),
            s.final_error_m.map_or("–".into(), |e| format!("{e:.3}")),
        );
    }
    if segments.is_empty() {
        let _ = writeln!(
            md,
            "\n(no commanded motion of 1 s or more in the recording)"
        );
    }

    // Fig. 4: measured against actual (or theoretical) distance.
    let reference_name = if has_truth { "actual" } else { "theoretical" };
    let points: Vec<(f64, f64)> = if segments.len() >= 2 {
        segments
            .iter()
            .map(|s| (s.actual_m.unwrap_or(s.theoretical_m), s.measured_m))
            .collect()
    } else if let Some(s) = segments.first() {
        // One run: the distances along it, every half second.
        let dr0 = at(&run.dead_reckoning, s.start_s).map_or(0.0, |p| p.odometer_m);
        let truth0 = at(&run.truth, s.start_s).map(|t| t.odometer_mm);
        decimate(&run.dead_reckoning, 0.5)
            .into_iter()
            .filter(|(t, _)| *t >= s.start_s && *t <= s.end_s + 1.0)
            .map(|(t, pose)| {
                let reference = match (truth0, at(&run.truth, t)) {
                    (Some(a), Some(b)) => (b.odometer_mm - a) / 1000.0,
                    _ => (t - s.start_s) * s.speed_mm_s / 1000.0,
                };
                (reference, pose.odometer_m - dr0)
            })
            .collect()
    } else {
        Vec::new()
    };
    let _ = writeln!(
        md,
        "\n## Measured against {reference_name} distance (the paper's Fig. 4)\n"
    );
    if let Some((intercept, slope, r2)) = regression(&points) {
        let _ = writeln!(
            md,
            "Least squares over {} points: measured = {intercept:+.4} m + {slope:.5} × {reference_name}, R² = {r2:.6}.\n\n![regression](regression.png)\n",
            points.len()
        );
        let (x0, x1) = points
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        write_chart(
            &args.out,
            "regression",
            &Chart {
                title: format!("Measured vs {reference_name} distance (R² = {r2:.5})"),
                x_label: format!("{reference_name} distance [m]"),
                y_label: "measured by the encoders [m]".into(),
                series: vec![
                    Series {
                        label: "samples".into(),
                        colour: "#1f77b4",
                        points: points.clone(),
                        markers: true,
                    },
                    Series {
                        label: format!("fit: {intercept:+.3} + {slope:.4}·x"),
                        colour: "#d62728",
                        points: vec![(x0, intercept + slope * x0), (x1, intercept + slope * x1)],
                        markers: false,
                    },
                ],
                equal_axes: false,
            },
        )?;
    } else {
        let _ = writeln!(md, "(not enough motion for a regression)\n");
    }

    // Fig. 3: trajectories.
    let path = |series: &[(f64, Pose)]| -> Vec<(f64, f64)> {
        decimate(series, 0.1)
            .iter()
            .map(|(_, p)| (p.x_m, p.y_m))
            .collect()
    };
    let mut trajectories = vec![
        Series {
            label: "fused (EKF)".into(),
            colour: "#d62728",
            points: path(&run.fused),
            markers: false,
        },
        Series {
            label: "dead reckoning".into(),
            colour: "#1f77b4",
            points: path(&run.dead_reckoning),
            markers: false,
        },
    ];
    if has_truth {
        trajectories.push(Series {
            label: "truth (simulator)".into(),
            colour: "#2ca02c",
            points: decimate(&run.truth, 0.1)
                .iter()
                .map(|(_, t)| (t.x_m, t.y_m))
                .collect(),
            markers: false,
        });
    }
    write_chart(
        &args.out,
        "trajectory",
        &Chart {
            title: "Trajectory (the paper's Fig. 3)".into(),
            x_label: "x [m]".into(),
            y_label: "y [m]".into(),
            series: trajectories,
            equal_axes: true,
        },
    )?;
    let _ = writeln!(
        md,
        "## Trajectory (the paper's Fig. 3)\n\n![trajectory](trajectory.png)\n"
    );

    // Table III.
    let _ = writeln!(md, "## Rejected encoder glitches (the paper's Table III)\n");
    let _ = writeln!(
        md,
        "| run | rejected | beyond the physical bound | against the command | persistent (re-baselined) | bad serial frames |\n|---|---|---|---|---|---|"
    );
    for (index, s) in segments.iter().enumerate() {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            index + 1,
            s.glitches,
            s.bound,
            s.command,
            s.rebaselines,
            s.bad_frames
        );
    }
    if let Some((_, last)) = run.fused.last() {
        let _ = writeln!(
            md,
            "\nWhole recording: {} readings rejected, {} re-baselined; compass {} fused, {} rejected.\n",
            last.glitches_rejected, last.rebaselines, last.compass_accepted, last.compass_rejected
        );
    }

    // Heading error.
    if has_truth {
        let error = |series: &[(f64, Pose)]| -> Vec<(f64, f64)> {
            decimate(series, 0.05)
                .iter()
                .filter_map(|(t, p)| {
                    at(&run.truth, *t)
                        .map(|truth| (*t, wrap_angle(p.yaw_rad - truth.yaw_rad).to_degrees()))
                })
                .collect()
        };
        let (fused, dead) = (error(&run.fused), error(&run.dead_reckoning));
        let rms = |e: &[(f64, f64)]| {
            (e.iter().map(|p| p.1 * p.1).sum::<f64>() / e.len().max(1) as f64).sqrt()
        };
        let worst = |e: &[(f64, f64)]| e.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
        let _ = writeln!(
            md,
            "## Heading error against the truth\n\n| estimate | RMS [°] | worst [°] |\n|---|---|---|\n| fused (EKF) | {:.2} | {:.2} |\n| dead reckoning | {:.2} | {:.2} |\n\n![heading error](heading_error.png)\n",
            rms(&fused),
            worst(&fused),
            rms(&dead),
            worst(&dead)
        );
        write_chart(
            &args.out,
            "heading_error",
            &Chart {
                title: "Heading error against the simulator's truth".into(),
                x_label: "time [s]".into(),
                y_label: "error [deg]".into(),
                series: vec![
                    Series {
                        label: "fused (EKF)".into(),
                        colour: "#d62728",
                        points: fused,
                        markers: false,
                    },
                    Series {
                        label: "dead reckoning".into(),
                        colour: "#1f77b4",
                        points: dead,
                        markers: false,
                    },
                ],
                equal_axes: false,
            },
        )?;
    }
    // The EKF's online calibration (E_d, E_b with ±1σ), where the recording has it.
    let calibration: Vec<(f64, Pose)> = decimate(&run.fused, 0.1)
        .into_iter()
        .filter(|(_, p)| p.diameter_ratio > 0.0 && p.wheelbase_scale > 0.0)
        .collect();
    if calibration.len() >= 2 {
        let (first, last) = (calibration[0].1, calibration[calibration.len() - 1].1);
        let sigma = |v: f64| v.max(0.0).sqrt();
        let _ = writeln!(
            md,
            "## Online calibration (EKF)\n\n| state | start | end | ±1σ at the end |\n|---|---|---|---|\n| wheel-diameter ratio E_d | {:.5} | {:.5} | {:.5} |\n| wheelbase scale E_b | {:.4} | {:.4} | {:.4} |\n\n![online calibration](calibration.png)\n",
            first.diameter_ratio,
            last.diameter_ratio,
            sigma(last.diameter_ratio_variance),
            first.wheelbase_scale,
            last.wheelbase_scale,
            sigma(last.wheelbase_scale_variance)
        );
        // Both as per cent off their end values, with the ±1σ band of each.
        let series =
            |label: &str, colour: &'static str, value: fn(&Pose) -> (f64, f64), band: f64| {
                let end = value(&last).0;
                Series {
                    label: label.into(),
                    colour,
                    points: calibration
                        .iter()
                        .map(|(t, p)| {
                            let (v, variance) = value(p);
                            (
                                *t,
                                100.0 * (v / end - 1.0) + band * 100.0 * sigma(variance) / end,
                            )
                        })
                        .collect(),
                    markers: false,
                }
            };
        let ratio = |p: &Pose| (p.diameter_ratio, p.diameter_ratio_variance);
        let base = |p: &Pose| (p.wheelbase_scale, p.wheelbase_scale_variance);
        write_chart(
            &args.out,
            "calibration",
            &Chart {
                title: "Online calibration: E_d and E_b against their final values (±1σ)".into(),
                x_label: "time [s]".into(),
                y_label: "off the final value [%]".into(),
                series: vec![
                    series("E_d (diameter ratio)", "#d62728", ratio, 0.0),
                    series("E_d + 1σ", "#f4a6a6", ratio, 1.0),
                    series("E_d − 1σ", "#f4a6a6", ratio, -1.0),
                    series("E_b (wheelbase scale)", "#1f77b4", base, 0.0),
                    series("E_b + 1σ", "#a6c8f4", base, 1.0),
                    series("E_b − 1σ", "#a6c8f4", base, -1.0),
                ],
                equal_axes: false,
            },
        )?;
    }
    let summary = args.out.join("report.md");
    std::fs::write(&summary, &md).with_context(|| format!("writing {}", summary.display()))?;
    println!("{md}");
    println!("wrote {} and its plots (SVG and PNG)", summary.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_line_has_r2_one() {
        let (a, b, r2) = regression(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]).unwrap();
        assert!((a - 1.0).abs() < 1e-12 && (b - 2.0).abs() < 1e-12 && (r2 - 1.0).abs() < 1e-12);
        assert_eq!(regression(&[(1.0, 1.0)]), None);
    }

    #[test]
    fn motion_is_cut_into_runs_with_their_distances() {
        let mut run = Run::default();
        for i in 0..1000u32 {
            let t = f64::from(i) * 0.015;
            let moving = (1.0..4.0).contains(&t) || (6.0..9.0).contains(&t);
            let speed = if moving { 100 } else { 0 };
            run.sensors.push((
                t,
                Create2Sensors {
                    requested_left_mm_s: speed,
                    requested_right_mm_s: speed,
                    ..Create2Sensors::default()
                },
            ));
            let travelled = run.dead_reckoning.last().map_or(0.0, |(_, p)| p.odometer_m)
                + f64::from(speed) / 1000.0 * 0.015;
            run.dead_reckoning.push((
                t,
                Pose {
                    odometer_m: travelled,
                    ..Pose::default()
                },
            ));
        }
        let segments = segments(&run);
        assert_eq!(segments.len(), 2, "{segments:?}");
        for s in &segments {
            assert!((s.theoretical_m - 0.3).abs() < 0.01, "{s:?}");
            assert!((s.measured_m - 0.3).abs() < 0.01, "{s:?}");
            assert!((s.speed_mm_s - 100.0).abs() < 1.0, "{s:?}");
            assert_eq!(s.actual_m, None);
        }
    }
}
