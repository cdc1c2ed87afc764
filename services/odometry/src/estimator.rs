//! The estimator: wheel gates → dead reckoning and EKF prediction; compass → EKF update.
//! Fed samples only (their own times), so the same inputs give bit-identical outputs.

use crate::ekf::{
    CompassOutcome, Covariance, DIAMETER_RATIO, Ekf, EkfParams, STATES, WHEELBASE_SCALE,
};
use crate::glitch::{GlitchParams, Verdict, WheelGate};
use crate::kinematics::{Calibration, DeadReckoning, wrap_angle};
use reckon_ipc_types::constants::MM_PER_COUNT;
use reckon_ipc_types::{
    Compass, Create2Sensors, Pose, estimator_kind, link_state, rejection_reason,
};

/// Counters published with each pose.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Encoder readings rejected, all reasons.
    pub glitches_rejected: u32,
    /// … beyond the physical bound.
    pub bound_rejections: u32,
    /// … inconsistent with the command.
    pub command_rejections: u32,
    /// Persistent jumps re-baselined.
    pub rebaselines: u32,
    /// Compass samples fused.
    pub compass_accepted: u32,
    /// Compass samples rejected.
    pub compass_rejected: u32,
    /// Heading resets after a gate lock-out.
    pub compass_resets: u32,
    /// Last rejection reason.
    pub last_rejection_reason: u8,
}

/// The calibration the estimator starts from (`[odometry.calibration]`) and how sure it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationPrior {
    /// E_d and E_b.
    pub calibration: Calibration,
    /// Standard deviations of E_d and E_b: where the online estimation starts.
    pub sigma: [f64; 2],
}

impl Default for CalibrationPrior {
    /// Nominal, uncalibrated: E_d within ±1 %, E_b within ±5 % (1σ).
    fn default() -> Self {
        Self {
            calibration: Calibration::NOMINAL,
            sigma: [0.01, 0.05],
        }
    }
}

/// Both estimates after one sensor sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimates {
    /// Corrected dead reckoning (`odometry/dead_reckoning`).
    pub dead_reckoning: Pose,
    /// The EKF (`odometry/fused`).
    pub fused: Pose,
}

/// The whole estimator state. Everything needed to resume is in here (see `checkpoint`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimator {
    /// Gate settings.
    pub glitch: GlitchParams,
    /// Filter settings.
    pub ekf_params: EkfParams,
    /// Left and right wheel gates; `None` before the first sample.
    pub gates: Option<[WheelGate; 2]>,
    /// The configured calibration: dead reckoning applies it, the EKF starts from it.
    pub prior: CalibrationPrior,
    /// Dead reckoning.
    pub dead_reckoning: DeadReckoning,
    /// The EKF.
    pub ekf: Ekf,
    /// EKF odometer [m].
    pub fused_odometer_m: f64,
    /// Counters.
    pub counters: Counters,
    /// Time of the last sensor sample [ns].
    pub last_sensor_ns: u64,
    /// Last compass innovation [rad] and NIS.
    pub last_innovation: (f64, f64),
    /// Speeds of the last step (forward [m/s], yaw rate [rad/s]).
    pub speeds: (f64, f64),
    /// Each wheel's speed as the motors follow the commands (first order,
    /// `MOTOR_TIME_CONSTANT_S`) [mm/s]: which way the wheel really turns while the encoder
    /// counts in the commanded direction. Not checkpointed (it forgets within 0.2 s).
    pub wheel_motion_mm_s: [f64; 2],
    /// True when restored from a checkpoint and no sample has been seen since: the first
    /// increment covers the downtime and is judged by the physical bound only.
    pub catching_up: bool,
}

impl Default for Estimator {
    fn default() -> Self {
        Self::new(GlitchParams::default(), EkfParams::default())
    }
}

impl Estimator {
    /// An estimator at the origin, facing +x, with the nominal calibration.
    pub fn new(glitch: GlitchParams, ekf_params: EkfParams) -> Self {
        Self::with_prior(glitch, ekf_params, CalibrationPrior::default())
    }

    /// An estimator at the origin, facing +x, starting from the calibration `prior`.
    pub fn with_prior(
        glitch: GlitchParams,
        ekf_params: EkfParams,
        prior: CalibrationPrior,
    ) -> Self {
        let prior = CalibrationPrior {
            calibration: prior.calibration.bounded(),
            sigma: prior
                .sigma
                .map(|s| if s.is_finite() { s.abs() } else { 0.0 }),
        };
        Self {
            glitch,
            ekf_params,
            gates: None,
            prior,
            dead_reckoning: DeadReckoning::default(),
            ekf: Ekf::new(&prior.calibration, prior.sigma),
            fused_odometer_m: 0.0,
            counters: Counters::default(),
            last_sensor_ns: 0,
            last_innovation: (0.0, 0.0),
            speeds: (0.0, 0.0),
            wheel_motion_mm_s: [0.0; 2],
            catching_up: false,
        }
    }

