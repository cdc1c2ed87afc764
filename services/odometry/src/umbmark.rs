//! Borenstein and Feng's UMBmark ("Measurement and correction of systematic odometry errors
//! in mobile robots", IEEE Trans. Robotics and Automation 12(6), 1996; docs/design-notes.md,
//! "Calibration"): the robot drives squares of side L clockwise and counter-clockwise; the
//! return-position errors (true end − odometry's end, in the start frame) of each direction
//! cluster around a centre of gravity, whose distances from the origin give E_max,syst and
//! whose x coordinates give the two systematic errors:
//!
//! α = (x_cw + x_ccw)/(−4L) (each 90° turn is α short: the wheelbase), β = (x_cw − x_ccw)/(−4L)
//! (each leg curves by β: the diameters), R = (L/2)/sin(β/2), E_d = (R + b/2)/(R − b/2) and
//! E_b = (π/2)/(π/2 − α), both relative to the calibration the odometry ran with.
//!
//! Pure: fed run errors; [`dead_reckon`] replays recorded sensor samples through the
//! estimator with another calibration ("what would the odometry have said"), and [`refine`]
//! uses that to take UMBmark's result the last step, whoever steered the robot.

use crate::ekf::EkfParams;
use crate::estimator::{CalibrationPrior, Estimator};
use crate::glitch::GlitchParams;
use crate::kinematics::Calibration;
use reckon_ipc_types::Create2Sensors;
use reckon_ipc_types::constants::{DIAMETER_RATIO_RANGE, WHEELBASE_SCALE_RANGE};

/// A planar pose (x [m], y [m], yaw [rad]).
pub type Pose2 = (f64, f64, f64);

/// One square's return-position error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunError {
    /// Counter-clockwise (left turns) or clockwise.
    pub counter_clockwise: bool,
    /// True end − odometry's end, x in the start frame (forward) [m].
    pub x_m: f64,
    /// … y (left) [m].
    pub y_m: f64,
}

/// The displacement from `start` to `end` in the frame of `start` (x forward, y left) [m].
pub fn in_start_frame(start: Pose2, end: Pose2) -> (f64, f64) {
    let (dx, dy) = (end.0 - start.0, end.1 - start.1);
    let (sin, cos) = start.2.sin_cos();
    (cos * dx + sin * dy, -sin * dx + cos * dy)
}

impl RunError {
    /// The error of a run from the true start and end poses and the odometry's start and end
    /// poses (each in its own frame: only the displacements in the start frames compare).
    pub fn new(counter_clockwise: bool, truth: (Pose2, Pose2), odometry: (Pose2, Pose2)) -> Self {
        let t = in_start_frame(truth.0, truth.1);
        let o = in_start_frame(odometry.0, odometry.1);
        Self {
            counter_clockwise,
            x_m: t.0 - o.0,
            y_m: t.1 - o.1,
        }
    }
}

/// The clusters of one set of runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Centre of gravity of the clockwise runs' errors (x, y) [m].
    pub clockwise_m: (f64, f64),
    /// … of the counter-clockwise runs [m].
    pub counter_clockwise_m: (f64, f64),
    /// UMBmark's measure of systematic error: max(r_cw, r_ccw) [m].
    pub e_max_syst_m: f64,
    /// Runs in each direction (cw, ccw).
    pub runs: (usize, usize),
}

/// Why no calibration could be computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UmbmarkError {
    /// Runs in one direction are missing.
    MissingDirection,
    /// A value is not finite.
    NotFinite,
    /// The side length is not positive.
    BadSide,
    /// The result is outside the physical ranges: not a calibration problem.
    OutOfRange(Calibration),
}

impl std::fmt::Display for UmbmarkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MissingDirection => write!(
                f,
                "UMBmark needs at least one clockwise and one counter-clockwise run"
            ),
            Self::NotFinite => write!(f, "a run error is not a finite number"),
            Self::BadSide => write!(f, "the square's side must be positive"),
            Self::OutOfRange(c) => write!(
                f,
                "the result (E_d = {:.4}, E_b = {:.4}) is outside E_d {:?} / E_b {:?}: check the wheels, the tyres and the floor before calibrating",
                c.diameter_ratio, c.wheelbase_scale, DIAMETER_RATIO_RANGE, WHEELBASE_SCALE_RANGE
            ),
        }
    }
}

