//! Differential-drive physics of the Create 2, with its noise models. Pure: fed time steps.

use crate::rng::Rng;
use reckon_ipc_types::constants::{
    COUNTS_PER_MM, MAX_WHEEL_SPEED_MM_S, WHEEL_BASE_MM, WHEEL_SPEED_STEP_MM_S,
};

/// Noise and imperfections, each off (0 / 1.0) by default except what the real robot does
/// always (speed quantisation, motor lag).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldParams {
    /// Seed of every random choice.
    pub seed: u64,
    /// Quantise wheel speeds to steps of ~28.5 mm/s, as the Create's speed controller does.
    pub quantise_speed: bool,
    /// Motor response time constant [s].
    pub motor_lag_s: f64,
    /// Effective left wheel diameter / nominal (the paper's drift: e.g. 0.995).
    pub left_diameter_scale: f64,
    /// Effective right wheel diameter / nominal.
    pub right_diameter_scale: f64,
    /// Effective wheelbase / nominal: the wheels' contact points are this much farther apart
    /// than the data sheet's 235 mm (tyre width, a soft floor), so the robot turns this much
    /// slower than its encoders say (e.g. 1.03: a measured 360° spin is 350° in truth).
    pub wheelbase_scale: f64,
    /// Carpet-like drift: the floor pushes the robot this fraction of the distance it drives
    /// along `carpet_grain_rad`, unseen by the encoders (e.g. 0.001 = 1 mm per metre).
    pub carpet_drift: f64,
    /// Direction the carpet pushes, in the world frame [rad].
    pub carpet_grain_rad: f64,
    /// Relative standard deviation of wheel speed over the ground, per step.
    pub speed_noise: f64,
    /// Mean fraction of wheel rotation lost to slip on rough ground.
    pub slip: f64,
    /// Probability per reading and wheel of an encoder glitch (a jump of 40–600 counts).
    pub glitch_rate: f64,
    /// Fraction of glitches that persist (the counter stays shifted).
    pub persistent_glitch_fraction: f64,
    /// Initial left encoder register (to cross the wrap early).
    pub left_encoder_start: u16,
    /// Initial right encoder register.
    pub right_encoder_start: u16,
}

impl Default for WorldParams {
    fn default() -> Self {
        Self {
            seed: 1,
            quantise_speed: true,
            motor_lag_s: reckon_ipc_types::constants::MOTOR_TIME_CONSTANT_S,
            left_diameter_scale: 1.0,
            right_diameter_scale: 1.0,
            wheelbase_scale: 1.0,
            carpet_drift: 0.0,
            carpet_grain_rad: 0.0,
            speed_noise: 0.0,
            slip: 0.0,
            glitch_rate: 0.0,
            persistent_glitch_fraction: 0.3,
            left_encoder_start: 0,
            right_encoder_start: 0,
        }
    }
}

/// One wheel's state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Wheel {
    /// Commanded speed [mm/s] (after clamping).
    pub commanded_mm_s: f64,
    /// Speed the motor controller turns the wheel at, in nominal mm/s of rim [mm/s].
    pub rotation_mm_s: f64,
    /// Speed over the ground [mm/s].
    pub ground_mm_s: f64,
    /// Signed ground travel [mm].
    pub travel_mm: f64,
    /// Encoder counts as an unbounded real number (the register is this mod 2^16).
    pub counts: f64,
    /// Persistent glitch offset of the reported register [counts].
    pub glitch_offset: i32,
}

impl Wheel {
    /// The true register value (no glitches).
    pub fn register(&self) -> u16 {
        (self.counts.floor() as i64).rem_euclid(65536) as u16
    }
}

/// The simulated robot in the world.
#[derive(Debug, Clone)]
pub struct World {
    /// Parameters.
    pub params: WorldParams,
    /// Position x [m] (ENU, start = origin facing +x).
    pub x_m: f64,
    /// Position y [m].
    pub y_m: f64,
    /// Heading [rad], unwrapped.
    pub yaw_rad: f64,
    /// Distance the centre travelled [mm].
    pub odometer_mm: f64,
    /// Left wheel.
    pub left: Wheel,
    /// Right wheel.
    pub right: Wheel,
    /// Packet-7 style bumps and wheel drops set by scenario or fault.
    pub bumps_wheel_drops: u8,
    /// Simulated time [ns].
    pub time_ns: u64,
    /// A one-reading jump of the left encoder, injected by a fault [counts].
    pending_transient_counts: i32,
    rng: Rng,
}

