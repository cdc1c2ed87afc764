//! The accuracy benchmark: the simulator's physics and noise models and the estimator core in
//! one process, reproducing the seven runs of the paper's Table I (offline, deterministic).

use reckon_ipc_types::{Compass, Create2Sensors, link_state};
use reckon_odometry::estimator::{CalibrationPrior, Estimator};
use reckon_odometry::kinematics::{paper_step, wrap_angle};
use reckon_sim::rng::Rng;
use reckon_sim::world::{World, WorldParams};

pub use reckon_ipc_types::constants::TABLE_1_RUNS as TABLE_1;

/// The conditions of every run.
#[derive(Debug, Clone, Copy)]
pub struct Conditions {
    /// Effective left/right wheel diameter scale (the paper's north-east drift).
    pub diameter_scale: (f64, f64),
    /// Wheel speed noise per step.
    pub speed_noise: f64,
    /// Mean slip.
    pub slip: f64,
    /// Encoder glitches per reading and wheel.
    pub glitch_rate: f64,
    /// Compass noise [deg].
    pub compass_noise_deg: f64,
    /// Effective wheelbase / nominal.
    pub wheelbase_scale: f64,
    /// Carpet drift (fraction of the distance, towards `carpet_grain_rad`).
    pub carpet_drift: f64,
    /// Direction of the carpet's push [rad].
    pub carpet_grain_rad: f64,
    /// The wheel noise the estimator is configured with for this robot (`[odometry]
    /// wheel_noise_fraction`).
    pub ekf_wheel_noise_fraction: f64,
}

impl Conditions {
    /// The world of run `seed` under these conditions.
    pub fn world(&self, seed: u64) -> WorldParams {
        WorldParams {
            seed,
            left_diameter_scale: self.diameter_scale.0,
            right_diameter_scale: self.diameter_scale.1,
            wheelbase_scale: self.wheelbase_scale,
            carpet_drift: self.carpet_drift,
            carpet_grain_rad: self.carpet_grain_rad,
            speed_noise: self.speed_noise,
            slip: self.slip,
            glitch_rate: self.glitch_rate,
            persistent_glitch_fraction: 0.3,
            ..WorldParams::default()
        }
    }

    /// The estimator's settings for this robot.
    pub fn ekf_params(&self) -> reckon_odometry::ekf::EkfParams {
        reckon_odometry::ekf::EkfParams {
            wheel_noise_fraction: self.ekf_wheel_noise_fraction,
            ..reckon_odometry::ekf::EkfParams::default()
        }
    }

    /// The true calibration (E_d, E_b) of these conditions.
    pub fn truth(&self) -> reckon_odometry::kinematics::Calibration {
        reckon_odometry::kinematics::Calibration {
            diameter_ratio: self.diameter_scale.1 / self.diameter_scale.0,
            wheelbase_scale: self.wheelbase_scale,
        }
    }
}

/// Paper-like conditions.
pub const PAPER_LIKE: Conditions = Conditions {
    diameter_scale: (1.003, 0.997),
    speed_noise: 0.02,
    slip: 0.003,
    glitch_rate: 0.02,
    compass_noise_deg: 2.0,
    wheelbase_scale: 1.0,
    carpet_drift: 0.0,
    carpet_grain_rad: 0.0,
    ekf_wheel_noise_fraction: 0.02,
};

/// Paper-like conditions with a real Create 2's systematic errors besides the diameters: the
/// effective wheelbase 3 % wide and a carpet pushing 1 mm per metre sideways (the simulator's
/// defaults in `config/sim.toml` are of this kind).
pub const SYSTEMATIC: Conditions = Conditions {
    wheelbase_scale: 1.03,
    carpet_drift: 0.001,
    carpet_grain_rad: core::f64::consts::FRAC_PI_2,
    ..PAPER_LIKE
};

/// One run's results.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunResult {
    /// Distance between start and end of the true path [m].
    pub actual_m: f64,
    /// Commanded speed × time [m].
    pub theoretical_m: f64,
    /// Distance measured by the encoders (corrected dead reckoning's odometer) [m].
    pub measured_m: f64,
    /// Final position errors [m]: paper as printed, corrected DR, EKF.
    pub final_error_m: [f64; 3],
    /// Heading RMS [deg]: paper, corrected DR, EKF.
    pub heading_rms_deg: [f64; 3],
    /// Glitches rejected and re-baselined by the gate.
    pub glitches_rejected: u32,
    /// Compass samples rejected (field check and gate).
    pub compass_rejected: u32,
}

/// Runs Table I test `index` (0-based) under `conditions`.
pub fn run(index: usize, conditions: &Conditions) -> RunResult {
    run_with(index, conditions, CalibrationPrior::default(), true)
}

