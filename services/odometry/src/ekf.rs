//! EKF over (x, y, θ, E_d, E_b): the accepted wheel increments are the motion input, corrected by
//! the filter's own calibration states (the wheel-diameter ratio E_d and the effective-wheelbase
//! scale E_b, slowly varying, docs/design-notes.md "Calibration"); the compass heading is a
//! 1-dof update with a wrapped innovation, a field-strength pre-check, an innovation gate and a
//! heading reset after a lock-out. The calibration states learn only from compass samples that
//! pass a stricter gate and field check, and stay within their ranges. Fixed-size nalgebra
//! matrices: no allocation per step.

use crate::kinematics::{Calibration, arc_step, wrap_angle};
use nalgebra::{Matrix1, SMatrix, SVector};
use reckon_ipc_types::constants::MM_PER_COUNT;

/// Number of states: x, y, θ, E_d, E_b.
pub const STATES: usize = 5;
/// Index of the wheel-diameter ratio E_d in the state.
pub const DIAMETER_RATIO: usize = 3;
/// Index of the effective-wheelbase scale E_b in the state.
pub const WHEELBASE_SCALE: usize = 4;

/// The state vector.
pub type State = SVector<f64, STATES>;
/// Its covariance.
pub type Covariance = SMatrix<f64, STATES, STATES>;

/// Noise and gate settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfParams {
    /// Wheel travel noise, proportional part (k).
    pub wheel_noise_fraction: f64,
    /// Wheel travel noise, floor per step [counts] (small: the counter's quantisation does not
    /// accumulate, the counts are cumulative).
    pub wheel_noise_counts: f64,
    /// Heading random walk for what the model leaves out (floor texture, carpet) [rad²/s].
    pub yaw_process_rad2_per_s: f64,
    /// Compass innovation gate [σ].
    pub gate_sigma: f64,
    /// Accept the compass only while the horizontal field is within this fraction of the
    /// calibration's reference.
    pub field_tolerance: f64,
    /// After this long of gate rejections with a healthy field, reset the heading [s].
    pub reset_after_s: f64,
    /// Compass variance when a sample gives none [rad²].
    pub default_compass_variance_rad2: f64,
    /// Random walk of E_d and of E_b [1/s] (their standard deviations grow by the square root
    /// of this per second); 0 freezes them.
    pub calibration_process_per_s: [f64; 2],
    /// The calibration states learn only from compass samples within this gate [σ] …
    pub calibration_gate_sigma: f64,
    /// … whose field is within this fraction of the reference, …
    pub calibration_field_tolerance: f64,
    /// … and not for this long after a field outside it or this many samples in a row outside
    /// the gate (a disturbance that comes and goes pulls the heading both ways; the
    /// calibration sits it out, the pose still follows the compass) [s].
    pub calibration_holdoff_s: f64,
    /// Samples in a row outside the calibration's gate that start a hold-off (one alone is
    /// noise: 4.6 % of samples fall outside 2σ).
    pub calibration_outliers_in_row: u8,
}

impl Default for EkfParams {
    fn default() -> Self {
        Self {
            wheel_noise_fraction: 0.02,
            wheel_noise_counts: 0.01,
            yaw_process_rad2_per_s: (0.05f64).to_radians().powi(2),
            gate_sigma: 3.0,
            field_tolerance: 0.15,
            reset_after_s: 5.0,
            default_compass_variance_rad2: (4.0f64).to_radians().powi(2),
            calibration_process_per_s: [1e-5f64.powi(2), 3e-5f64.powi(2)],
            calibration_gate_sigma: 2.0,
            calibration_field_tolerance: 0.05,
            calibration_holdoff_s: 5.0,
            calibration_outliers_in_row: 3,
        }
    }
}

impl EkfParams {
    /// These settings with the calibration states frozen (no online estimation).
    pub fn frozen(self) -> Self {
        Self {
            calibration_process_per_s: [0.0; 2],
            ..self
        }
    }

    /// True when the calibration states learn.
    pub fn learns(&self) -> bool {
        self.calibration_process_per_s.iter().any(|q| *q > 0.0)
    }
}

