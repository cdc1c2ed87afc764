//! The calibration benchmarks, offline in the simulator's physics with the estimator and the
//! controller in one loop: UMBmark before and after `umbmark::correct`, the Table I runs on
//! dead reckoning alone before and after, a 360° spin, and the online estimation of E_d and
//! E_b by the EKF (convergence, and what a compass disturbance does to it).

use crate::accuracy::{Conditions, SYSTEMATIC, TABLE_1, run_with};
use crate::rig::{Emi, Rig};
use reckon_heading_controller::square::{Square, Step};
use reckon_ipc_types::{HeadingSetpoint, setpoint_mode};
use reckon_odometry::ekf::{DIAMETER_RATIO, WHEELBASE_SCALE};
use reckon_odometry::estimator::CalibrationPrior;
use reckon_odometry::kinematics::{Calibration, wrap_angle};
use reckon_odometry::umbmark::{self, Recording, RunError, Summary};

/// Side of the online runs' squares [m]: 13 s legs at 75 mm/s, about four turns a minute.
const ONLINE_SIDE_M: f64 = 1.0;

/// UMBmark under `conditions` with the odometry's calibration `model`: `runs` squares of
/// `side_m` each way, steered with the compass; the errors are dead reckoning's. Also the
/// recordings, as `reckon calibrate odometry` keeps them.
fn umbmark_runs(
    conditions: &Conditions,
    model: &Calibration,
    runs: usize,
    side_m: f64,
    seed: u64,
) -> (Summary, Vec<Recording>) {
    let prior = CalibrationPrior {
        calibration: *model,
        ..CalibrationPrior::default()
    };
    let mut rig = Rig::new(conditions, seed, prior, true);
    let mut errors = Vec::new();
    let mut recordings = Vec::new();
    for index in 0..2 * runs {
        let counter_clockwise = index % 2 == 1;
        rig.idle(1.0);
        let (truth, odometry) = (rig.truth(), rig.dead_reckoning());
        rig.recording = Some(vec![rig.last_sample]);
        assert!(
            rig.square(side_m, 200.0, counter_clockwise),
            "a turn timed out"
        );
        rig.idle(1.0);
        let samples = rig.recording.take().unwrap_or_default();
        errors.push(RunError::new(
            counter_clockwise,
            (truth, rig.truth()),
            (odometry, rig.dead_reckoning()),
        ));
        recordings.push(Recording {
            counter_clockwise,
            samples,
            truth_m: umbmark::in_start_frame(truth, rig.truth()),
        });
    }
    (
        umbmark::summarise(&errors).expect("both directions"),
        recordings,
    )
}

/// A 360° spin in place by dead reckoning (four 90° turns, no compass): the truth's rotation
/// error [deg].
fn spin_error_deg(conditions: &Conditions, model: &Calibration, seed: u64) -> f64 {
    let prior = CalibrationPrior {
        calibration: *model,
        sigma: [0.0; 2],
    };
    let mut rig = Rig::new(conditions, seed, prior, false);
    rig.idle(0.5);
    let start = rig.world.yaw_rad;
    let mut heading = rig.fused.yaw_rad;
    for _ in 0..4 {
        heading = wrap_angle(heading + core::f64::consts::FRAC_PI_2);
        rig.controller
            .on_setpoint(&HeadingSetpoint {
                mode: setpoint_mode::TURN_IN_PLACE,
                yaw_rad: heading,
                ..HeadingSetpoint::default()
            })
            .expect("a valid setpoint");
        for _ in 0..(6.0 / 0.015) as usize {
            rig.step();
        }
    }
    rig.idle(0.5);
    (rig.world.yaw_rad - start - core::f64::consts::TAU).to_degrees()
}