impl World {
    /// A robot at the origin, at rest.
    pub fn new(params: WorldParams) -> Self {
        let rng = Rng::new(params.seed);
        let mut world = Self {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
            odometer_mm: 0.0,
            left: Wheel::default(),
            right: Wheel::default(),
            bumps_wheel_drops: 0,
            time_ns: 0,
            pending_transient_counts: 0,
            rng,
            params,
        };
        world.left.counts = f64::from(world.params.left_encoder_start);
        world.right.counts = f64::from(world.params.right_encoder_start);
        world
    }

    /// Sets the wheel speeds the robot was commanded (clamped to ±500, quantised if enabled).
    pub fn command(&mut self, left_mm_s: f64, right_mm_s: f64) {
        let max = f64::from(MAX_WHEEL_SPEED_MM_S);
        let shape = |v: f64| {
            let v = if self.params.quantise_speed {
                (v / WHEEL_SPEED_STEP_MM_S).round() * WHEEL_SPEED_STEP_MM_S
            } else {
                v
            };
            v.clamp(-max, max)
        };
        self.left.commanded_mm_s = shape(left_mm_s);
        self.right.commanded_mm_s = shape(right_mm_s);
    }

    /// Advances the world by `dt_s`.
    pub fn step(&mut self, dt_s: f64) {
        let alpha = if self.params.motor_lag_s > 0.0 {
            1.0 - (-dt_s / self.params.motor_lag_s).exp()
        } else {
            1.0
        };
        let scales = [
            self.params.left_diameter_scale,
            self.params.right_diameter_scale,
        ];
        let mut ground = [0.0; 2];
        for (index, wheel) in [&mut self.left, &mut self.right].into_iter().enumerate() {
            wheel.rotation_mm_s += (wheel.commanded_mm_s - wheel.rotation_mm_s) * alpha;
            let mut speed = wheel.rotation_mm_s * scales[index];
            if self.params.speed_noise > 0.0 {
                speed *= 1.0 + self.params.speed_noise * self.rng.normal();
            }
            if self.params.slip > 0.0 {
                let slip = (self.params.slip * (1.0 + 0.5 * self.rng.normal())).clamp(0.0, 1.0);
                speed *= 1.0 - slip;
            }
            wheel.ground_mm_s = speed;
            wheel.travel_mm += speed * dt_s;
            ground[index] = speed;
            // Square-wave encoders: counts follow the commanded direction; commanded 0 counts up.
            let rotation_counts = (wheel.rotation_mm_s * dt_s).abs() * COUNTS_PER_MM;
            let direction = if wheel.commanded_mm_s < 0.0 {
                -1.0
            } else {
                1.0
            };
            wheel.counts += direction * rotation_counts;
        }
        let ds_mm = 0.5 * (ground[0] + ground[1]) * dt_s;
        let dyaw = (ground[1] - ground[0]) * dt_s / (WHEEL_BASE_MM * self.params.wheelbase_scale);
        // Exact arc integration.
        let (dx, dy) = if dyaw.abs() < 1e-9 {
            (ds_mm * self.yaw_rad.cos(), ds_mm * self.yaw_rad.sin())
        } else {
            let radius = ds_mm / dyaw;
            (
                radius * ((self.yaw_rad + dyaw).sin() - self.yaw_rad.sin()),
                -radius * ((self.yaw_rad + dyaw).cos() - self.yaw_rad.cos()),
            )
        };
        let drift_mm = self.params.carpet_drift * ds_mm.abs();
        let (grain_sin, grain_cos) = self.params.carpet_grain_rad.sin_cos();
        self.x_m += (dx + drift_mm * grain_cos) / 1000.0;
        self.y_m += (dy + drift_mm * grain_sin) / 1000.0;
        self.yaw_rad += dyaw;
        self.odometer_mm += ds_mm.abs();
        self.time_ns += (dt_s * 1e9).round() as u64;
    }

    /// The encoder registers as the robot reports them in one reading, glitches included.
    /// Call once per reading (stream frame or query).
    pub fn read_encoders(&mut self) -> (u16, u16) {
        let rate = self.params.glitch_rate;
        let persistent = self.params.persistent_glitch_fraction;
        let read = |wheel: &mut Wheel, rng: &mut Rng| {
            let mut offset = wheel.glitch_offset;
            if rng.chance(rate) {
                let magnitude = rng.range(40.0, 600.0).round() as i32;
                let jump = if rng.chance(0.5) {
                    magnitude
                } else {
                    -magnitude
                };
                if rng.chance(persistent) {
                    wheel.glitch_offset += jump;
                    offset = wheel.glitch_offset;
                } else {
                    offset += jump;
                }
            }
            (i64::from(wheel.register()) + i64::from(offset)).rem_euclid(65536) as u16
        };
        let left = read(&mut self.left, &mut self.rng);
        let right = read(&mut self.right, &mut self.rng);
        let transient = core::mem::take(&mut self.pending_transient_counts);
        let left = (i64::from(left) + i64::from(transient)).rem_euclid(65536) as u16;
        (left, right)
    }