    /// +1 where a wheel's counts mean what they say, −1 where the wheel still turns against
    /// the direction the encoder counts in (the command went to zero, which counts up, or
    /// changed sign, while the wheel was still turning the other way).
    fn wheel_directions(&mut self, requested_mm_s: [f64; 2], dt_s: f64) -> [f64; 2] {
        use reckon_ipc_types::constants::{MOTOR_TIME_CONSTANT_S, WHEEL_SPEED_STEP_MM_S};
        // Slower than this the wheel is taken to be at rest (no correction).
        const MOVING_MM_S: f64 = 0.5;
        let mut directions = [1.0; 2];
        for (index, direction) in directions.iter_mut().enumerate() {
            // The Create's speed controller works in steps of ~28.5 mm/s: a smaller command is
            // a zero, which counts up.
            let requested = if requested_mm_s[index].is_finite() {
                (requested_mm_s[index] / WHEEL_SPEED_STEP_MM_S).round() * WHEEL_SPEED_STEP_MM_S
            } else {
                0.0
            };
            let counted = if requested < 0.0 { -1.0 } else { 1.0 };
            let alpha = if dt_s.is_finite() && dt_s > 0.0 {
                1.0 - (-dt_s / MOTOR_TIME_CONSTANT_S).exp()
            } else {
                0.0
            };
            // The wheel's speed at the end of the step, as the motor followed the command.
            let before = self.wheel_motion_mm_s[index];
            let motion = before + (requested - before) * alpha;
            self.wheel_motion_mm_s[index] = motion;
            if motion.abs() > MOVING_MM_S && motion.signum() != counted {
                *direction = -1.0;
            }
        }
        directions
    }

    fn count_rejection(&mut self, reason: u8) {
        self.counters.glitches_rejected += 1;
        self.counters.last_rejection_reason = reason;
        match reason {
            rejection_reason::PHYSICAL_BOUND => self.counters.bound_rejections += 1,
            rejection_reason::COMMAND_MISMATCH => self.counters.command_rejections += 1,
            _ => {}
        }
    }

    /// One sensor sample. `None` until a first sample set the baseline, while the link is
    /// not up, and for a sample not newer than the last one used (a frame that a promoted
    /// standby finds queued but its predecessor, whose checkpoint it resumed, already counted).
    pub fn on_sensors(&mut self, sample: &Create2Sensors) -> Option<Estimates> {
        if sample.link_state != link_state::UP {
            return None;
        }
        let now = sample.header.acquired_ns;
        if self.gates.is_some() && now <= self.last_sensor_ns {
            return None;
        }
        let Some(gates) = self.gates.as_mut() else {
            self.gates = Some([
                WheelGate::new(sample.left_encoder_counts, now),
                WheelGate::new(sample.right_encoder_counts, now),
            ]);
            self.last_sensor_ns = now;
            return Some(self.estimates());
        };
        let dt_s = now.saturating_sub(self.last_sensor_ns) as f64 * 1e-9;
        let gate_open = sample.bumper_pressed() || sample.wheel_dropped() || self.catching_up;
        self.catching_up = false;
        let params = self.glitch;
        let left = gates[0].judge(
            &params,
            sample.left_encoder_counts,
            now,
            f64::from(sample.requested_left_mm_s),
            gate_open,
        );
        let right = gates[1].judge(
            &params,
            sample.right_encoder_counts,
            now,
            f64::from(sample.requested_right_mm_s),
            gate_open,
        );
        let mut travel = [0.0f64; 2];
        let requested = [
            f64::from(sample.requested_left_mm_s),
            f64::from(sample.requested_right_mm_s),
        ];
        let directions = self.wheel_directions(requested, dt_s);
        for (index, verdict) in [left, right].into_iter().enumerate() {
            match verdict {
                Verdict::Accepted(counts) => travel[index] = f64::from(counts) * MM_PER_COUNT,
                Verdict::Rebaselined(counts) => {
                    travel[index] = f64::from(counts) * MM_PER_COUNT;
                    self.counters.rebaselines += 1;
                    self.counters.last_rejection_reason = rejection_reason::REBASELINED;
                }
                Verdict::Rejected(reason) => self.count_rejection(reason),
            }
            travel[index] *= directions[index];
        }
        self.dead_reckoning
            .step(&self.prior.calibration, travel[0], travel[1]);
        let (ds, dtheta) = self.ekf.calibration().motion(travel[0], travel[1]);
        self.ekf
            .predict(&self.ekf_params, travel[0], travel[1], dt_s);
        self.fused_odometer_m += ds.abs() / 1000.0;
        if dt_s > 0.0 {
            self.speeds = (ds / 1000.0 / dt_s, dtheta / dt_s);
        }
        self.last_sensor_ns = now;
        Some(self.estimates())
    }