/// Online estimation: `seconds` of Test-1-like driving (75 mm/s) with turns — squares of
/// 1 m, alternately counter-clockwise and clockwise — with the compass, from the nominal
/// calibration. Returns the time [s], the estimates (E_d, E_b) and their σ after every step.
fn online(
    conditions: &Conditions,
    seed: u64,
    seconds: f64,
    emi: &[Emi],
) -> Vec<(f64, Calibration, [f64; 2])> {
    let mut rig = Rig::new(conditions, seed, CalibrationPrior::default(), true);
    rig.emi = emi.to_vec();
    rig.steer_by_truth = true;
    let mut trace = Vec::new();
    let end_ns = (seconds * 1e9) as u64;
    let mut square = Square::new(ONLINE_SIDE_M, 75.0, true);
    let mut next_ccw = false;
    while rig.now_ns < end_ns {
        rig.step();
        match square.step(&rig.fused, rig.now_ns) {
            Step::Send(setpoint) => rig
                .controller
                .on_setpoint(&setpoint)
                .expect("a valid setpoint"),
            Step::Wait => {}
            Step::Done | Step::TurnTimedOut => {
                square = Square::new(ONLINE_SIDE_M, 75.0, next_ccw);
                next_ccw = !next_ccw;
            }
        }
        {
            let p = &rig.estimator.ekf.covariance;
            trace.push((
                rig.now_ns as f64 * 1e-9,
                rig.calibration(),
                [
                    p[(DIAMETER_RATIO, DIAMETER_RATIO)].sqrt(),
                    p[(WHEELBASE_SCALE, WHEELBASE_SCALE)].sqrt(),
                ],
            ));
        }
    }
    let p = &rig.estimator.ekf.covariance;
    trace.push((
        seconds,
        rig.calibration(),
        [
            p[(DIAMETER_RATIO, DIAMETER_RATIO)].sqrt(),
            p[(WHEELBASE_SCALE, WHEELBASE_SCALE)].sqrt(),
        ],
    ));
    trace
}

/// The estimate at time `t_s` of a trace.
fn at(trace: &[(f64, Calibration, [f64; 2])], t_s: f64) -> Calibration {
    trace
        .iter()
        .find(|(t, _, _)| *t >= t_s)
        .or(trace.last())
        .map(|(_, c, _)| *c)
        .unwrap_or_default()
}

fn relative_pct(estimate: f64, truth: f64) -> f64 {
    100.0 * (estimate / truth - 1.0)
}

/// The simulator's defaults (`config/sim.toml`): wheels ×1.004 / ×0.996, the wheelbase 3 %
/// wide, a carpet pushing 1 mm per metre towards +y, no random wheel noise; the compass with
/// 2° of noise.
pub const SIMULATOR: Conditions = Conditions {
    diameter_scale: (1.004, 0.996),
    speed_noise: 0.0,
    slip: 0.0,
    glitch_rate: 0.0,
    compass_noise_deg: 2.0,
    wheelbase_scale: 1.03,
    carpet_drift: 0.001,
    carpet_grain_rad: core::f64::consts::FRAC_PI_2,
    ekf_wheel_noise_fraction: 0.005,
};

/// Figures of one set of conditions.
struct Figures {
    text: String,
    /// UMBmark's ratio ≥ 10, every Table I run ≤ 1 %, the spin within 1°.
    offline_met: bool,
    /// Online: E_d ≤ 0.1 %, E_b ≤ 0.5 %, bursts move them < 0.05 %.
    online_met: bool,
}

