//! EKF over (x, y, θ): the accepted wheel increments are the motion input, the compass heading
//! a 1-dof update with a wrapped innovation, a field-strength pre-check, an innovation gate and
//! a heading reset after a lock-out. Fixed-size nalgebra matrices: no allocation per step.

use crate::kinematics::{arc_step, wheel_motion, wrap_angle};
use nalgebra::{Matrix1, Matrix2, Matrix3, Matrix3x2, RowVector3, Vector3};
use reckon_ipc_types::constants::{MM_PER_COUNT, WHEEL_BASE_MM};

/// Noise and gate settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfParams {
    /// Wheel travel noise, proportional part (k).
    pub wheel_noise_fraction: f64,
    /// Wheel travel noise, floor per step [counts].
    pub wheel_noise_counts: f64,
    /// Heading random walk for unmodelled diameter error [rad²/s].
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
}

impl Default for EkfParams {
    fn default() -> Self {
        Self {
            wheel_noise_fraction: 0.02,
            wheel_noise_counts: 1.0,
            yaw_process_rad2_per_s: (0.5f64).to_radians().powi(2),
            gate_sigma: 3.0,
            field_tolerance: 0.15,
            reset_after_s: 5.0,
            default_compass_variance_rad2: (4.0f64).to_radians().powi(2),
        }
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
    /// State (x [m], y [m], θ [rad], θ not wrapped).
    pub state: Vector3<f64>,
    /// Covariance.
    pub covariance: Matrix3<f64>,
    /// Since when samples with a healthy field have been gated out [ns].
    pub gated_since_ns: Option<u64>,
}

impl Default for Ekf {
    fn default() -> Self {
        Self {
            state: Vector3::zeros(),
            covariance: Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 1e-6)),
            gated_since_ns: None,
        }
    }
}

impl Ekf {
    /// Predicts with wheel travels [mm] over `dt_s`.
    pub fn predict(&mut self, params: &EkfParams, left_mm: f64, right_mm: f64, dt_s: f64) {
        let (ds, dtheta) = wheel_motion(left_mm, right_mm);
        let theta = self.state[2];
        let mid = theta + 0.5 * dtheta;
        let (x, y, new_theta) = arc_step(self.state[0], self.state[1], theta, ds, dtheta);
        let ds_m = ds / 1000.0;
        let (sin, cos) = mid.sin_cos();
        let f = Matrix3::new(1.0, 0.0, -ds_m * sin, 0.0, 1.0, ds_m * cos, 0.0, 0.0, 1.0);
        let b_m = WHEEL_BASE_MM / 1000.0;
        // ∂(x, y, θ)/∂(ΔL, ΔR), travels in metres.
        let g = Matrix3x2::new(
            0.5 * cos + ds_m * sin / (2.0 * b_m),
            0.5 * cos - ds_m * sin / (2.0 * b_m),
            0.5 * sin - ds_m * cos / (2.0 * b_m),
            0.5 * sin + ds_m * cos / (2.0 * b_m),
            -1.0 / b_m,
            1.0 / b_m,
        );
        let floor_m = params.wheel_noise_counts * MM_PER_COUNT / 1000.0;
        let sigma_l = params.wheel_noise_fraction * left_mm.abs() / 1000.0 + floor_m;
        let sigma_r = params.wheel_noise_fraction * right_mm.abs() / 1000.0 + floor_m;
        let q_wheels = Matrix2::new(sigma_l * sigma_l, 0.0, 0.0, sigma_r * sigma_r);
        let mut q_theta = Matrix3::zeros();
        q_theta[(2, 2)] = params.yaw_process_rad2_per_s * dt_s.max(0.0);
        self.covariance =
            f * self.covariance * f.transpose() + g * q_wheels * g.transpose() + q_theta;
        self.covariance = 0.5 * (self.covariance + self.covariance.transpose());
        self.state = Vector3::new(x, y, new_theta);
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
        let h = RowVector3::new(0.0, 0.0, 1.0);
        let innovation = wrap_angle(yaw_rad - self.state[2]);
        let s = Matrix1::new((h * self.covariance * h.transpose())[(0, 0)] + r);
        let Some(cholesky) = s.cholesky() else {
            return CompassOutcome::NotPositiveDefinite;
        };
        let nis = innovation * cholesky.solve(&Matrix1::new(innovation))[(0, 0)];
        if nis > params.gate_sigma * params.gate_sigma {
            let since = *self.gated_since_ns.get_or_insert(now_ns);
            if now_ns.saturating_sub(since) as f64 * 1e-9 >= params.reset_after_s {
                // Lock-out: the field is healthy but the gate has refused the compass for
                // seconds; the estimate, not the compass, has drifted. Take the compass heading.
                self.state[2] += innovation;
                let mut covariance = self.covariance;
                for i in 0..2 {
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
        // K = P Hᵀ S⁻¹ by the Cholesky factor; Joseph form keeps P symmetric and positive.
        let p_ht = self.covariance * h.transpose();
        let k = p_ht * cholesky.inverse()[(0, 0)];
        self.state += k * innovation;
        let i_kh = Matrix3::identity() - k * h;
        self.covariance = i_kh * self.covariance * i_kh.transpose() + k * r * k.transpose();
        self.covariance = 0.5 * (self.covariance + self.covariance.transpose());
        CompassOutcome::Accepted {
            innovation_rad: innovation,
            nis,
        }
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
        for i in 0..200 {
            ekf.update_compass(&params, truth, 0.0, 1.0, true, i * 13_000_000);
        }
        assert!(ekf.state[2].abs() < 0.01, "{}", ekf.state[2]);
        assert!(ekf.covariance[(2, 2)] < before);
        assert!(
            ekf.covariance
                .symmetric_eigen()
                .eigenvalues
                .iter()
                .all(|e| *e > 0.0)
        );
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