    /// One compass sample.
    pub fn on_compass(&mut self, sample: &Compass) -> CompassOutcome {
        let outcome = self.ekf.update_compass(
            &self.ekf_params,
            sample.yaw_rad,
            f64::from(sample.yaw_variance_rad2),
            f64::from(sample.field_norm_ratio),
            sample.valid == 1,
            sample.header.acquired_ns,
        );
        match outcome {
            CompassOutcome::Accepted {
                innovation_rad,
                nis,
            } => {
                self.counters.compass_accepted += 1;
                self.last_innovation = (innovation_rad, nis);
            }
            CompassOutcome::Reset { innovation_rad } => {
                self.counters.compass_resets += 1;
                self.counters.compass_accepted += 1;
                self.last_innovation = (innovation_rad, 0.0);
            }
            CompassOutcome::Gated {
                innovation_rad,
                nis,
            } => {
                self.counters.compass_rejected += 1;
                self.counters.last_rejection_reason = rejection_reason::COMPASS_GATE;
                self.last_innovation = (innovation_rad, nis);
            }
            CompassOutcome::FieldDisturbed => {
                self.counters.compass_rejected += 1;
                self.counters.last_rejection_reason = rejection_reason::COMPASS_FIELD;
            }
            CompassOutcome::Invalid | CompassOutcome::NotPositiveDefinite => {
                self.counters.compass_rejected += 1;
                self.counters.last_rejection_reason = rejection_reason::COMPASS_INVALID;
            }
        }
        outcome
    }

    /// The estimator the `[odometry]` table of the configuration describes (the service and
    /// `reckon replay --through odometry` build it the same way): its wheel noise, whether the
    /// calibration learns online, and the calibration it starts from.
    pub fn configured(config: &reckon_config::odometry::OdometryConfig) -> Self {
        let params = EkfParams {
            wheel_noise_fraction: config.wheel_noise_fraction,
            ..EkfParams::default()
        };
        let table = config.calibration;
        let prior = CalibrationPrior {
            calibration: Calibration {
                diameter_ratio: table.diameter_ratio,
                wheelbase_scale: table.wheelbase_scale,
            },
            sigma: [table.diameter_ratio_sigma, table.wheelbase_scale_sigma],
        };
        if config.online_calibration {
            Self::with_prior(GlitchParams::default(), params, prior)
        } else {
            let frozen = CalibrationPrior {
                sigma: [0.0; 2],
                ..prior
            };
            Self::with_prior(GlitchParams::default(), params.frozen(), frozen)
        }
    }

    /// Takes a new configured calibration (after `reckon calibrate odometry` and a restart
    /// from a checkpoint): when it differs from the one this estimator started from, dead
    /// reckoning applies it from now on and the EKF's calibration states restart from it.
    /// True when it changed.
    pub fn reconfigure(&mut self, prior: CalibrationPrior) -> bool {
        let fresh = Self::with_prior(self.glitch, self.ekf_params, prior).prior;
        if fresh == self.prior {
            return false;
        }
        self.prior = fresh;
        self.ekf.reset_calibration(&fresh.calibration, fresh.sigma);
        true
    }

    fn pose(
        &self,
        kind: u8,
        (x, y, theta): (f64, f64, f64),
        odometer: f64,
        covariance: &Covariance,
        calibration: (Calibration, [f64; 2]),
    ) -> Pose {
        let c = &self.counters;
        let mut flat = [0.0; 9];
        for row in 0..3 {
            for col in 0..3 {
                flat[row * 3 + col] = covariance[(row, col)];
            }
        }
        let (calibration, variance) = calibration;
        Pose {
            diameter_ratio: calibration.diameter_ratio,
            diameter_ratio_variance: variance[0],
            wheelbase_scale: calibration.wheelbase_scale,
            wheelbase_scale_variance: variance[1],
            x_m: x,
            y_m: y,
            yaw_rad: wrap_angle(theta),
            linear_speed_m_s: self.speeds.0,
            yaw_rate_rad_s: self.speeds.1,
            covariance: flat,
            odometer_m: odometer,
            compass_innovation_rad: self.last_innovation.0,
            compass_nis: self.last_innovation.1,
            glitches_rejected: c.glitches_rejected,
            bound_rejections: c.bound_rejections,
            command_rejections: c.command_rejections,
            rebaselines: c.rebaselines,
            compass_accepted: c.compass_accepted,
            compass_rejected: c.compass_rejected,
            compass_resets: c.compass_resets,
            last_rejection_reason: c.last_rejection_reason,
            valid: 1,
            estimator: kind,
            ..Pose::default()
        }
    }