fn section(title: &str, conditions: &Conditions) -> Figures {
    let truth = conditions.truth();
    let (runs, side_m) = (3, 2.0);
    let nominal = Calibration::NOMINAL;
    let (before, recordings) = umbmark_runs(conditions, &nominal, runs, side_m, 500);
    let formulas = umbmark::correct(&before, side_m, &nominal).expect("a calibration");
    let corrected = umbmark::refine(&recordings, &formulas).expect("a calibration");
    let (after, _) = umbmark_runs(conditions, &corrected, runs, side_m, 600);
    let umbmark_ratio = before.e_max_syst_m / after.e_max_syst_m.max(1e-9);
    let mut offline_met = umbmark_ratio >= 10.0;
    let mut out = format!(
        "### {title}\n\nWheels ×{:.3} / ×{:.3} (E_d = {:.5}), an effective wheelbase ×{:.2} (E_b), a carpet pushing \
{:.0} mm per metre sideways (unseen by the encoders and not calibratable); wheel speed noise {:.0} % per step, slip \
{:.1} %, encoder glitches {:.0} % of readings; compass noise {:.0}°.\n\n\
| UMBmark, {runs} squares of {side_m} m each way | E_d | E_b | centre of gravity cw (x, y) m | ccw (x, y) m | **E_max,syst m** |\n|---|---|---|---|---|---|\n\
| before (nominal) | 1 | 1 | ({:+.4}, {:+.4}) | ({:+.4}, {:+.4}) | **{:.4}** |\n\
| UMBmark's formulas | {:.5} ({:+.3} %) | {:.5} ({:+.3} %) | | | |\n\
| after: the formulas refined on the recorded counts (new squares) | {:.5} ({:+.3} %) | {:.5} ({:+.3} %) | ({:+.4}, {:+.4}) | ({:+.4}, {:+.4}) | **{:.4}** ({umbmark_ratio:.0}× smaller) |\n\n",
        conditions.diameter_scale.0,
        conditions.diameter_scale.1,
        truth.diameter_ratio,
        truth.wheelbase_scale,
        conditions.carpet_drift * 1000.0,
        conditions.speed_noise * 100.0,
        conditions.slip * 100.0,
        conditions.glitch_rate * 100.0,
        conditions.compass_noise_deg,
        before.clockwise_m.0,
        before.clockwise_m.1,
        before.counter_clockwise_m.0,
        before.counter_clockwise_m.1,
        before.e_max_syst_m,
        formulas.diameter_ratio,
        relative_pct(formulas.diameter_ratio, truth.diameter_ratio),
        formulas.wheelbase_scale,
        relative_pct(formulas.wheelbase_scale, truth.wheelbase_scale),
        corrected.diameter_ratio,
        relative_pct(corrected.diameter_ratio, truth.diameter_ratio),
        corrected.wheelbase_scale,
        relative_pct(corrected.wheelbase_scale, truth.wheelbase_scale),
        after.clockwise_m.0,
        after.clockwise_m.1,
        after.counter_clockwise_m.0,
        after.counter_clockwise_m.1,
        after.e_max_syst_m,
    );
    out.push_str("| Table I, dead reckoning only (no compass): final error % of distance | speed mm/s | time s | nominal | **calibrated** | with the true calibration (noise alone) |\n|---|---|---|---|---|---|\n");
    let fixed = |calibration: Calibration| CalibrationPrior {
        calibration,
        sigma: [0.0; 2],
    };
    let pct = |r: &crate::accuracy::RunResult| 100.0 * r.final_error_m[1] / r.actual_m;
    for (index, (speed, seconds)) in TABLE_1.iter().enumerate() {
        let plain = run_with(index, conditions, fixed(nominal), false);
        let calibrated = run_with(index, conditions, fixed(corrected), false);
        let floor = run_with(index, conditions, fixed(truth), false);
        let ok = pct(&calibrated) <= 1.0;
        offline_met &= ok;
        out.push_str(&format!(
            "| Test {} | {speed:.0} | {seconds:.0} | {:.2} | **{:.2}**{} | {:.2} |\n",
            index + 1,
            pct(&plain),
            pct(&calibrated),
            if ok { "" } else { " ✗" },
            pct(&floor),
        ));
    }
    let spin_before = spin_error_deg(conditions, &nominal, 700);
    let spin_after = spin_error_deg(conditions, &corrected, 700);
    offline_met &= spin_after.abs() <= 1.0;
    out.push_str(&format!(
        "\n| 360° spin in place by dead reckoning (four 90° turns, no compass) | truth's rotation error |\n|---|---|\n\
| nominal | {spin_before:+.2}° |\n| **calibrated** | **{spin_after:+.2}°** |\n\n"
    ));
    // Online: five seeds at 60 s; the same runs with three compass disturbances.
    let burst: Vec<Emi> = vec![
        (30_000_000_000, 36_000_000_000, 30f64.to_radians(), 1.25),
        (40_000_000_000, 42_500_000_000, -20f64.to_radians(), 1.05),
        (48_000_000_000, 52_000_000_000, 8f64.to_radians(), 1.02),
    ];
    let (mut worst_d, mut worst_w, mut worst_emi) = (0.0f64, 0.0f64, 0.0f64);
    let mut rows = String::new();
    for seed in 0..5u64 {
        let clean = online(conditions, 800 + seed, 60.0, &[]);
        let disturbed = online(conditions, 800 + seed, 60.0, &burst);
        let (_, last, sigma) = *clean.last().expect("a trace");
        let (_, last_disturbed, _) = *disturbed.last().expect("a trace");
        let d = relative_pct(last.diameter_ratio, truth.diameter_ratio);
        let w = relative_pct(last.wheelbase_scale, truth.wheelbase_scale);
        let apart = relative_pct(last_disturbed.diameter_ratio, last.diameter_ratio)
            .abs()
            .max(relative_pct(last_disturbed.wheelbase_scale, last.wheelbase_scale).abs());
        worst_d = worst_d.max(d.abs());
        worst_w = worst_w.max(w.abs());
        // What each burst did: the estimates from its start to the end of the hold-off after it.
        let holdoff_s = conditions.ekf_params().calibration_holdoff_s;
        let mut moved = 0.0f64;
        for (from, to, _, _) in &burst {
            let a = at(&disturbed, *from as f64 * 1e-9);
            let b = at(&disturbed, *to as f64 * 1e-9 + holdoff_s + 0.1);
            moved = moved
                .max(relative_pct(b.diameter_ratio, a.diameter_ratio).abs())
                .max(relative_pct(b.wheelbase_scale, a.wheelbase_scale).abs());
        }
        worst_emi = worst_emi.max(moved);
        rows.push_str(&format!(
            "| {} | {:.5} ± {:.5} ({d:+.3} %) | {:.4} ± {:.4} ({w:+.3} %) | {moved:.4} % | {apart:.3} % |\n",
            800 + seed,
            last.diameter_ratio,
            sigma[0],
            last.wheelbase_scale,
            sigma[1]
        ));
    }
    let online_met = worst_d <= 0.1 && worst_w <= 0.5 && worst_emi < 0.05;
    out.push_str(&format!(
        "| online, 60 s from nominal (σ 1 % / 5 %), seed | E_d (truth {:.5}) | E_b (truth {:.2}) | a burst moved them | disturbed − undisturbed at 60 s |\n|---|---|---|---|---|\n{rows}\n\
Worst of five seeds: E_d {worst_d:.3} %, E_b {worst_w:.3} %, a burst {worst_emi:.4} %.\n\n",
        truth.diameter_ratio, truth.wheelbase_scale
    ));
    Figures {
        text: out,
        offline_met,
        online_met,
    }
}

