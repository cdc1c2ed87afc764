//! Hard- and soft-iron calibration from a spin: a least-squares conic fit to the horizontal
//! field samples, turned into a centre and the symmetric matrix that maps the ellipse onto a
//! circle. Pure (nalgebra).

use crate::heading::Calibration;
use nalgebra::{Matrix2, Matrix6, SymmetricEigen, Vector2, Vector6};

/// Why no calibration came out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Too few samples.
    #[error("{0} field samples; at least 30 are needed")]
    TooFew(usize),
    /// The samples do not lie on an ellipse (e.g. the robot did not turn).
    #[error(
        "the field samples do not form an ellipse (the robot may not have turned, or the field is disturbed)"
    )]
    NotAnEllipse,
    /// The samples cover only part of the circle.
    #[error(
        "the samples cover only {covered_deg:.0}° of a full turn; spin at least one whole turn"
    )]
    PartialTurn {
        /// Angle covered [deg].
        covered_deg: f64,
    },
}

/// A calibration with its figures of merit.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The result.
    pub calibration: Calibration,
    /// RMS deviation of the raw horizontal field strength from its mean [gauss].
    pub residual_before_gauss: f64,
    /// RMS deviation of the corrected strength from the reference radius [gauss].
    pub residual_after_gauss: f64,
    /// Samples used.
    pub samples: usize,
}

impl Fit {
    /// The residuals as heading-equivalent angles [deg]: a radial error r on a circle of radius
    /// R can turn the heading by up to atan(r/R).
    pub fn residual_deg(&self) -> (f64, f64) {
        let radius = self.calibration.reference_field_gauss;
        (
            (self.residual_before_gauss / radius).atan().to_degrees(),
            (self.residual_after_gauss / radius).atan().to_degrees(),
        )
    }
}