/// What a compass sample did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CompassOutcome {
    /// Fused: innovation [rad] and NIS.
    Accepted { innovation_rad: f64, nis: f64 },
    /// Rejected: the field strength is off (disturbance).
    FieldDisturbed,
    /// Rejected: flagged invalid by the driver.
    Invalid,
    /// Rejected by the innovation gate.
    Gated { innovation_rad: f64, nis: f64 },
    /// The gate had locked out: the heading was reset to the compass.
    Reset { innovation_rad: f64 },
    /// Numerics: the innovation covariance was not positive definite.
    NotPositiveDefinite,
}

/// The filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ekf {
    /// State (x [m], y [m], θ [rad] not wrapped, E_d, E_b).
    pub state: State,
    /// Covariance.
    pub covariance: Covariance,
    /// Since when samples with a healthy field have been gated out [ns].
    pub gated_since_ns: Option<u64>,
    /// The calibration states learn again from this time on [ns].
    pub learn_after_ns: u64,
    /// Compass samples in a row outside the calibration's gate.
    pub outliers_in_row: u8,
    /// A hold-off is running (see [`EkfParams::calibration_holdoff_s`]).
    pub holding_off: bool,
}

impl Default for Ekf {
    fn default() -> Self {
        Self::new(&Calibration::NOMINAL, [0.0; 2])
    }
}

impl Ekf {
    /// A filter at the origin with `calibration` known to within `sigma` (E_d, E_b).
    pub fn new(calibration: &Calibration, sigma: [f64; 2]) -> Self {
        let mut state = State::zeros();
        state[DIAMETER_RATIO] = calibration.diameter_ratio;
        state[WHEELBASE_SCALE] = calibration.wheelbase_scale;
        let mut diagonal = SVector::<f64, STATES>::from_element(1e-6);
        diagonal[DIAMETER_RATIO] = sigma[0] * sigma[0];
        diagonal[WHEELBASE_SCALE] = sigma[1] * sigma[1];
        Self {
            state,
            covariance: Covariance::from_diagonal(&diagonal),
            gated_since_ns: None,
            learn_after_ns: 0,
            outliers_in_row: 0,
            holding_off: false,
        }
    }

    /// The calibration the filter drives with now.
    pub fn calibration(&self) -> Calibration {
        Calibration {
            diameter_ratio: self.state[DIAMETER_RATIO],
            wheelbase_scale: self.state[WHEELBASE_SCALE],
        }
    }

    /// Restarts the calibration states at `calibration` with standard deviations `sigma`,
    /// uncorrelated with the pose.
    pub fn reset_calibration(&mut self, calibration: &Calibration, sigma: [f64; 2]) {
        self.state[DIAMETER_RATIO] = calibration.diameter_ratio;
        self.state[WHEELBASE_SCALE] = calibration.wheelbase_scale;
        for (index, s) in [(DIAMETER_RATIO, sigma[0]), (WHEELBASE_SCALE, sigma[1])] {
            for other in 0..STATES {
                self.covariance[(index, other)] = 0.0;
                self.covariance[(other, index)] = 0.0;
            }
            self.covariance[(index, index)] = s * s;
        }
    }

