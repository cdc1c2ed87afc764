//! Differential-drive dead reckoning with the paper's equations corrected (docs/design-notes.md):
//! cumulative heading, and integration along the arc.

use reckon_ipc_types::constants::WHEEL_BASE_MM;

pub use reckon_ipc_types::constants::wrap_angle;

/// Centre distance [mm] and heading change [rad] of wheel travels `left_mm`, `right_mm`:
/// ds = (ΔL + ΔR)/2, Δθ = (ΔR − ΔL)/b.
pub fn wheel_motion(left_mm: f64, right_mm: f64) -> (f64, f64) {
    (
        0.5 * (left_mm + right_mm),
        (right_mm - left_mm) / WHEEL_BASE_MM,
    )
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

/// Corrected dead reckoning from wheel travel.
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
    /// Integrates one step of wheel travel.
    pub fn step(&mut self, left_mm: f64, right_mm: f64) {
        let (ds, dtheta) = wheel_motion(left_mm, right_mm);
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
            dr.step(-quarter / 100.0, quarter / 100.0);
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
            (r - b / 2.0) * core::f64::consts::FRAC_PI_2,
            (r + b / 2.0) * core::f64::consts::FRAC_PI_2,
        );
        assert!(
            (dr.x_m - 0.5).abs() < 1e-9 && (dr.y_m - 0.5).abs() < 1e-9,
            "{dr:?}"
        );
    }

    #[test]
    fn wraps_angles_into_minus_pi_to_pi() {
        assert!((wrap_angle(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}