/// Fits the calibration to horizontal field samples `(x, y)` [gauss] from at least one full turn.
pub fn fit_calibration(points: &[[f64; 2]]) -> Result<Fit, FitError> {
    if points.len() < 30 {
        return Err(FitError::TooFew(points.len()));
    }
    // Normalise for conditioning: centre on the mean, unit RMS radius.
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold(Vector2::zeros(), |acc, p| acc + Vector2::new(p[0], p[1]))
        / n;
    let scale = (points
        .iter()
        .map(|p| (Vector2::new(p[0], p[1]) - mean).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    if scale < 1e-9 || !scale.is_finite() {
        return Err(FitError::NotAnEllipse);
    }
    // Total least squares: the conic A x² + B xy + C y² + D x + E y + F = 0 with unit norm that
    // minimises the algebraic distance is the scatter matrix's smallest eigenvector.
    let mut scatter = Matrix6::<f64>::zeros();
    for p in points {
        let q = (Vector2::new(p[0], p[1]) - mean) / scale;
        let row = Vector6::new(q.x * q.x, q.x * q.y, q.y * q.y, q.x, q.y, 1.0);
        scatter += row * row.transpose();
    }
    let eigen = SymmetricEigen::new(scatter);
    let smallest = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .ok_or(FitError::NotAnEllipse)?;
    let v = eigen.eigenvectors.column(smallest);
    let (a, b, c, d, e, f) = (v[0], v[1], v[2], v[3], v[4], v[5]);
    if 4.0 * a * c - b * b <= 0.0 {
        return Err(FitError::NotAnEllipse);
    }
    let centre_matrix = Matrix2::new(2.0 * a, b, b, 2.0 * c);
    let centre_q = centre_matrix
        .lu()
        .solve(&Vector2::new(-d, -e))
        .ok_or(FitError::NotAnEllipse)?;
    let f_centred = a * centre_q.x * centre_q.x
        + b * centre_q.x * centre_q.y
        + c * centre_q.y * centre_q.y
        + d * centre_q.x
        + e * centre_q.y
        + f;
    if f_centred.abs() < 1e-12 {
        return Err(FitError::NotAnEllipse);
    }
    // In sensor units: (p − centre)ᵀ Q (p − centre) = 1.
    let q_matrix = Matrix2::new(a, b / 2.0, b / 2.0, c) / (-f_centred) / (scale * scale);
    let centre = mean + centre_q * scale;
    let q_eigen = SymmetricEigen::new(q_matrix);
    if q_eigen
        .eigenvalues
        .iter()
        .any(|l| *l <= 0.0 || !l.is_finite())
    {
        return Err(FitError::NotAnEllipse);
    }
    let radius = (q_eigen.eigenvalues[0] * q_eigen.eigenvalues[1]).powf(-0.25);
    let root = q_eigen.eigenvectors
        * Matrix2::from_diagonal(&q_eigen.eigenvalues.map(f64::sqrt))
        * q_eigen.eigenvectors.transpose();
    let soft = root * radius;
    let calibration = Calibration {
        hard_iron_gauss: [centre.x, centre.y],
        soft_iron: [[soft[(0, 0)], soft[(0, 1)]], [soft[(1, 0)], soft[(1, 1)]]],
        reference_field_gauss: radius,
    };

    // Coverage: the corrected samples' bearings must go all the way round.
    let mut sectors = [false; 36];
    for p in points {
        let (x, y) = calibration.apply(p[0], p[1]);
        let bearing = y.atan2(x).to_degrees().rem_euclid(360.0);
        sectors[((bearing / 10.0) as usize).min(35)] = true;
    }
    let covered = sectors.iter().filter(|s| **s).count();
    if covered < 34 {
        return Err(FitError::PartialTurn {
            covered_deg: covered as f64 * 10.0,
        });
    }

    let radii_before: Vec<f64> = points.iter().map(|p| p[0].hypot(p[1])).collect();
    let mean_before = radii_before.iter().sum::<f64>() / n;
    let residual_before = (radii_before
        .iter()
        .map(|r| (r - mean_before).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let residual_after = (points
        .iter()
        .map(|p| {
            let (x, y) = calibration.apply(p[0], p[1]);
            (x.hypot(y) - radius).powi(2)
        })
        .sum::<f64>()
        / n)
        .sqrt();
    Ok(Fit {
        calibration,
        residual_before_gauss: residual_before,
        residual_after_gauss: residual_after,
        samples: points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples of a horizontal field of strength `h` seen through soft iron `s` and hard iron
    /// `b`, over `turns` turns.
    fn spin(h: f64, s: Matrix2<f64>, b: Vector2<f64>, count: usize, turns: f64) -> Vec<[f64; 2]> {
        (0..count)
            .map(|i| {
                let angle = i as f64 / count as f64 * turns * core::f64::consts::TAU;
                let p = s * Vector2::new(h * angle.cos(), -h * angle.sin()) + b;
                // A deterministic wobble standing in for noise (±1 mG).
                let wobble = 0.001 * ((i * 7919) % 13) as f64 / 6.0 - 0.001;
                [p.x + wobble, p.y - wobble]
            })
            .collect()
    }

    #[test]
    fn recovers_hard_and_soft_iron_and_makes_the_field_a_circle() {
        let soft = Matrix2::new(1.10, 0.06, 0.06, 0.90);
        let hard = Vector2::new(0.12, -0.08);
        let points = spin(0.25, soft, hard, 400, 2.0);
        let fit = fit_calibration(&points).unwrap();
        let c = fit.calibration;
        assert!((c.hard_iron_gauss[0] - 0.12).abs() < 0.002, "{c:?}");
        assert!((c.hard_iron_gauss[1] + 0.08).abs() < 0.002, "{c:?}");
        // The corrected headings equal the true ones (a symmetric soft iron has no rotation).
        let inverse = soft.try_inverse().unwrap();
        let mut worst_deg: f64 = 0.0;
        for p in points.iter() {
            let (x, y) = c.apply(p[0], p[1]);
            let truth = inverse * (Vector2::new(p[0], p[1]) - hard);
            let error = (y.atan2(x) - truth.y.atan2(truth.x))
                .sin()
                .asin()
                .to_degrees();
            worst_deg = worst_deg.max(error.abs());
        }
        assert!(worst_deg < 1.0, "worst heading error {worst_deg}°");
        assert!(
            fit.residual_after_gauss < fit.residual_before_gauss / 10.0,
            "{fit:?}"
        );
        assert!((c.reference_field_gauss - 0.25).abs() < 0.03, "{c:?}");
    }

    #[test]
    fn a_robot_that_did_not_turn_gives_a_clear_error() {
        let still = vec![[0.1, 0.2]; 100];
        assert_eq!(fit_calibration(&still), Err(FitError::NotAnEllipse));
        let half = spin(0.25, Matrix2::identity(), Vector2::zeros(), 200, 0.5);
        assert!(matches!(
            fit_calibration(&half),
            Err(FitError::PartialTurn { .. } | FitError::NotAnEllipse)
        ));
        assert_eq!(fit_calibration(&half[..10]), Err(FitError::TooFew(10)));
    }

    mod properties {
        //! Arbitrary point clouds (NaN, ±inf, huge, degenerate): the fit never panics, and what
        //! it returns is finite.
        use super::*;
        use proptest::prelude::*;
        use reckon_ipc_types::hostile::f64_around;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn the_fit_never_panics_and_returns_finite_numbers(
                points in proptest::collection::vec((f64_around(-0.6, 0.6), f64_around(-0.6, 0.6)), 0..24),
            ) {
                let points: Vec<[f64; 2]> = points.into_iter().map(|(x, y)| [x, y]).collect();
                if let Ok(fit) = fit_calibration(&points) {
                    let c = fit.calibration;
                    prop_assert!(c.hard_iron_gauss.iter().all(|v| v.is_finite()));
                    prop_assert!(c.soft_iron.iter().flatten().all(|v| v.is_finite()));
                    prop_assert!(c.reference_field_gauss.is_finite() && c.reference_field_gauss > 0.0);
                    prop_assert!(fit.residual_before_gauss.is_finite() && fit.residual_after_gauss.is_finite());
                }
            }
        }
    }
}