    fn estimates(&self) -> Estimates {
        let dr = &self.dead_reckoning;
        // Dead reckoning carries no filter; its covariance is left at zero, and its calibration
        // is the configured one, fixed.
        let dead_reckoning = self.pose(
            estimator_kind::DEAD_RECKONING,
            (dr.x_m, dr.y_m, dr.theta_rad),
            dr.odometer_m,
            &Covariance::zeros(),
            (self.prior.calibration, [0.0; 2]),
        );
        let s = self.ekf.state;
        let p = &self.ekf.covariance;
        let fused = self.pose(
            estimator_kind::FUSED,
            (s[0], s[1], s[2]),
            self.fused_odometer_m,
            p,
            (
                self.ekf.calibration(),
                [
                    p[(DIAMETER_RATIO, DIAMETER_RATIO)],
                    p[(WHEELBASE_SCALE, WHEELBASE_SCALE)],
                ],
            ),
        );
        Estimates {
            dead_reckoning,
            fused,
        }
    }
}

/// Size of a serialised checkpoint [bytes].
pub const CHECKPOINT_BYTES: usize = 8 * CHECKPOINT_WORDS;
// Magic, two sequences, the gates (a flag and 3 words each), dead reckoning (4), the EKF's state
// and covariance, the odometer, 4 counter pairs, the sensor time, the innovation (2), the speeds
// (2), the prior (4) and the checksum.
const CHECKPOINT_WORDS: usize =
    3 + 1 + 6 + 4 + STATES + STATES * STATES + 1 + 4 + 1 + 2 + 2 + 4 + 1;
const CHECKPOINT_MAGIC: u64 = 0x5245_434b_4f44_4f32; // "RECKODO2"
// Version 1, still read: written before the calibration states (2026-12-15 and earlier).
const V1_WORDS: usize = 48;
const V1_BYTES: usize = 8 * V1_WORDS;
const V1_MAGIC: u64 = 0x5245_434b_4f44_4f31; // "RECKODO1"

/// Why a checkpoint could not be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointError {
    /// Wrong size.
    Length(usize),
    /// Not a checkpoint of this version.
    Magic,
    /// The checksum does not match (torn or damaged).
    Checksum,
}

impl std::fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Length(n) => write!(
                f,
                "{n} bytes, expected {CHECKPOINT_BYTES} (or {V1_BYTES}, version 1)"
            ),
            Self::Magic => write!(f, "not a reckon odometry checkpoint (version 1 or 2)"),
            Self::Checksum => write!(f, "checksum mismatch (damaged or torn)"),
        }
    }
}

fn checksum(words: &[u64]) -> u64 {
    let mut hash = reckon_ipc_types::layout::Fnv1a::default();
    for word in words {
        hash.write(&word.to_le_bytes());
    }
    hash.finish()
}

/// What the service resumes from: the estimator and the next sequence numbers of its topics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checkpoint {
    /// The estimator.
    pub estimator: Estimator,
    /// Next sequence number of `odometry/dead_reckoning`.
    pub next_dead_reckoning_sequence: u64,
    /// Next sequence number of `odometry/fused`.
    pub next_fused_sequence: u64,
}