/// Runs Table I test `index` under `conditions`, the estimator starting from `prior`, with or
/// without the compass.
pub fn run_with(
    index: usize,
    conditions: &Conditions,
    prior: CalibrationPrior,
    compass_on: bool,
) -> RunResult {
    let (speed, seconds) = TABLE_1[index];
    let mut world = World::new(conditions.world(1000 + index as u64));
    let mut compass_rng = Rng::new(2000 + index as u64);
    let mut estimator = Estimator::with_prior(
        reckon_odometry::glitch::GlitchParams::default(),
        conditions.ekf_params(),
        prior,
    );
    let step_ns = 15_000_000u64;
    let compass_period_ns = 13_333_333u64; // 75 Hz
    let steps = (seconds / 0.015).round() as u64;
    // Two EMI disturbances: a strong one the field check sees (6 s, +30°, |B| +25%), and a
    // subtle one only the innovation gate can see (2.5 s, −20°, |B| +5%).
    let emi_s = |start: f64, length: f64| (start * seconds, start * seconds + length);
    let (strong, subtle) = (emi_s(0.30, 6.0), emi_s(0.70, 2.5));
    let emi = [
        (strong.0, strong.1, 30f64.to_radians(), 1.25),
        (subtle.0, subtle.1, -20f64.to_radians(), 1.05),
    ];
    let mut next_compass_ns = 0u64;
    // The paper's algorithm: 0.5 s steps, 300-count threshold holding the previous increment.
    let (mut paper_x, mut paper_y) = (0.0f64, 0.0f64);
    let mut paper_previous: Option<(u16, u16)> = None;
    let mut paper_increment = (0.0f64, 0.0f64);
    let mut paper_heading = 0.0f64;
    let mut sq = [0.0f64; 3];
    let mut samples = 0usize;
    let mut sequence = 0u64;
    world.command(speed, speed);
    for step in 1..=steps {
        world.step(0.015);
        let now = step * step_ns;
        // Compass samples due before this frame.
        while next_compass_ns <= now {
            let t_s = next_compass_ns as f64 * 1e-9;
            let mut disturbance = 0.0;
            let mut ratio = 1.0 + 0.01 * compass_rng.normal();
            for (start, end, offset, field) in emi {
                if (start..end).contains(&t_s) {
                    disturbance = offset;
                    ratio = field + 0.01 * compass_rng.normal();
                }
            }
            let noise = conditions.compass_noise_deg.to_radians() * compass_rng.normal();
            let mut compass = Compass {
                yaw_rad: wrap_angle(world.yaw_rad + noise + disturbance),
                yaw_variance_rad2: (conditions.compass_noise_deg.to_radians() * 1.5).powi(2) as f32,
                field_norm_ratio: ratio as f32,
                valid: 1,
                ..Compass::default()
            };
            compass.header.acquired_ns = next_compass_ns;
            if compass_on {
                estimator.on_compass(&compass);
            }
            next_compass_ns += compass_period_ns;
        }
        let (left, right) = world.read_encoders();
        sequence += 1;
        let mut sample = Create2Sensors {
            left_encoder_counts: left,
            right_encoder_counts: right,
            requested_left_mm_s: speed as i16,
            requested_right_mm_s: speed as i16,
            link_state: link_state::UP,
            ..Create2Sensors::default()
        };
        sample.header.sequence = sequence;
        sample.header.acquired_ns = now;
        estimator.on_sensors(&sample);
        if step % 33 == 0 {
            // The paper's Arduino sampled every 0.5 s.
            if let Some((pl, pr)) = paper_previous {
                let dl = f64::from(left.wrapping_sub(pl) as i16);
                let dr = f64::from(right.wrapping_sub(pr) as i16);
                if dl.abs() <= 300.0 && dr.abs() <= 300.0 {
                    paper_increment = (dl, dr);
                }
                (paper_x, paper_y) =
                    paper_step(paper_x, paper_y, paper_increment.0, paper_increment.1);
                paper_heading =
                    (paper_increment.1 - paper_increment.0) / 9.226 * core::f64::consts::PI / 180.0;
            }
            paper_previous = Some((left, right));
        }
        let truth = world.yaw_rad;
        let errors = [
            wrap_angle(paper_heading - truth),
            wrap_angle(estimator.dead_reckoning.theta_rad - truth),
            wrap_angle(estimator.ekf.state[2] - truth),
        ];
        for (acc, e) in sq.iter_mut().zip(errors) {
            *acc += e * e;
        }
        samples += 1;
    }
    let truth = (world.x_m, world.y_m);
    // The paper's frame has y forward and x to the side (Eqs. 7–8).
    let paper = (paper_y / 1000.0, paper_x / 1000.0);
    let dr = (estimator.dead_reckoning.x_m, estimator.dead_reckoning.y_m);
    let ekf = (estimator.ekf.state[0], estimator.ekf.state[1]);
    let error = |p: (f64, f64)| ((p.0 - truth.0).powi(2) + (p.1 - truth.1).powi(2)).sqrt();
    RunResult {
        actual_m: (truth.0.powi(2) + truth.1.powi(2)).sqrt(),
        theoretical_m: speed * seconds / 1000.0,
        measured_m: estimator.dead_reckoning.odometer_m,
        final_error_m: [error(paper), error(dr), error(ekf)],
        heading_rms_deg: sq.map(|s| (s / samples as f64).sqrt().to_degrees()),
        glitches_rejected: estimator.counters.glitches_rejected + estimator.counters.rebaselines,
        compass_rejected: estimator.counters.compass_rejected,
    }
}