    /// Forces a glitch now: the left encoder's next reading jumps by `counts`, and stays
    /// shifted if `persistent`.
    pub fn inject_glitch(&mut self, counts: i32, persistent: bool) {
        if persistent {
            self.left.glitch_offset += counts;
        } else {
            self.pending_transient_counts = counts;
        }
    }
}

impl World {
    /// The yaw wrapped to (−π, π].
    pub fn yaw_wrapped(&self) -> f64 {
        reckon_ipc_types::constants::wrap_angle(self.yaw_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(world: &mut World, seconds: f64) {
        for _ in 0..(seconds / 0.015).round() as usize {
            world.step(0.015);
        }
    }

    #[test]
    fn straight_run_counts_what_the_wheels_turned() {
        let mut world = World::new(WorldParams {
            quantise_speed: false,
            ..WorldParams::default()
        });
        world.command(200.0, 200.0);
        run(&mut world, 10.0);
        // 10 s at 200 mm/s less the lag's 0.05 s: ~1990 mm.
        assert!((world.x_m * 1000.0 - 1990.0).abs() < 5.0, "{}", world.x_m);
        assert!(world.y_m.abs() < 1e-9 && world.yaw_rad.abs() < 1e-12);
        let expected_counts = world.left.travel_mm * COUNTS_PER_MM;
        assert!((world.left.counts - expected_counts).abs() < 1.0);
    }

    #[test]
    fn speed_is_quantised_in_28_5_mm_s_steps() {
        let mut world = World::new(WorldParams::default());
        world.command(75.0, 100.0);
        assert_eq!(world.left.commanded_mm_s, 85.5);
        assert_eq!(world.right.commanded_mm_s, 114.0);
        world.command(900.0, -900.0);
        assert!(world.left.commanded_mm_s <= 500.0 && world.right.commanded_mm_s >= -500.0);
    }

    #[test]
    fn spin_in_place_turns_a_full_circle() {
        let mut world = World::new(WorldParams {
            quantise_speed: false,
            motor_lag_s: 0.0,
            ..WorldParams::default()
        });
        world.command(-100.0, 100.0);
        // One turn: π·235 mm per wheel at 100 mm/s.
        let seconds = core::f64::consts::PI * WHEEL_BASE_MM / 100.0;
        run(&mut world, seconds);
        assert!(
            (world.yaw_rad - core::f64::consts::TAU).abs() < 0.02,
            "{}",
            world.yaw_rad
        );
        assert!(world.x_m.abs() < 1e-6 && world.y_m.abs() < 1e-6);
    }

    #[test]
    fn diameter_mismatch_makes_a_straight_run_drift() {
        let mut world = World::new(WorldParams {
            left_diameter_scale: 1.004,
            right_diameter_scale: 0.996,
            ..WorldParams::default()
        });
        world.command(75.0, 75.0);
        run(&mut world, 65.0);
        assert!(world.yaw_rad < -0.05, "turns right: {}", world.yaw_rad);
        assert!(world.y_m < -0.05);
    }

    #[test]
    fn encoders_wrap_and_count_in_the_commanded_direction() {
        let mut world = World::new(WorldParams {
            left_encoder_start: 10,
            right_encoder_start: 65530,
            ..WorldParams::default()
        });
        world.command(-200.0, 200.0);
        run(&mut world, 1.0);
        let (left, right) = world.read_encoders();
        assert!(left > 60000, "left wrapped backwards: {left}");
        assert!(right < 1000, "right wrapped forwards: {right}");
    }

    #[test]
    fn same_seed_gives_the_same_run() {
        let params = WorldParams {
            seed: 42,
            speed_noise: 0.05,
            slip: 0.02,
            glitch_rate: 0.05,
            ..WorldParams::default()
        };
        let mut a = World::new(params.clone());
        let mut b = World::new(params);
        for world in [&mut a, &mut b] {
            world.command(150.0, 140.0);
        }
        let mut readings = (Vec::new(), Vec::new());
        for _ in 0..500 {
            a.step(0.015);
            b.step(0.015);
            readings.0.push(a.read_encoders());
            readings.1.push(b.read_encoders());
        }
        assert_eq!(readings.0, readings.1);
        assert_eq!(a.x_m, b.x_m);
    }
}
