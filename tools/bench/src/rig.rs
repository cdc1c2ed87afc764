//! The simulator's physics, a 75 Hz compass, the estimator and the controller in one loop,
//! stepped every 15 ms of simulated time: the closed-loop benchmarks (controller, calibration).

use crate::accuracy::Conditions;
use reckon_heading_controller::mission::Controller;
use reckon_heading_controller::square::{Square, Step};
use reckon_ipc_types::{Compass, Create2Sensors, HeadingSetpoint, Pose, link_state, setpoint_mode};
use reckon_odometry::estimator::{CalibrationPrior, Estimator};
use reckon_odometry::glitch::GlitchParams;
use reckon_odometry::kinematics::{Calibration, wrap_angle};
use reckon_odometry::umbmark::Pose2;
use reckon_sim::rng::Rng;
use reckon_sim::world::World;

pub(crate) const STEP_NS: u64 = 15_000_000;
const COMPASS_PERIOD_NS: u64 = 13_333_333;

/// A compass disturbance: from, to [ns], heading offset [rad], field ratio.
pub(crate) type Emi = (u64, u64, f64, f64);

/// World, compass, estimator and controller, stepped every 15 ms of simulated time.
pub(crate) struct Rig {
    pub(crate) world: World,
    pub(crate) estimator: Estimator,
    pub(crate) controller: Controller,
    pub(crate) compass_rng: Rng,
    pub(crate) compass_noise_rad: f64,
    pub(crate) compass_on: bool,
    pub(crate) emi: Vec<Emi>,
    pub(crate) now_ns: u64,
    pub(crate) next_compass_ns: u64,
    pub(crate) command: (i16, i16),
    pub(crate) fused: Pose,
    pub(crate) sequence: u64,
    pub(crate) last_sample: Create2Sensors,
    pub(crate) recording: Option<Vec<Create2Sensors>>,
    /// Steer by the true pose instead of the fused one (the online runs: the same path with
    /// and without a compass disturbance).
    pub(crate) steer_by_truth: bool,
}

impl Rig {
    pub(crate) fn new(
        conditions: &Conditions,
        seed: u64,
        prior: CalibrationPrior,
        compass_on: bool,
    ) -> Self {
        Self {
            world: World::new(conditions.world(seed)),
            estimator: Estimator::with_prior(
                GlitchParams::default(),
                conditions.ekf_params(),
                prior,
            ),
            controller: Controller::default(),
            compass_rng: Rng::new(seed + 7),
            compass_noise_rad: conditions.compass_noise_deg.to_radians(),
            compass_on,
            emi: Vec::new(),
            now_ns: 0,
            next_compass_ns: 0,
            command: (0, 0),
            fused: Pose::default(),
            sequence: 0,
            last_sample: Create2Sensors::default(),
            recording: None,
            steer_by_truth: false,
        }
    }

    pub(crate) fn step(&mut self) {
        self.world
            .command(f64::from(self.command.0), f64::from(self.command.1));
        self.world.step(STEP_NS as f64 * 1e-9);
        self.now_ns += STEP_NS;
        while self.next_compass_ns <= self.now_ns {
            let noise = self.compass_noise_rad * self.compass_rng.normal();
            let mut ratio = 1.0 + 0.01 * self.compass_rng.normal();
            let mut offset = 0.0;
            for (from, to, emi_offset, emi_ratio) in &self.emi {
                if (*from..*to).contains(&self.next_compass_ns) {
                    offset = *emi_offset;
                    ratio += emi_ratio - 1.0;
                }
            }
            let mut compass = Compass {
                yaw_rad: wrap_angle(self.world.yaw_rad + noise + offset),
                yaw_variance_rad2: (self.compass_noise_rad * 1.5).powi(2) as f32,
                field_norm_ratio: ratio as f32,
                valid: 1,
                ..Compass::default()
            };
            compass.header.acquired_ns = self.next_compass_ns;
            if self.compass_on {
                self.estimator.on_compass(&compass);
            }
            self.next_compass_ns += COMPASS_PERIOD_NS;
        }
        let (left, right) = self.world.read_encoders();
        self.sequence += 1;
        let mut sample = Create2Sensors {
            left_encoder_counts: left,
            right_encoder_counts: right,
            requested_left_mm_s: self.command.0,
            requested_right_mm_s: self.command.1,
            link_state: link_state::UP,
            ..Create2Sensors::default()
        };
        sample.header.sequence = self.sequence;
        sample.header.acquired_ns = self.now_ns;
        self.last_sample = sample;
        if let Some(recording) = self.recording.as_mut() {
            recording.push(sample);
        }
        if let Some(estimates) = self.estimator.on_sensors(&sample) {
            let mut pose = estimates.fused;
            pose.header.acquired_ns = self.now_ns;
            if self.steer_by_truth {
                pose.x_m = self.world.x_m;
                pose.y_m = self.world.y_m;
                pose.yaw_rad = wrap_angle(self.world.yaw_rad);
                pose.yaw_rate_rad_s = (self.world.right.ground_mm_s - self.world.left.ground_mm_s)
                    / (reckon_ipc_types::constants::WHEEL_BASE_MM
                        * self.world.params.wheelbase_scale);
            }
            self.fused = pose;
            self.command = self
                .controller
                .on_pose(&pose, self.now_ns)
                .unwrap_or((0, 0));
        }
    }

    pub(crate) fn truth(&self) -> Pose2 {
        (self.world.x_m, self.world.y_m, self.world.yaw_rad)
    }

    pub(crate) fn dead_reckoning(&self) -> Pose2 {
        let dr = &self.estimator.dead_reckoning;
        (dr.x_m, dr.y_m, dr.theta_rad)
    }

    pub(crate) fn idle(&mut self, seconds: f64) {
        self.controller
            .on_setpoint(&HeadingSetpoint {
                mode: setpoint_mode::STOP,
                ..HeadingSetpoint::default()
            })
            .expect("a valid setpoint");
        for _ in 0..(seconds * 1e9 / STEP_NS as f64) as usize {
            self.step();
        }
    }

    /// Drives one UMBmark square steered by the fused pose; false if a turn timed out.
    pub(crate) fn square(&mut self, side_m: f64, speed_mm_s: f64, counter_clockwise: bool) -> bool {
        let mut square = Square::new(side_m, speed_mm_s, counter_clockwise);
        loop {
            self.step();
            match square.step(&self.fused, self.now_ns) {
                Step::Send(setpoint) => self
                    .controller
                    .on_setpoint(&setpoint)
                    .expect("a valid setpoint"),
                Step::Wait => {}
                Step::Done => return true,
                Step::TurnTimedOut => return false,
            }
        }
    }

    pub(crate) fn calibration(&self) -> Calibration {
        self.estimator.ekf.calibration()
    }
}
