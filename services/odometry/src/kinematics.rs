//! Differential-drive dead reckoning with the paper's equations corrected (docs/design-notes.md):
//! cumulative heading, and integration along the arc.

use reckon_ipc_types::constants::{DIAMETER_RATIO_RANGE, WHEEL_BASE_MM, WHEELBASE_SCALE_RANGE};

pub use reckon_ipc_types::constants::wrap_angle;

/// The systematic odometry errors of Borenstein and Feng's UMBmark (docs/design-notes.md,
/// "Calibration"): the wheel-diameter ratio E_d = D_R / D_L and the effective-wheelbase scale
/// E_b = b_actual / b_nominal. The encoders' travels are corrected by c_L = 2/(E_d + 1) and
/// c_R = 2/(1/E_d + 1) (the mean diameter stays nominal) and turned into a heading change over
/// E_b · b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// E_d = D_R / D_L.
    pub diameter_ratio: f64,
    /// E_b = b_actual / b_nominal.
    pub wheelbase_scale: f64,
}

impl Default for Calibration {
    fn default() -> Self {
        Self::NOMINAL
    }
}

impl Calibration {
    /// The nominal robot: equal wheels, the wheelbase of the data sheet.
    pub const NOMINAL: Self = Self {
        diameter_ratio: 1.0,
        wheelbase_scale: 1.0,
    };

    /// The calibration with both values clamped into their ranges (a NaN becomes nominal).
    pub fn bounded(self) -> Self {
        let clamp = |value: f64, (low, high): (f64, f64)| {
            if value.is_finite() {
                value.clamp(low, high)
            } else {
                1.0
            }
        };
        Self {
            diameter_ratio: clamp(self.diameter_ratio, DIAMETER_RATIO_RANGE),
            wheelbase_scale: clamp(self.wheelbase_scale, WHEELBASE_SCALE_RANGE),
        }
    }

    /// Correction factors (c_L, c_R) of the measured wheel travels.
    pub fn wheel_factors(&self) -> (f64, f64) {
        let d = self.diameter_ratio;
        (2.0 / (d + 1.0), 2.0 * d / (d + 1.0))
    }

    /// The effective wheelbase [mm].
    pub fn wheelbase_mm(&self) -> f64 {
        WHEEL_BASE_MM * self.wheelbase_scale
    }

    /// Centre distance [mm] and heading change [rad] of measured wheel travels `left_mm`,
    /// `right_mm`: ds = (c_L·ΔL + c_R·ΔR)/2, Δθ = (c_R·ΔR − c_L·ΔL)/(E_b·b).
    pub fn motion(&self, left_mm: f64, right_mm: f64) -> (f64, f64) {
        let (c_left, c_right) = self.wheel_factors();
        let (left, right) = (c_left * left_mm, c_right * right_mm);
        (0.5 * (left + right), (right - left) / self.wheelbase_mm())
    }
}

/// Moves (x, y, θ) [m, m, rad] by `ds_mm` along an arc that turns by `dtheta_rad`.
pub fn arc_step(
    x_m: f64,
    y_m: f64,
    theta_rad: f64,
    ds_mm: f64,
    dtheta_rad: f64,
) -> (f64, f64, f64) {
    let ds_m = ds_mm / 1000.0;
    let (dx, dy) = if dtheta_rad.abs() < 1e-9 {
        // Straight (midpoint = start heading).
        let mid = theta_rad + 0.5 * dtheta_rad;
        (ds_m * mid.cos(), ds_m * mid.sin())
    } else {
        let radius = ds_m / dtheta_rad;
        (
            radius * ((theta_rad + dtheta_rad).sin() - theta_rad.sin()),
            -radius * ((theta_rad + dtheta_rad).cos() - theta_rad.cos()),
        )
    };
    (x_m + dx, y_m + dy, theta_rad + dtheta_rad)
}

/// Corrected dead reckoning from wheel travel, with a fixed calibration.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeadReckoning {
    /// x [m].
    pub x_m: f64,
    /// y [m].
    pub y_m: f64,
    /// Cumulative heading [rad] (not wrapped).
    pub theta_rad: f64,
    /// Distance travelled, sum of |ds| [m].
    pub odometer_m: f64,
}