/// All seven runs as a Markdown table; also whether every run met the targets.
pub fn report() -> (String, bool) {
    let mut lines = vec![
        "| run | speed mm/s | time s | actual m | theoretical m | measured m | paper err m (%) | DR err m (%) | **EKF err m (%)** | hdg RMS paper / DR / **EKF** ° | glitches rejected | compass rejected |".to_string(),
        "|---|---|---|---|---|---|---|---|---|---|---|---|".to_string(),
    ];
    let mut all_met = true;
    for (index, (speed, seconds)) in TABLE_1.iter().enumerate() {
        let r = run(index, &SYSTEMATIC);
        let pct = |e: f64| 100.0 * e / r.actual_m;
        let met = pct(r.final_error_m[2]) <= 1.0 && r.heading_rms_deg[2] <= 3.0;
        all_met &= met;
        lines.push(format!(
            "| Test {} | {:.0} | {:.0} | {:.3} | {:.3} | {:.3} | {:.3} ({:.1}) | {:.3} ({:.2}) | **{:.3} ({:.2})**{} | {:.1} / {:.2} / **{:.2}** | {} | {} |",
            index + 1,
            speed,
            seconds,
            r.actual_m,
            r.theoretical_m,
            r.measured_m,
            r.final_error_m[0],
            pct(r.final_error_m[0]),
            r.final_error_m[1],
            pct(r.final_error_m[1]),
            r.final_error_m[2],
            pct(r.final_error_m[2]),
            if met { "" } else { " ✗" },
            r.heading_rms_deg[0],
            r.heading_rms_deg[1],
            r.heading_rms_deg[2],
            r.glitches_rejected,
            r.compass_rejected,
        ));
    }
    (lines.join("\n"), all_met)
}

/// Time of one estimator step (sensor sample) and one compass update [ns], as medians of
/// 200 batches of 10 000 (criterion gives the same with confidence intervals:
/// `cargo bench -p reckon-odometry`).
pub fn step_time_ns() -> (f64, f64) {
    use std::hint::black_box;
    let mut estimator = Estimator::default();
    let mut sample = Create2Sensors {
        requested_left_mm_s: 200,
        requested_right_mm_s: 210,
        link_state: link_state::UP,
        ..Create2Sensors::default()
    };
    let mut compass = Compass {
        valid: 1,
        field_norm_ratio: 1.0,
        yaw_variance_rad2: 0.003,
        ..Compass::default()
    };
    let (mut t, mut counts) = (0u64, 0u16);
    let mut sensor_batches = Vec::new();
    let mut compass_batches = Vec::new();
    for _ in 0..200 {
        let start = std::time::Instant::now();
        for _ in 0..10_000 {
            t += 15_000_000;
            counts = counts.wrapping_add(7);
            sample.header.acquired_ns = t;
            sample.left_encoder_counts = counts;
            sample.right_encoder_counts = counts.wrapping_add(counts / 50);
            black_box(estimator.on_sensors(black_box(&sample)));
        }
        sensor_batches.push(start.elapsed().as_nanos() as f64 / 10_000.0);
        let start = std::time::Instant::now();
        for _ in 0..10_000 {
            t += 1_000_000;
            compass.header.acquired_ns = t;
            compass.yaw_rad = estimator.ekf.state[2] + 0.01;
            black_box(estimator.on_compass(black_box(&compass)));
        }
        compass_batches.push(start.elapsed().as_nanos() as f64 / 10_000.0);
    }
    (
        crate::stats::summarise(&mut sensor_batches).median,
        crate::stats::summarise(&mut compass_batches).median,
    )
}