impl Checkpoint {
    /// Serialises into `out` without allocating.
    pub fn write(&self, out: &mut [u8; CHECKPOINT_BYTES]) {
        let e = &self.estimator;
        let mut words = [0u64; CHECKPOINT_WORDS];
        let mut i = 0;
        let mut put = |value: u64| {
            words[i] = value;
            i += 1;
        };
        put(CHECKPOINT_MAGIC);
        put(self.next_dead_reckoning_sequence);
        put(self.next_fused_sequence);
        put(u64::from(e.gates.is_some()));
        let gates = e.gates.unwrap_or([WheelGate::new(0, 0); 2]);
        for gate in gates {
            put(u64::from(gate.accepted_counts));
            put(gate.accepted_ns);
            put(gate.last_command_mm_s.to_bits());
        }
        for value in [
            e.dead_reckoning.x_m,
            e.dead_reckoning.y_m,
            e.dead_reckoning.theta_rad,
            e.dead_reckoning.odometer_m,
        ] {
            put(value.to_bits());
        }
        for value in e.ekf.state.iter() {
            put(value.to_bits());
        }
        for value in e.ekf.covariance.iter() {
            put(value.to_bits());
        }
        put(e.fused_odometer_m.to_bits());
        let c = &e.counters;
        put(u64::from(c.glitches_rejected) | (u64::from(c.bound_rejections) << 32));
        put(u64::from(c.command_rejections) | (u64::from(c.rebaselines) << 32));
        put(u64::from(c.compass_accepted) | (u64::from(c.compass_rejected) << 32));
        put(u64::from(c.compass_resets) | (u64::from(c.last_rejection_reason) << 32));
        put(e.last_sensor_ns);
        put(e.last_innovation.0.to_bits());
        put(e.last_innovation.1.to_bits());
        put(e.speeds.0.to_bits());
        put(e.speeds.1.to_bits());
        put(e.prior.calibration.diameter_ratio.to_bits());
        put(e.prior.calibration.wheelbase_scale.to_bits());
        put(e.prior.sigma[0].to_bits());
        put(e.prior.sigma[1].to_bits());
        debug_assert_eq!(i, CHECKPOINT_WORDS - 1);
        let sum = checksum(&words[..CHECKPOINT_WORDS - 1]);
        words[CHECKPOINT_WORDS - 1] = sum;
        for (chunk, word) in out.chunks_exact_mut(8).zip(words) {
            chunk.copy_from_slice(&word.to_le_bytes());
        }
    }