    /// Predicts with measured wheel travels [mm] over `dt_s`.
    pub fn predict(&mut self, params: &EkfParams, left_mm: f64, right_mm: f64, dt_s: f64) {
        let calibration = self.calibration();
        let (d, w) = (calibration.diameter_ratio, calibration.wheelbase_scale);
        let (c_left, c_right) = calibration.wheel_factors();
        let (ds, dtheta) = calibration.motion(left_mm, right_mm);
        let theta = self.state[2];
        let mid = theta + 0.5 * dtheta;
        let (x, y, new_theta) = arc_step(self.state[0], self.state[1], theta, ds, dtheta);
        let (ds_m, left_m, right_m) = (ds / 1000.0, left_mm / 1000.0, right_mm / 1000.0);
        let base_m = calibration.wheelbase_mm() / 1000.0;
        let (sin, cos) = mid.sin_cos();
        // (x, y, θ) by (ds, Δθ) at the midpoint heading.
        let by_motion = |dds: f64, ddtheta: f64| {
            [
                cos * dds - 0.5 * ds_m * sin * ddtheta,
                sin * dds + 0.5 * ds_m * cos * ddtheta,
                ddtheta,
            ]
        };
        let squared = (d + 1.0) * (d + 1.0);
        let by_ratio = by_motion(
            (right_m - left_m) / squared,
            2.0 * (right_m + left_m) / (squared * base_m),
        );
        let by_scale = by_motion(0.0, -dtheta / w);
        let by_left = by_motion(0.5 * c_left, -c_left / base_m);
        let by_right = by_motion(0.5 * c_right, c_right / base_m);
        let mut f = Covariance::identity();
        f[(0, 2)] = -ds_m * sin;
        f[(1, 2)] = ds_m * cos;
        let mut g = SMatrix::<f64, STATES, 2>::zeros();
        for row in 0..3 {
            f[(row, DIAMETER_RATIO)] = by_ratio[row];
            f[(row, WHEELBASE_SCALE)] = by_scale[row];
            g[(row, 0)] = by_left[row];
            g[(row, 1)] = by_right[row];
        }
        let floor_m = params.wheel_noise_counts * MM_PER_COUNT / 1000.0;
        let sigma_l = params.wheel_noise_fraction * left_m.abs() + floor_m;
        let sigma_r = params.wheel_noise_fraction * right_m.abs() + floor_m;
        let q_wheels = SMatrix::<f64, 2, 2>::new(sigma_l * sigma_l, 0.0, 0.0, sigma_r * sigma_r);
        let dt = dt_s.max(0.0);
        let mut q = Covariance::zeros();
        q[(2, 2)] = params.yaw_process_rad2_per_s * dt;
        q[(DIAMETER_RATIO, DIAMETER_RATIO)] = params.calibration_process_per_s[0] * dt;
        q[(WHEELBASE_SCALE, WHEELBASE_SCALE)] = params.calibration_process_per_s[1] * dt;
        self.covariance = f * self.covariance * f.transpose() + g * q_wheels * g.transpose() + q;
        self.covariance = 0.5 * (self.covariance + self.covariance.transpose());
        self.state[0] = x;
        self.state[1] = y;
        self.state[2] = new_theta;
    }