/// The Markdown section, and whether every target was met on the simulator's conditions.
pub fn report() -> (String, bool) {
    let simulator = section(
        "The simulator's systematic errors (config/sim.toml)",
        &SIMULATOR,
    );
    let noisy = section(
        "The same with the accuracy benchmark's paper-like random errors",
        &SYSTEMATIC,
    );
    let met = simulator.offline_met && simulator.online_met;
    let text = format!(
        "Offline and deterministic (`reckon-bench calibration`): the simulator's physics, the estimator and the \
controller in one loop, stepped every 15 ms. UMBmark's squares are steered by the fused pose (compass on), at \
200 mm/s; their errors are dead reckoning's against the truth; \"after\" drives new squares (other seeds) with dead \
reckoning on the corrected calibration. The online runs drive Test-1-like at 75 mm/s with turns (squares of 1 m, \
alternately ccw and cw) with the compass, from the nominal calibration; the disturbed runs add three compass \
bursts: +30° with the field 25 % strong for 6 s at 30 s, −20° with the field 5 % strong for 2.5 s at 40 s, +8° with \
the field 2 % strong for 4 s at 48 s. The online runs are steered by the true pose, so that the disturbed and the \
undisturbed run drive the same path and differ only in the compass samples. \"A burst moved them\" is the largest \
change of E_d or E_b from a burst's start to the end of the hold-off after it (the target); the last column is how \
far apart the two runs' estimates are at 60 s: the information the hold-offs cost (about a third of the minute). Targets (on the simulator's conditions): UMBmark 10× smaller, Table I on dead \
reckoning ≤ 1 %, the spin within 1°, online E_d within 0.1 % and E_b within 0.5 % at 60 s, a burst moving them less \
than 0.05 % — met: **{met}** (offline {}, online {}). With the paper-like random errors (offline {}, online {}) the \
noise floor, dead reckoning with the true calibration, is itself above 1 % on some runs: no calibration removes \
random wheel slip.\n\n{}{}",
        simulator.offline_met,
        simulator.online_met,
        noisy.offline_met,
        noisy.online_met,
        simulator.text,
        noisy.text
    );
    (text, met)
}