impl std::error::Error for UmbmarkError {}

/// The centres of gravity and E_max,syst of `runs`.
pub fn summarise(runs: &[RunError]) -> Result<Summary, UmbmarkError> {
    if runs
        .iter()
        .any(|r| !(r.x_m.is_finite() && r.y_m.is_finite()))
    {
        return Err(UmbmarkError::NotFinite);
    }
    let centre = |ccw: bool| {
        let (mut x, mut y, mut n) = (0.0, 0.0, 0usize);
        for run in runs.iter().filter(|r| r.counter_clockwise == ccw) {
            x += run.x_m;
            y += run.y_m;
            n += 1;
        }
        (n > 0).then(|| ((x / n as f64, y / n as f64), n))
    };
    let (Some((cw, n_cw)), Some((ccw, n_ccw))) = (centre(false), centre(true)) else {
        return Err(UmbmarkError::MissingDirection);
    };
    Ok(Summary {
        clockwise_m: cw,
        counter_clockwise_m: ccw,
        e_max_syst_m: cw.0.hypot(cw.1).max(ccw.0.hypot(ccw.1)),
        runs: (n_cw, n_ccw),
    })
}

/// UMBmark's two angles [rad] to first order, as Borenstein and Feng give them: α (each turn's
/// shortfall, the wheelbase) and β (each leg's curvature, the diameters).
pub fn first_order_angles(summary: &Summary, side_m: f64) -> (f64, f64) {
    let (x_cw, x_ccw) = (summary.clockwise_m.0, summary.counter_clockwise_m.0);
    (
        (x_cw + x_ccw) / (-4.0 * side_m),
        (x_cw - x_ccw) / (-4.0 * side_m),
    )
}

/// The x errors (cw, ccw) [m] of squares of side `side_m` whose turns each fall α short and
/// whose legs each curve by β, without small-angle approximations: UMBmark's error model.
pub fn model_x_errors(alpha: f64, beta: f64, side_m: f64) -> (f64, f64) {
    let end_x = |turn: f64| {
        let (mut x, mut heading) = (0.0f64, 0.0f64);
        for _ in 0..4 {
            // An arc of length L turning by β: its chord, at the mean heading.
            let chord = if beta.abs() < 1e-12 {
                side_m
            } else {
                2.0 * side_m / beta * (0.5 * beta).sin()
            };
            x += chord * (heading + 0.5 * beta).cos();
            heading += beta + turn;
        }
        x
    };
    let quarter = core::f64::consts::FRAC_PI_2;
    (end_x(-(quarter - alpha)), end_x(quarter - alpha))
}

/// UMBmark's two angles [rad], α (turn shortfall) and β (leg curvature): the first-order
/// formulas refined by Newton's method on [`model_x_errors`], so that errors of several
/// degrees per turn (a wheelbase a few per cent off) are measured as well as small ones.
pub fn angles(summary: &Summary, side_m: f64) -> (f64, f64) {
    let target = (summary.clockwise_m.0, summary.counter_clockwise_m.0);
    let (mut alpha, mut beta) = first_order_angles(summary, side_m);
    for _ in 0..20 {
        let (cw, ccw) = model_x_errors(alpha, beta, side_m);
        let residual = (cw - target.0, ccw - target.1);
        if residual.0.abs().max(residual.1.abs()) < 1e-12 {
            break;
        }
        let h = 1e-7;
        let (cw_a, ccw_a) = model_x_errors(alpha + h, beta, side_m);
        let (cw_b, ccw_b) = model_x_errors(alpha, beta + h, side_m);
        let jacobian = [
            [(cw_a - cw) / h, (cw_b - cw) / h],
            [(ccw_a - ccw) / h, (ccw_b - ccw) / h],
        ];
        let det = jacobian[0][0] * jacobian[1][1] - jacobian[0][1] * jacobian[1][0];
        if !det.is_finite() || det.abs() < 1e-12 {
            break;
        }
        let d_alpha = (jacobian[1][1] * residual.0 - jacobian[0][1] * residual.1) / det;
        let d_beta = (jacobian[0][0] * residual.1 - jacobian[1][0] * residual.0) / det;
        alpha -= d_alpha;
        beta -= d_beta;
        if !(alpha.is_finite() && beta.is_finite()) {
            return first_order_angles(summary, side_m);
        }
    }
    (alpha, beta)
}