    /// Fuses a compass yaw [rad] with variance [rad²], after the field and validity checks.
    pub fn update_compass(
        &mut self,
        params: &EkfParams,
        yaw_rad: f64,
        variance_rad2: f64,
        field_norm_ratio: f64,
        valid: bool,
        now_ns: u64,
    ) -> CompassOutcome {
        let field_off = !field_norm_ratio.is_finite()
            || (field_norm_ratio - 1.0).abs() > params.field_tolerance;
        let suspicious = !field_norm_ratio.is_finite()
            || (field_norm_ratio != 0.0
                && (field_norm_ratio - 1.0).abs() > params.calibration_field_tolerance);
        if suspicious {
            self.hold_off_learning(params, now_ns);
        }
        // A measured field off its reference is the more telling reason (0 = not measured).
        if field_off && field_norm_ratio > 0.0 {
            return CompassOutcome::FieldDisturbed;
        }
        if !valid || !yaw_rad.is_finite() {
            return CompassOutcome::Invalid;
        }
        if field_off {
            return CompassOutcome::FieldDisturbed;
        }
        let r = if variance_rad2 > 0.0 && variance_rad2.is_finite() {
            variance_rad2
        } else {
            params.default_compass_variance_rad2
        };
        if self.holding_off && now_ns >= self.learn_after_ns {
            // The compass has been healthy for a whole hold-off: re-anchor the heading to it
            // before the calibration learns again. A disturbance the gate let through pulled the
            // heading slowly (the odometry is trusted more than one sample) and it would drift
            // back as slowly: learning from that return would drag E_d and E_b. So the heading
            // forgets its correlation with everything and takes the next samples' word.
            self.holding_off = false;
            for i in 0..STATES {
                if i != 2 {
                    self.covariance[(i, 2)] = 0.0;
                    self.covariance[(2, i)] = 0.0;
                }
            }
            self.covariance[(2, 2)] = self.covariance[(2, 2)].max(r);
        }
        let innovation = wrap_angle(yaw_rad - self.state[2]);
        let s = Matrix1::new(self.covariance[(2, 2)] + r);
        let Some(cholesky) = s.cholesky() else {
            return CompassOutcome::NotPositiveDefinite;
        };
        let nis = innovation * cholesky.solve(&Matrix1::new(innovation))[(0, 0)];
        let outlier = nis > params.calibration_gate_sigma * params.calibration_gate_sigma;
        self.outliers_in_row = if outlier {
            self.outliers_in_row.saturating_add(1)
        } else {
            0
        };
        if self.outliers_in_row >= params.calibration_outliers_in_row {
            self.hold_off_learning(params, now_ns);
        }
        if nis > params.gate_sigma * params.gate_sigma {
            let since = *self.gated_since_ns.get_or_insert(now_ns);
            if now_ns.saturating_sub(since) as f64 * 1e-9 >= params.reset_after_s {
                // Lock-out: the field is healthy but the gate has refused the compass for
                // seconds; the estimate, not the compass, has drifted. Take the compass heading.
                self.state[2] += innovation;
                let mut covariance = self.covariance;
                for i in 0..STATES {
                    covariance[(i, 2)] = 0.0;
                    covariance[(2, i)] = 0.0;
                }
                covariance[(2, 2)] = r;
                self.covariance = covariance;
                self.gated_since_ns = None;
                return CompassOutcome::Reset {
                    innovation_rad: innovation,
                };
            }
            return CompassOutcome::Gated {
                innovation_rad: innovation,
                nis,
            };
        }
        self.gated_since_ns = None;
        // K = P Hᵀ S⁻¹ with H = (0 0 1 0 0). A sample outside the calibration's stricter gate
        // updates the pose only (its gain rows of E_d, E_b are zero); the Joseph form keeps P
        // right for any gain.
        let mut k: SVector<f64, STATES> = self.covariance.column(2) * cholesky.inverse()[(0, 0)];
        if outlier || now_ns < self.learn_after_ns {
            k[DIAMETER_RATIO] = 0.0;
            k[WHEELBASE_SCALE] = 0.0;
        }
        self.state += k * innovation;
        let mut i_kh = Covariance::identity();
        for row in 0..STATES {
            i_kh[(row, 2)] -= k[row];
        }
        self.covariance = i_kh * self.covariance * i_kh.transpose() + k * r * k.transpose();
        self.covariance = 0.5 * (self.covariance + self.covariance.transpose());
        self.bound_calibration();
        CompassOutcome::Accepted {
            innovation_rad: innovation,
            nis,
        }
    }

    fn hold_off_learning(&mut self, params: &EkfParams, now_ns: u64) {
        let holdoff_ns = (params.calibration_holdoff_s.max(0.0) * 1e9) as u64;
        self.learn_after_ns = self.learn_after_ns.max(now_ns.saturating_add(holdoff_ns));
        self.holding_off = true;
    }