impl DeadReckoning {
    /// Integrates one step of measured wheel travel, corrected by `calibration`.
    pub fn step(&mut self, calibration: &Calibration, left_mm: f64, right_mm: f64) {
        let (ds, dtheta) = calibration.motion(left_mm, right_mm);
        (self.x_m, self.y_m, self.theta_rad) =
            arc_step(self.x_m, self.y_m, self.theta_rad, ds, dtheta);
        self.odometer_m += ds.abs() / 1000.0;
    }
}

/// The seed paper's algorithm as printed (Eqs. 5–8): the per-step angle μ used as the heading
/// and x/y swapped to sin/cos. Kept only as the benchmark's baseline.
pub fn paper_step(x_mm: f64, y_mm: f64, left_counts: f64, right_counts: f64) -> (f64, f64) {
    use reckon_ipc_types::constants::COUNTS_PER_MM;
    let beta = (right_counts + left_counts) / 2.0 / COUNTS_PER_MM;
    // Eq. 6 with Ø = 9.226 "counts/rad", then ·π/180.
    let mu = (right_counts - left_counts) / 9.226 * core::f64::consts::PI / 180.0;
    (x_mm + beta * mu.sin(), y_mm + beta * mu.cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_spin_in_place_returns_the_heading_and_does_not_move() {
        let mut dr = DeadReckoning::default();
        let quarter = core::f64::consts::PI * WHEEL_BASE_MM / 4.0;
        for _ in 0..400 {
            dr.step(&Calibration::NOMINAL, -quarter / 100.0, quarter / 100.0);
        }
        assert!((dr.theta_rad - core::f64::consts::TAU).abs() < 1e-9);
        assert!(dr.x_m.abs() < 1e-9 && dr.y_m.abs() < 1e-9);
    }

    #[test]
    fn a_quarter_circle_ends_where_geometry_says() {
        // Radius 500 mm to the left: the right wheel rolls (500+117.5)·π/2.
        let (r, b) = (500.0, WHEEL_BASE_MM);
        let mut dr = DeadReckoning::default();
        dr.step(
            &Calibration::NOMINAL,
            (r - b / 2.0) * core::f64::consts::FRAC_PI_2,
            (r + b / 2.0) * core::f64::consts::FRAC_PI_2,
        );
        assert!(
            (dr.x_m - 0.5).abs() < 1e-9 && (dr.y_m - 0.5).abs() < 1e-9,
            "{dr:?}"
        );
    }

    #[test]
    fn a_calibration_undoes_the_errors_it_describes() {
        // A robot whose right wheel is 0.8 % larger and whose wheels touch the floor 3 % wider
        // apart than nominal: the encoders count the nominal travel of each wheel.
        let truth = Calibration {
            diameter_ratio: 1.008,
            wheelbase_scale: 1.03,
        };
        let (scale_left, scale_right) = truth.wheel_factors();
        // Spin in place: the true rotation is a full turn.
        let rim_mm = core::f64::consts::PI * truth.wheelbase_mm() / 400.0;
        let (mut calibrated, mut nominal) = (DeadReckoning::default(), DeadReckoning::default());
        for _ in 0..400 {
            let (left, right) = (-rim_mm / scale_left, rim_mm / scale_right);
            calibrated.step(&truth, left, right);
            nominal.step(&Calibration::NOMINAL, left, right);
        }
        assert!((calibrated.theta_rad - core::f64::consts::TAU).abs() < 1e-9);
        assert!(
            (nominal.theta_rad.to_degrees() - 370.8).abs() < 0.2,
            "{nominal:?}"
        );
        // The ratio keeps the mean diameter: equal measured travels give the same distance.
        let (ds, _) = truth.motion(100.0, 100.0);
        assert!((ds - 100.0).abs() < 1e-12);
        assert_eq!(
            Calibration {
                diameter_ratio: f64::NAN,
                wheelbase_scale: 9.0
            }
            .bounded(),
            Calibration {
                diameter_ratio: 1.0,
                wheelbase_scale: WHEELBASE_SCALE_RANGE.1
            }
        );
    }

    #[test]
    fn wraps_angles_into_minus_pi_to_pi() {
        assert!((wrap_angle(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}