/// The corrected calibration: `current` (what the odometry ran with) times UMBmark's E_d and
/// E_b from squares of side `side_m`.
pub fn correct(
    summary: &Summary,
    side_m: f64,
    current: &Calibration,
) -> Result<Calibration, UmbmarkError> {
    if !(side_m.is_finite() && side_m > 0.0) {
        return Err(UmbmarkError::BadSide);
    }
    let (alpha, beta) = angles(summary, side_m);
    let half_pi = core::f64::consts::FRAC_PI_2;
    let e_b = half_pi / (half_pi - alpha);
    let base_m = current.wheelbase_mm() * e_b / 1000.0;
    // E_d = (R + b/2)/(R − b/2) with R = (L/2)/sin(β/2); written without R so that β = 0
    // (no curvature) gives exactly 1.
    let s = (0.5 * beta).sin();
    let e_d = (0.5 * side_m + 0.5 * base_m * s) / (0.5 * side_m - 0.5 * base_m * s);
    let corrected = Calibration {
        diameter_ratio: current.diameter_ratio * e_d,
        wheelbase_scale: current.wheelbase_scale * e_b,
    };
    if !(corrected.diameter_ratio.is_finite() && corrected.wheelbase_scale.is_finite()) {
        return Err(UmbmarkError::NotFinite);
    }
    if corrected.bounded() != corrected {
        return Err(UmbmarkError::OutOfRange(corrected));
    }
    Ok(corrected)
}

/// The dead-reckoning pose after `samples` (the first sets the baseline), through the
/// estimator with `calibration`: where the odometry would have ended with it.
pub fn dead_reckon(samples: &[Create2Sensors], calibration: &Calibration) -> Pose2 {
    let prior = CalibrationPrior {
        calibration: *calibration,
        sigma: [0.0; 2],
    };
    let mut estimator = Estimator::with_prior(
        GlitchParams::default(),
        EkfParams::default().frozen(),
        prior,
    );
    for sample in samples {
        let _ = estimator.on_sensors(sample);
    }
    let dr = estimator.dead_reckoning;
    (dr.x_m, dr.y_m, dr.theta_rad)
}

/// One square's recording: its sensor samples (the first is the baseline, at rest) and the
/// true displacement from its start to its end in the start frame [m].
#[derive(Debug, Clone)]
pub struct Recording {
    /// Counter-clockwise (left turns) or clockwise.
    pub counter_clockwise: bool,
    /// The sensor samples from the start (at rest) to the end (at rest).
    pub samples: Vec<Create2Sensors>,
    /// True end − start in the start frame (x forward, y left) [m].
    pub truth_m: (f64, f64),
}

/// The run errors of `recordings` had the odometry driven with `calibration`.
pub fn replayed_errors(recordings: &[Recording], calibration: &Calibration) -> Vec<RunError> {
    recordings
        .iter()
        .map(|r| {
            let end = dead_reckon(&r.samples, calibration);
            RunError {
                counter_clockwise: r.counter_clockwise,
                x_m: r.truth_m.0 - end.0,
                y_m: r.truth_m.1 - end.1,
            }
        })
        .collect()
}