    /// Parses a checkpoint; the estimator resumes in catch-up mode.
    pub fn read(
        bytes: &[u8],
        glitch: GlitchParams,
        ekf_params: EkfParams,
    ) -> Result<Self, CheckpointError> {
        // Version 1 (before the calibration states): 48 words, a 3-state EKF, no prior.
        let (length, magic, states) = match bytes.len() {
            CHECKPOINT_BYTES => (CHECKPOINT_WORDS, CHECKPOINT_MAGIC, STATES),
            V1_BYTES => (V1_WORDS, V1_MAGIC, 3),
            other => return Err(CheckpointError::Length(other)),
        };
        let mut words = [0u64; CHECKPOINT_WORDS];
        for (word, chunk) in words.iter_mut().zip(bytes.chunks_exact(8)) {
            let mut le = [0u8; 8];
            le.copy_from_slice(chunk);
            *word = u64::from_le_bytes(le);
        }
        if words[0] != magic {
            return Err(CheckpointError::Magic);
        }
        if checksum(&words[..length - 1]) != words[length - 1] {
            return Err(CheckpointError::Checksum);
        }
        let mut i = 1;
        let mut take = || {
            let value = words[i];
            i += 1;
            value
        };
        let next_dead_reckoning_sequence = take();
        let next_fused_sequence = take();
        let has_gates = take() == 1;
        let mut gates = [WheelGate::new(0, 0); 2];
        for gate in &mut gates {
            gate.accepted_counts = take() as u16;
            gate.accepted_ns = take();
            gate.last_command_mm_s = f64::from_bits(take());
        }
        let mut estimator = Estimator::new(glitch, ekf_params);
        estimator.gates = has_gates.then_some(gates);
        estimator.dead_reckoning = DeadReckoning {
            x_m: f64::from_bits(take()),
            y_m: f64::from_bits(take()),
            theta_rad: f64::from_bits(take()),
            odometer_m: f64::from_bits(take()),
        };
        // A version-1 checkpoint fills the pose block; its calibration states stay nominal
        // and certain, and the configured prior replaces them (`reconfigure`).
        let mut state = Ekf::default().state;
        for index in 0..states {
            state[index] = f64::from_bits(take());
        }
        let mut covariance = Covariance::zeros();
        for col in 0..states {
            for row in 0..states {
                covariance[(row, col)] = f64::from_bits(take());
            }
        }
        estimator.ekf = Ekf {
            state,
            covariance,
            gated_since_ns: None,
            learn_after_ns: 0,
            outliers_in_row: 0,
            holding_off: false,
        };
        estimator.ekf.bound_calibration();
        estimator.fused_odometer_m = f64::from_bits(take());
        let pairs: [u64; 4] = [take(), take(), take(), take()];
        estimator.counters = Counters {
            glitches_rejected: pairs[0] as u32,
            bound_rejections: (pairs[0] >> 32) as u32,
            command_rejections: pairs[1] as u32,
            rebaselines: (pairs[1] >> 32) as u32,
            compass_accepted: pairs[2] as u32,
            compass_rejected: (pairs[2] >> 32) as u32,
            compass_resets: pairs[3] as u32,
            last_rejection_reason: (pairs[3] >> 32) as u8,
        };
        estimator.last_sensor_ns = take();
        estimator.last_innovation = (f64::from_bits(take()), f64::from_bits(take()));
        estimator.speeds = (f64::from_bits(take()), f64::from_bits(take()));
        estimator.prior = if states == STATES {
            CalibrationPrior {
                calibration: Calibration {
                    diameter_ratio: f64::from_bits(take()),
                    wheelbase_scale: f64::from_bits(take()),
                },
                sigma: [f64::from_bits(take()), f64::from_bits(take())],
            }
        } else {
            CalibrationPrior {
                calibration: Calibration::NOMINAL,
                sigma: [0.0; 2],
            }
        };
        estimator.catching_up = has_gates;
        Ok(Self {
            estimator,
            next_dead_reckoning_sequence,
            next_fused_sequence,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensors(left: u16, right: u16, t_ns: u64, command: i16) -> Create2Sensors {
        let mut s = Create2Sensors {
            left_encoder_counts: left,
            right_encoder_counts: right,
            requested_left_mm_s: command,
            requested_right_mm_s: command,
            link_state: link_state::UP,
            ..Create2Sensors::default()
        };
        s.header.acquired_ns = t_ns;
        s
    }

    #[test]
    fn a_frame_not_newer_than_the_last_one_used_is_ignored() {
        let mut estimator = Estimator::default();
        let frame = |i: u64| sensors((i * 7) as u16, (i * 7) as u16, i * 15_000_000, 200);
        for i in 0..10 {
            estimator.on_sensors(&frame(i));
        }
        let before_m = estimator.dead_reckoning.x_m;
        // Frames that a promoted standby finds queued but its checkpoint already counted.
        for i in [5, 9] {
            assert!(estimator.on_sensors(&frame(i)).is_none());
        }
        assert_eq!(estimator.dead_reckoning.x_m, before_m);
        assert!(estimator.on_sensors(&frame(10)).is_some());
        let step_m = 7.0 * MM_PER_COUNT / 1000.0;
        assert!((estimator.dead_reckoning.x_m - before_m - step_m).abs() < 1e-12);
    }

    #[test]
    fn straight_driving_across_the_wrap_in_both_directions() {
        for (start, step, command) in [(65000u16, 7i32, 200i16), (500u16, -7i32, -200i16)] {
            let mut estimator = Estimator::default();
            let mut counts = start;
            for i in 0..300u64 {
                estimator.on_sensors(&sensors(counts, counts, i * 15_000_000, command));
                counts = (i32::from(counts) + step).rem_euclid(65536) as u16;
            }
            let expected_m = 299.0 * 7.0 * MM_PER_COUNT / 1000.0 * f64::from(step.signum());
            let pose = estimator.dead_reckoning;
            assert!(
                (pose.x_m - expected_m).abs() < 1e-9,
                "{} vs {expected_m}",
                pose.x_m
            );
            assert_eq!(estimator.counters.glitches_rejected, 0);
        }
    }

    #[test]
    fn checkpoints_round_trip_and_damage_is_detected() {
        let mut estimator = Estimator::default();
        for i in 0..50u64 {
            estimator.on_sensors(&sensors(
                (i * 7) as u16,
                (i * 8) as u16,
                i * 15_000_000,
                200,
            ));
        }
        let checkpoint = Checkpoint {
            estimator,
            next_dead_reckoning_sequence: 51,
            next_fused_sequence: 51,
        };
        let mut bytes = [0u8; CHECKPOINT_BYTES];
        checkpoint.write(&mut bytes);
        let back = Checkpoint::read(&bytes, GlitchParams::default(), EkfParams::default()).unwrap();
        assert_eq!(back.estimator.dead_reckoning, estimator.dead_reckoning);
        assert_eq!(back.estimator.ekf.state, estimator.ekf.state);
        assert_eq!(
            back.estimator.gates.unwrap()[1].accepted_counts,
            estimator.gates.unwrap()[1].accepted_counts
        );
        assert_eq!(back.next_fused_sequence, 51);
        bytes[100] ^= 1;
        assert_eq!(
            Checkpoint::read(&bytes, GlitchParams::default(), EkfParams::default()),
            Err(CheckpointError::Checksum)
        );
        assert_eq!(
            Checkpoint::read(&bytes[..10], GlitchParams::default(), EkfParams::default()),
            Err(CheckpointError::Length(10))
        );
    }

    #[test]
    fn the_calibration_survives_a_checkpoint_and_a_new_one_from_the_config_replaces_it() {
        let mut config = reckon_config::odometry::OdometryConfig::default();
        config.calibration.diameter_ratio = 0.992;
        config.calibration.wheelbase_scale = 1.03;
        let mut estimator = Estimator::configured(&config);
        assert_eq!(estimator.dead_reckoning, DeadReckoning::default());
        for i in 0..50u64 {
            estimator.on_sensors(&sensors(
                (i * 7) as u16,
                (i * 7) as u16,
                i * 15_000_000,
                200,
            ));
        }
        // Equal counts with E_d < 1: the left wheel is the larger, dead reckoning turns right.
        assert!(estimator.dead_reckoning.theta_rad < 0.0);
        estimator.ekf.state[crate::ekf::WHEELBASE_SCALE] = 1.031; // as if learned online
        let mut bytes = [0u8; CHECKPOINT_BYTES];
        Checkpoint {
            estimator,
            next_dead_reckoning_sequence: 1,
            next_fused_sequence: 1,
        }
        .write(&mut bytes);
        let mut back = Checkpoint::read(&bytes, estimator.glitch, estimator.ekf_params)
            .unwrap()
            .estimator;
        assert_eq!(back.prior, estimator.prior);
        assert_eq!(back.ekf.calibration().wheelbase_scale, 1.031);
        // The same configuration keeps what was learned; a new one takes over, the pose stays.
        assert!(!back.reconfigure(Estimator::configured(&config).prior));
        assert_eq!(back.ekf.calibration().wheelbase_scale, 1.031);
        config.calibration.wheelbase_scale = 1.02;
        assert!(back.reconfigure(Estimator::configured(&config).prior));
        assert_eq!(back.ekf.calibration().wheelbase_scale, 1.02);
        assert_eq!(back.prior.calibration.wheelbase_scale, 1.02);
        assert_eq!(back.dead_reckoning, estimator.dead_reckoning);
        // Online estimation off: the calibration states are frozen.
        config.online_calibration = false;
        let frozen = Estimator::configured(&config);
        assert!(!frozen.ekf_params.learns());
        assert_eq!(
            frozen.ekf.covariance[(crate::ekf::DIAMETER_RATIO, crate::ekf::DIAMETER_RATIO)],
            0.0
        );
    }

    #[test]
    fn a_version_1_checkpoint_still_resumes_the_pose() {
        // Version 1 as it was written: magic, sequences, gates, dead reckoning, a 3-state EKF
        // (state, covariance column by column), odometer, counters, time, innovation, speeds,
        // zeros up to word 47, the checksum in word 47.
        let mut words = [0u64; V1_WORDS];
        let values: Vec<u64> = [
            vec![V1_MAGIC, 12, 13, 1],
            vec![
                700,
                5_000_000,
                200f64.to_bits(),
                710,
                5_000_000,
                200f64.to_bits(),
            ],
            [1.5f64, -0.25, 0.1, 2.0]
                .iter()
                .map(|v| v.to_bits())
                .collect(),
            [1.49f64, -0.24, 0.11].iter().map(|v| v.to_bits()).collect(),
            [1e-4f64, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-5]
                .iter()
                .map(|v| v.to_bits())
                .collect(),
            vec![2.01f64.to_bits(), 3 | (1 << 32), 0, 40, 0, 5_000_000],
            [0.0f64, 0.0, 0.2, 0.0]
                .iter()
                .map(|v| v.to_bits())
                .collect(),
        ]
        .concat();
        words[..values.len()].copy_from_slice(&values);
        words[V1_WORDS - 1] = checksum(&words[..V1_WORDS - 1]);
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        let mut back =
            Checkpoint::read(&bytes, GlitchParams::default(), EkfParams::default()).unwrap();
        assert_eq!(back.next_fused_sequence, 13);
        assert_eq!(back.estimator.dead_reckoning.x_m, 1.5);
        assert_eq!(back.estimator.ekf.state[2], 0.11);
        assert_eq!(back.estimator.ekf.covariance[(2, 2)], 1e-5);
        assert_eq!(back.estimator.counters.glitches_rejected, 3);
        assert_eq!(back.estimator.ekf.calibration(), Calibration::NOMINAL);
        // The configured calibration takes over from the nominal one.
        assert!(back.estimator.reconfigure(CalibrationPrior::default()));
        assert_eq!(back.estimator.dead_reckoning.x_m, 1.5);
    }

    #[test]
    fn a_restored_estimator_catches_up_the_distance_driven_while_it_was_down() {
        let mut estimator = Estimator::default();
        for i in 0..100u64 {
            estimator.on_sensors(&sensors(
                (i * 7) as u16,
                (i * 7) as u16,
                i * 15_000_000,
                200,
            ));
        }
        let mut bytes = [0u8; CHECKPOINT_BYTES];
        Checkpoint {
            estimator,
            next_dead_reckoning_sequence: 1,
            next_fused_sequence: 1,
        }
        .write(&mut bytes);
        // Down for 2 s (133 frames) while driving on.
        let mut restored = Checkpoint::read(&bytes, GlitchParams::default(), EkfParams::default())
            .unwrap()
            .estimator;
        let mut uninterrupted = estimator;
        for i in 100..400u64 {
            let sample = sensors((i * 7) as u16, (i * 7) as u16, i * 15_000_000, 200);
            uninterrupted.on_sensors(&sample);
            if i >= 233 {
                restored.on_sensors(&sample);
            }
        }
        assert!((restored.dead_reckoning.x_m - uninterrupted.dead_reckoning.x_m).abs() < 1e-9);
        assert!((restored.ekf.state[0] - uninterrupted.ekf.state[0]).abs() < 0.01);
    }

    #[test]
    fn the_same_inputs_give_bit_identical_outputs() {
        let run = || {
            let mut estimator = Estimator::default();
            let mut outputs = Vec::new();
            for i in 0..500u64 {
                let glitch = if i % 37 == 0 { 300 } else { 0 };
                let sample = sensors((i * 7 + glitch) as u16, (i * 8) as u16, i * 15_000_000, 200);
                outputs.push(estimator.on_sensors(&sample).map(|e| e.fused));
                let mut compass = Compass {
                    yaw_rad: 0.01 * (i as f64).sin(),
                    valid: 1,
                    field_norm_ratio: 1.0,
                    ..Compass::default()
                };
                compass.header.acquired_ns = i * 15_000_000 + 7_000_000;
                estimator.on_compass(&compass);
            }
            outputs
        };
        let (a, b) = (run(), run());
        let bits = |v: &Vec<Option<Pose>>| {
            v.iter()
                .flatten()
                .map(|p| (p.x_m.to_bits(), p.y_m.to_bits(), p.yaw_rad.to_bits()))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
    }

    mod properties {
        //! Arbitrary sensor frames (any counters, commands, times, link states) and compass
        //! samples (NaN, ±inf, any variance and field ratio): never a panic, and every pose the
        //! estimator publishes is finite.
        use super::*;
        use proptest::prelude::*;
        use reckon_ipc_types::hostile::{f32_around, f64_around};

        fn finite(pose: &Pose) -> bool {
            [
                pose.x_m,
                pose.y_m,
                pose.yaw_rad,
                pose.linear_speed_m_s,
                pose.yaw_rate_rad_s,
            ]
            .iter()
            .chain(pose.covariance.iter())
            .all(|v| v.is_finite())
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn the_estimator_never_panics_and_its_poses_are_finite(
                frames in proptest::collection::vec(
                    (any::<u16>(), any::<u16>(), any::<i16>(), any::<i16>(), 0u64..10_000_000_000, any::<u8>(), 0u8..4),
                    1..6,
                ),
                compass in proptest::collection::vec((f64_around(-4.0, 4.0), f32_around(0.0, 2.0), f32_around(0.0, 2.0), any::<u8>(), any::<u64>()), 0..4),
            ) {
                let mut estimator = Estimator::default();
                let mut t = 0u64;
                for (left, right, req_left, req_right, step_ns, bumps, link) in frames {
                    t = t.saturating_add(step_ns);
                    let mut sample = Create2Sensors {
                        left_encoder_counts: left,
                        right_encoder_counts: right,
                        requested_left_mm_s: req_left,
                        requested_right_mm_s: req_right,
                        bumps_wheel_drops: bumps,
                        link_state: if link == 0 { link_state::UP } else { link },
                        ..Create2Sensors::default()
                    };
                    sample.header.acquired_ns = t;
                    if let Some(estimates) = estimator.on_sensors(&sample) {
                        prop_assert!(finite(&estimates.fused), "{:?}", estimates.fused);
                        prop_assert!(finite(&estimates.dead_reckoning), "{:?}", estimates.dead_reckoning);
                    }
                }
                for (yaw, variance, ratio, valid, at_ns) in compass {
                    let mut sample = Compass {
                        yaw_rad: yaw,
                        yaw_variance_rad2: variance,
                        field_norm_ratio: ratio,
                        valid,
                        ..Compass::default()
                    };
                    sample.header.acquired_ns = at_ns;
                    let _ = estimator.on_compass(&sample);
                    prop_assert!(estimator.ekf.state.iter().all(|v| v.is_finite()), "{:?}", estimator.ekf.state);
                    prop_assert!(estimator.ekf.covariance.iter().all(|v| v.is_finite()));
                }
            }
        }
    }
}