    /// Keeps E_d and E_b within their ranges (a non-finite value becomes nominal).
    pub fn bound_calibration(&mut self) {
        let bounded = self.calibration().bounded();
        self.state[DIAMETER_RATIO] = bounded.diameter_ratio;
        self.state[WHEELBASE_SCALE] = bounded.wheelbase_scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compass_pulls_a_drifted_heading_back_and_shrinks_its_variance() {
        let params = EkfParams::default();
        let mut ekf = Ekf::default();
        for _ in 0..100 {
            ekf.predict(&params, 3.0, 3.1, 0.015);
        }
        let before = ekf.covariance[(2, 2)];
        let truth = 0.0;
        let drifted = ekf.state[2];
        // 2.4° off, standing still with a trusted odometry: 10 s of the compass pull most of it in.
        for i in 0..800 {
            ekf.update_compass(&params, truth, 0.0, 1.0, true, i * 13_000_000);
        }
        assert!(
            ekf.state[2].abs() < 0.3 * drifted.abs(),
            "{} from {drifted}",
            ekf.state[2]
        );
        assert!(ekf.covariance[(2, 2)] < before);
        assert!(
            ekf.covariance
                .fixed_view::<3, 3>(0, 0)
                .into_owned()
                .symmetric_eigen()
                .eigenvalues
                .iter()
                .all(|e| *e > 0.0)
        );
    }

    #[test]
    fn the_calibration_learns_a_wheelbase_error_from_turns_and_sits_out_a_disturbance() {
        // The true wheelbase is 3 % wide: a measured quarter turn is 87.4° in truth.
        let params = EkfParams::default();
        let mut ekf = Ekf::new(&Calibration::NOMINAL, [0.01, 0.05]);
        let true_scale = 1.03;
        let quarter_rim_mm = core::f64::consts::FRAC_PI_4 * 235.0 * 0.5;
        let (mut truth, mut t_ns) = (0.0f64, 0u64);
        for turn in 0..8 {
            for _ in 0..100 {
                let step_mm = quarter_rim_mm / 100.0 * if turn % 2 == 0 { 1.0 } else { -1.0 };
                ekf.predict(&params, -step_mm, step_mm, 0.015);
                truth += 2.0 * step_mm / (235.0 * true_scale);
                t_ns += 15_000_000;
                ekf.update_compass(&params, truth, 1e-4, 1.0, true, t_ns);
            }
        }
        let learned = ekf.calibration().wheelbase_scale;
        assert!((learned / true_scale - 1.0).abs() < 0.005, "{learned}");
        // A disturbance: 20° off for 2 s with a strong field, then healthy again for 10 s
        // standing still. The calibration does not move.
        for i in 0..800u64 {
            t_ns += 15_000_000;
            let (yaw, field) = if i < 130 {
                (truth + 0.35, 1.2)
            } else {
                (truth, 1.0)
            };
            ekf.update_compass(&params, yaw, 1e-4, field, true, t_ns);
        }
        assert!((ekf.calibration().wheelbase_scale - learned).abs() < 1e-9);
        assert!((ekf.state[2] - truth).abs() < 0.01, "{}", ekf.state[2]);
    }

    #[test]
    fn an_emi_burst_is_rejected_by_the_field_check_and_the_gate_and_does_not_lock_out() {
        let params = EkfParams::default();
        let mut ekf = Ekf::default();
        for i in 0..100 {
            ekf.update_compass(&params, 0.0, 0.0, 1.0, true, i * 13_000_000);
        }
        // A burst: +40° with the field 30% strong, then +40° with a healthy-looking field.
        assert_eq!(
            ekf.update_compass(&params, 0.7, 0.0, 1.3, true, 2_000_000_000),
            CompassOutcome::FieldDisturbed
        );
        assert!(matches!(
            ekf.update_compass(&params, 0.7, 0.0, 1.0, true, 2_013_000_000),
            CompassOutcome::Gated { .. }
        ));
        assert!(ekf.state[2].abs() < 1e-6);
        // After the burst the compass agrees again and is accepted at once.
        assert!(matches!(
            ekf.update_compass(&params, 0.01, 0.0, 1.0, true, 2_100_000_000),
            CompassOutcome::Accepted { .. }
        ));
    }

    #[test]
    fn a_gate_lock_out_ends_in_a_heading_reset() {
        let params = EkfParams::default();
        let mut ekf = Ekf::default();
        for i in 0..50 {
            ekf.update_compass(&params, 0.0, 0.0, 1.0, true, i * 13_000_000);
        }
        // The estimate jumped (a missed persistent glitch): 30° off, the compass is right.
        ekf.state[2] = 0.52;
        let mut outcome = CompassOutcome::Invalid;
        for i in 0..400 {
            outcome =
                ekf.update_compass(&params, 0.0, 0.0, 1.0, true, 1_000_000_000 + i * 13_000_000);
            if matches!(outcome, CompassOutcome::Reset { .. }) {
                break;
            }
        }
        assert!(
            matches!(outcome, CompassOutcome::Reset { .. }),
            "{outcome:?}"
        );
        assert!(ekf.state[2].abs() < 1e-9);
    }
}