/// UMBmark's formulas assume the robot is steered by its own odometry; steered by the compass
/// (or by a person) the squares come out differently at second order. With the wheel counts
/// of every run recorded, this refines `initial` (UMBmark's result) by Gauss-Newton on the
/// replayed return errors of all runs, whoever steered: the calibration whose dead reckoning
/// ends where the robot truly ended.
pub fn refine(
    recordings: &[Recording],
    initial: &Calibration,
) -> Result<Calibration, UmbmarkError> {
    let residuals = |c: &Calibration| -> Vec<f64> {
        replayed_errors(recordings, c)
            .iter()
            .flat_map(|e| [e.x_m, e.y_m])
            .collect()
    };
    let mut estimate = *initial;
    for _ in 0..8 {
        let r = residuals(&estimate);
        let steps = [1e-5, 1e-4];
        let columns: Vec<Vec<f64>> = (0..2)
            .map(|k| {
                let mut shifted = estimate;
                if k == 0 {
                    shifted.diameter_ratio += steps[0];
                } else {
                    shifted.wheelbase_scale += steps[1];
                }
                residuals(&shifted)
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (a - b) / steps[k])
                    .collect()
            })
            .collect();
        // Normal equations of the 2-parameter least squares: (JᵀJ) δ = −Jᵀr.
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let (a, b, c) = (
            dot(&columns[0], &columns[0]),
            dot(&columns[0], &columns[1]),
            dot(&columns[1], &columns[1]),
        );
        let (g0, g1) = (dot(&columns[0], &r), dot(&columns[1], &r));
        let det = a * c - b * b;
        if !det.is_finite() || det.abs() < 1e-18 {
            break;
        }
        let d0 = -(c * g0 - b * g1) / det;
        let d1 = -(a * g1 - b * g0) / det;
        estimate.diameter_ratio += d0;
        estimate.wheelbase_scale += d1;
        if !(estimate.diameter_ratio.is_finite() && estimate.wheelbase_scale.is_finite()) {
            return Err(UmbmarkError::NotFinite);
        }
        if estimate.bounded() != estimate {
            return Err(UmbmarkError::OutOfRange(estimate));
        }
        if d0.abs() < 1e-7 && d1.abs() < 1e-6 {
            break;
        }
    }
    Ok(estimate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::DeadReckoning;

    /// A robot with true systematic errors `truth`, driven around a square by its odometry
    /// (calibration `model`): the true end pose [m, m, rad]. Exact arcs, 1 mm steps.
    fn square(truth: &Calibration, model: &Calibration, side_m: f64, ccw: bool) -> Pose2 {
        let (true_left, true_right) = truth.wheel_factors();
        let (model_left, model_right) = model.wheel_factors();
        let mut actual = DeadReckoning::default();
        let mut believed = DeadReckoning::default();
        // Each wheel turns so the model's corrected travel is what it wants; the floor sees
        // the wheel's true travel (truth's factors are the true diameter scales) over the
        // true wheelbase.
        let floor = Calibration {
            diameter_ratio: 1.0,
            wheelbase_scale: truth.wheelbase_scale,
        };
        let mut drive = |left_mm: f64, right_mm: f64, actual: &mut DeadReckoning| {
            let (l, r) = (left_mm / model_left, right_mm / model_right);
            believed.step(model, l, r);
            actual.step(&floor, l * true_left, r * true_right);
        };
        let turn = if ccw { 1.0 } else { -1.0 };
        for _ in 0..4 {
            let steps = (side_m * 1000.0) as usize;
            for _ in 0..steps {
                drive(1.0, 1.0, &mut actual);
            }
            // Turn 90° by the model: each wheel travels a quarter of the model's circle.
            let rim_mm = core::f64::consts::FRAC_PI_2 * model.wheelbase_mm() / 2.0;
            for _ in 0..1000 {
                drive(-turn * rim_mm / 1000.0, turn * rim_mm / 1000.0, &mut actual);
            }
        }
        (actual.x_m, actual.y_m, actual.theta_rad)
    }

    fn runs(truth: &Calibration, model: &Calibration, side_m: f64) -> Vec<RunError> {
        [false, true]
            .into_iter()
            .map(|ccw| {
                let end = square(truth, model, side_m, ccw);
                // The odometry believes it came back to the start exactly.
                RunError::new(
                    ccw,
                    ((0.0, 0.0, 0.0), end),
                    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                )
            })
            .collect()
    }

    #[test]
    fn the_formulas_recover_the_systematic_errors_of_a_simulated_robot() {
        let truth = Calibration {
            diameter_ratio: 0.996 / 1.004,
            wheelbase_scale: 1.03,
        };
        let side_m = 2.0;
        let before = summarise(&runs(&truth, &Calibration::NOMINAL, side_m)).unwrap();
        let first = correct(&before, side_m, &Calibration::NOMINAL).unwrap();
        assert!(
            (first.diameter_ratio / truth.diameter_ratio - 1.0).abs() < 5e-4,
            "{first:?}"
        );
        assert!(
            (first.wheelbase_scale / truth.wheelbase_scale - 1.0).abs() < 5e-3,
            "{first:?}"
        );
        let after = summarise(&runs(&truth, &first, side_m)).unwrap();
        assert!(
            after.e_max_syst_m * 10.0 < before.e_max_syst_m,
            "{before:?} → {after:?}"
        );
        // A second iteration from the corrected odometry converges further.
        let second = correct(&after, side_m, &first).unwrap();
        assert!(
            (second.wheelbase_scale / truth.wheelbase_scale - 1.0).abs() < 1e-3,
            "{second:?}"
        );
    }

    #[test]
    fn a_perfect_robot_needs_no_correction_and_bad_input_is_refused() {
        let summary = summarise(&runs(&Calibration::NOMINAL, &Calibration::NOMINAL, 1.0)).unwrap();
        assert!(summary.e_max_syst_m < 1e-6, "{summary:?}");
        let same = correct(&summary, 1.0, &Calibration::NOMINAL).unwrap();
        assert!(
            (same.diameter_ratio - 1.0).abs() < 1e-6 && (same.wheelbase_scale - 1.0).abs() < 1e-6
        );
        let one_way = [RunError {
            counter_clockwise: true,
            x_m: 0.1,
            y_m: 0.0,
        }];
        assert_eq!(summarise(&one_way), Err(UmbmarkError::MissingDirection));
        let nan = [
            RunError {
                counter_clockwise: true,
                x_m: f64::NAN,
                y_m: 0.0,
            },
            RunError {
                counter_clockwise: false,
                x_m: 0.0,
                y_m: 0.0,
            },
        ];
        assert_eq!(summarise(&nan), Err(UmbmarkError::NotFinite));
        assert_eq!(
            correct(&summary, 0.0, &Calibration::NOMINAL),
            Err(UmbmarkError::BadSide)
        );
        // Errors as large as the square's side are no calibration.
        let wild = summarise(&[
            RunError {
                counter_clockwise: true,
                x_m: -0.5,
                y_m: 0.0,
            },
            RunError {
                counter_clockwise: false,
                x_m: -0.5,
                y_m: 0.0,
            },
        ])
        .unwrap();
        assert!(matches!(
            correct(&wild, 1.0, &Calibration::NOMINAL),
            Err(UmbmarkError::OutOfRange(_))
        ));
    }

    #[test]
    fn the_error_model_agrees_with_the_first_order_formulas_for_small_errors() {
        let (alpha, beta) = (0.002, -0.003);
        let (cw, ccw) = model_x_errors(alpha, beta, 4.0);
        // x_cw = −2L(α + β), x_ccw = −2L(α − β) to first order.
        assert!((cw + 8.0 * (alpha + beta)).abs() < 1e-3, "{cw}");
        assert!((ccw + 8.0 * (alpha - beta)).abs() < 1e-3, "{ccw}");
    }

    #[test]
    fn errors_are_taken_in_each_start_frame() {
        // The truth starts facing +y, the odometry facing +x: both drove 1 m forward and the
        // truth 0.1 m further left.
        let error = RunError::new(
            true,
            (
                (1.0, 1.0, core::f64::consts::FRAC_PI_2),
                (0.9, 2.0, core::f64::consts::FRAC_PI_2),
            ),
            ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
        );
        assert!(
            error.x_m.abs() < 1e-12 && (error.y_m - 0.1).abs() < 1e-12,
            "{error:?}"
        );
    }
}
