//! A simulated HMC5883L on a simulated I2C bus: the datasheet's register behaviour (pointer
//! wrap 0x08 → 0x03, LOCK and RDY, output rate, single/continuous/idle modes, the one-sample
//! gain lag, overflow to −4096, the self-test bias) and the field it measures on the robot
//! (earth field with declination and inclination, hard and soft iron, a disturbance growing
//! with motor current, noise, EMI bursts). Pure: fed times and the robot's yaw.

use crate::rng::Rng;
use reckon_hmc5883l::register as reg;
use reckon_hmc5883l::sim_wire::{Request, reply};
use reckon_hmc5883l::{
    ADDRESS, DataRate, Gain, ID, OVERFLOW_COUNTS, QMC5883L_ADDRESS, SELF_TEST_BIAS_GAUSS,
};

/// What answers on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum DeviceKind {
    /// A genuine HMC5883L at 0x1E.
    #[default]
    Hmc5883l,
    /// A QMC5883L clone at 0x0D (nothing at 0x1E).
    Qmc5883l,
    /// A chip at 0x1E whose ID is not "H43".
    WrongId,
    /// Nothing.
    None,
}

/// The magnetic world and the sensor's imperfections.
#[derive(Debug, Clone, PartialEq)]
pub struct MagneticParams {
    /// Total earth field [gauss].
    pub field_gauss: f64,
    /// Inclination (dip), downward positive [deg].
    pub inclination_deg: f64,
    /// Declination, east positive [deg].
    pub declination_deg: f64,
    /// Hard-iron offset (x, y, z) [gauss].
    pub hard_iron_gauss: [f64; 3],
    /// Soft iron on the horizontal axes, symmetric: (xx, xy, yy).
    pub soft_iron: [f64; 3],
    /// Noise per axis of one unaveraged sample [gauss].
    pub noise_gauss: f64,
    /// Disturbance per ampere of total motor current, along the sensor's (x, y, z) [gauss/A].
    pub motor_gauss_per_a: [f64; 3],
    /// Which device answers.
    pub device: DeviceKind,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for MagneticParams {
    /// Mid-latitude field, a distorted mount (tens of degrees of heading error uncalibrated).
    fn default() -> Self {
        Self {
            field_gauss: 0.5,
            inclination_deg: 60.0,
            declination_deg: 4.0,
            hard_iron_gauss: [0.12, -0.08, 0.05],
            soft_iron: [1.08, 0.06, 0.93],
            noise_gauss: 0.003,
            motor_gauss_per_a: [0.02, -0.01, 0.01],
            device: DeviceKind::Hmc5883l,
            seed: 1,
        }
    }
}

/// The robot as the magnetometer needs it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobotState {
    /// ENU yaw [rad].
    pub yaw_rad: f64,
    /// Yaw rate [rad/s], to interpolate between updates.
    pub yaw_rate_rad_s: f64,
    /// Total motor current [A].
    pub motor_current_a: f64,
    /// When this state held [ns].
    pub stamp_ns: u64,
}

/// Single-measurement time [ns].
const SINGLE_MEASUREMENT_NS: u64 = 6_000_000;
/// Power-on to the first (single-mode) measurement [ns].
const POWER_ON_NS: u64 = 56_000_000;

/// The simulated HMC5883L (and what else is on the bus).
#[derive(Debug, Clone)]
pub struct Magnetometer {
    /// Parameters.
    pub params: MagneticParams,
    cra: u8,
    crb: u8,
    mode: u8,
    data: [u8; 6],
    pending: Option<[u8; 6]>,
    pointer: u8,
    read_mask: u8,
    locked: bool,
    ready: bool,
    /// GN code the next measurement uses (a change takes effect one measurement late).
    gain_code_next: u8,
    next_measurement_ns: Option<u64>,
    robot: RobotState,
    emi_until_ns: u64,
    bus_error_until_ns: u64,
    bus_error_rate: f64,
    rng: Rng,
    /// Measurements made.
    pub measurements: u64,
}

impl Magnetometer {
    /// Powered on at `now_ns` with the datasheet's defaults.
    pub fn new(params: MagneticParams, now_ns: u64) -> Self {
        let rng = Rng::new(params.seed ^ 0x0C0A_5500);
        Self {
            params,
            cra: 0x10,
            crb: 0x20,
            mode: 0x01,
            data: [0; 6],
            pending: None,
            pointer: 0,
            read_mask: 0,
            locked: false,
            ready: false,
            gain_code_next: 1,
            next_measurement_ns: Some(now_ns + POWER_ON_NS),
            robot: RobotState::default(),
            emi_until_ns: 0,
            bus_error_until_ns: 0,
            bus_error_rate: 0.0,
            rng,
            measurements: 0,
        }
    }

    /// The robot moved.
    pub fn set_robot(&mut self, robot: RobotState) {
        self.robot = robot;
    }

    /// Disturbs the field until `until_ns`.
    pub fn emi_burst(&mut self, until_ns: u64) {
        self.emi_until_ns = until_ns;
    }

    /// Fails transactions with probability `rate` until `until_ns`.
    pub fn bus_errors(&mut self, rate: f64, until_ns: u64) {
        self.bus_error_rate = rate;
        self.bus_error_until_ns = until_ns;
    }

    fn period_ns(&self) -> u64 {
        (1e9 / DataRate::from_cra(self.cra).hz()) as u64
    }

    /// Runs the measurements due by `now_ns`.
    pub fn advance(&mut self, now_ns: u64) {
        let period = self.period_ns();
        while let Some(at) = self.next_measurement_ns.filter(|at| *at <= now_ns) {
            // Long unattended stretches: only the last measurements matter.
            let at = if now_ns - at > 3 * period && self.mode & 0x03 == 0 {
                now_ns - (now_ns - at) % period - period
            } else {
                at
            };
            let bytes = self.measure(at);
            if self.locked {
                self.pending = Some(bytes);
            } else {
                self.data = bytes;
                self.ready = true;
                self.read_mask = 0;
            }
            self.measurements += 1;
            self.next_measurement_ns = match self.mode & 0x03 {
                0 => Some(at + period),
                1 => {
                    // Single: one measurement, then idle.
                    self.mode = (self.mode & !0x03) | 0x02;
                    None
                }
                _ => None,
            };
        }
    }

    /// The field the sensor sees at `at_ns`, in gauss along its (x, y, z).
    pub fn field_gauss(&mut self, at_ns: u64) -> [f64; 3] {
        let p = &self.params;
        let dt_s = (at_ns as f64 - self.robot.stamp_ns as f64) * 1e-9;
        let yaw = self.robot.yaw_rad + self.robot.yaw_rate_rad_s * dt_s.clamp(-0.05, 0.05);
        let horizontal = p.field_gauss * p.inclination_deg.to_radians().cos();
        let vertical = p.field_gauss * p.inclination_deg.to_radians().sin();
        // Clockwise from magnetic north; sensor X forward, Y right, Z down.
        let magnetic_heading = core::f64::consts::FRAC_PI_2 - yaw - p.declination_deg.to_radians();
        let bx = horizontal * magnetic_heading.cos();
        let by = -horizontal * magnetic_heading.sin();
        let [sxx, sxy, syy] = p.soft_iron;
        let mut field = [
            sxx * bx + sxy * by + p.hard_iron_gauss[0],
            sxy * bx + syy * by + p.hard_iron_gauss[1],
            vertical + p.hard_iron_gauss[2],
        ];
        for (axis, k) in field.iter_mut().zip(p.motor_gauss_per_a) {
            *axis += k * self.robot.motor_current_a;
        }
        if at_ns < self.emi_until_ns {
            let strength = self.rng.range(0.3, 0.9);
            let azimuth = self.rng.range(0.0, core::f64::consts::TAU);
            let elevation = self.rng.range(-0.5, 0.5);
            field[0] += strength * elevation.cos() * azimuth.cos();
            field[1] += strength * elevation.cos() * azimuth.sin();
            field[2] += strength * elevation.sin();
        }
        field
    }

    fn measure(&mut self, at_ns: u64) -> [u8; 6] {
        let averaged = f64::from(1u32 << ((self.cra >> 5) & 0x03));
        let noise = self.params.noise_gauss / averaged.sqrt();
        let gain = Gain::from_code(self.gain_code_next).unwrap_or(Gain::DEFAULT);
        self.gain_code_next = self.crb >> 5;
        let field = match self.cra & 0x03 {
            0x01 => SELF_TEST_BIAS_GAUSS,
            0x02 => SELF_TEST_BIAS_GAUSS.map(|b| -b),
            0x00 => self.field_gauss(at_ns),
            _ => [0.0; 3],
        };
        let counts = field.map(|b| {
            let value = ((b + noise * self.rng.normal()) * f64::from(gain.lsb_per_gauss())).round();
            if (-2048.0..=2047.0).contains(&value) {
                value as i16
            } else {
                OVERFLOW_COUNTS
            }
        });
        // Wire order X, Z, Y; most significant byte first.
        let [x, y, z] = counts.map(i16::to_be_bytes);
        [x[0], x[1], z[0], z[1], y[0], y[1]]
    }

    fn read_register(&mut self, register: u8) -> u8 {
        match register {
            reg::CONFIG_A => self.cra,
            reg::CONFIG_B => self.crb,
            reg::MODE => {
                self.locked = true;
                self.mode
            }
            reg::DATA_X_MSB..=reg::DATA_LAST => {
                let index = register - reg::DATA_X_MSB;
                let value = self.data[usize::from(index)];
                self.read_mask |= 1 << index;
                if self.read_mask == 0x3F {
                    // All six read: RDY clears, and a measurement held back arrives now.
                    self.ready = false;
                    self.unlock();
                } else {
                    self.locked = true;
                }
                value
            }
            reg::STATUS => (u8::from(self.locked) << 1) | u8::from(self.ready),
            reg::ID_A..=reg::ID_C => match self.params.device {
                DeviceKind::WrongId => [0x48, 0x34, 0x34][usize::from(register - reg::ID_A)],
                _ => ID[usize::from(register - reg::ID_A)],
            },
            _ => 0,
        }
    }

    fn unlock(&mut self) {
        self.locked = false;
        self.read_mask = 0;
        if let Some(bytes) = self.pending.take() {
            self.data = bytes;
            self.ready = true;
        }
    }

    fn write_register(&mut self, register: u8, value: u8, now_ns: u64) {
        match register {
            reg::CONFIG_A => {
                self.cra = value & 0x7F;
                self.unlock();
                self.restart_measurements(now_ns);
            }
            reg::CONFIG_B => {
                self.crb = value & 0xE0;
                self.restart_measurements(now_ns);
            }
            reg::MODE => {
                self.mode = value & 0x83;
                self.unlock();
                self.restart_measurements(now_ns);
            }
            _ => {} // Read-only or undefined: ignored.
        }
    }

    fn restart_measurements(&mut self, now_ns: u64) {
        self.next_measurement_ns = match self.mode & 0x03 {
            0 => Some(now_ns + 2 * self.period_ns()),
            1 => Some(now_ns + SINGLE_MEASUREMENT_NS),
            _ => None,
        };
    }

    fn advance_pointer(&mut self) {
        self.pointer = match self.pointer + 1 {
            9 => 3,
            next if next > reg::ID_C => 0,
            next => next,
        };
    }

    /// One I2C transaction at `now_ns`; read bytes are appended to `out`. Returns a
    /// [`reply`] status byte.
    pub fn transaction(
        &mut self,
        address: u8,
        operations: &[Request],
        now_ns: u64,
        out: &mut Vec<u8>,
    ) -> u8 {
        if now_ns < self.bus_error_until_ns && self.rng.chance(self.bus_error_rate) {
            return reply::BUS_ERROR;
        }
        let device = self.params.device;
        match (address, device) {
            (ADDRESS, DeviceKind::Hmc5883l | DeviceKind::WrongId) => {}
            (QMC5883L_ADDRESS, DeviceKind::Qmc5883l) => {
                // Only enough of the clone to be recognised: chip id 0x0D reads 0xFF.
                let mut pointer = 0u8;
                for operation in operations {
                    match operation {
                        Request::Write(bytes) => {
                            pointer = bytes.first().copied().unwrap_or(pointer)
                        }
                        Request::Read(count) => {
                            for _ in 0..*count {
                                out.push(if pointer == 0x0D { 0xFF } else { 0 });
                                pointer = pointer.wrapping_add(1);
                            }
                        }
                    }
                }
                return reply::OK;
            }
            _ => return reply::NACK_ADDRESS,
        }
        self.advance(now_ns);
        for operation in operations {
            match operation {
                Request::Write(bytes) => {
                    let Some((&pointer, values)) = bytes.split_first() else {
                        continue;
                    };
                    self.pointer = pointer;
                    for value in values {
                        self.write_register(self.pointer, *value, now_ns);
                        self.advance_pointer();
                    }
                }
                Request::Read(count) => {
                    for _ in 0..*count {
                        let value = self.read_register(self.pointer);
                        out.push(value);
                        self.advance_pointer();
                    }
                }
            }
        }
        reply::OK
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(m: &mut Magnetometer, register: u8, count: usize, now: u64) -> Vec<u8> {
        let mut out = Vec::new();
        let status = m.transaction(
            0x1E,
            &[Request::Write(vec![register]), Request::Read(count)],
            now,
            &mut out,
        );
        assert_eq!(status, reply::OK);
        out
    }

    fn write(m: &mut Magnetometer, bytes: &[u8], now: u64) {
        let mut out = Vec::new();
        assert_eq!(
            m.transaction(0x1E, &[Request::Write(bytes.to_vec())], now, &mut out),
            reply::OK
        );
    }

    #[test]
    fn power_on_defaults_and_identity() {
        let mut m = Magnetometer::new(MagneticParams::default(), 0);
        assert_eq!(read(&mut m, 0x00, 3, 1), [0x10, 0x20, 0x01]);
        assert_eq!(read(&mut m, 0x0A, 3, 1), b"H43");
        // Past the last register the pointer wraps to 0; invalid addresses read 0.
        assert_eq!(read(&mut m, 0x0C, 2, 1), [b'3', 0x10]);
        assert_eq!(read(&mut m, 0x20, 1, 1), [0]);
    }

    #[test]
    fn single_mode_measures_once_then_idles() {
        let mut m = Magnetometer::new(MagneticParams::default(), 0);
        // The power-on measurement (single mode, 56 ms) is there; reading it clears RDY.
        assert_eq!(read(&mut m, 0x09, 1, 99_000_000)[0] & 1, 1);
        read(&mut m, 0x03, 6, 99_000_000);
        write(&mut m, &[0x02, 0x01], 100_000_000);
        assert_eq!(read(&mut m, 0x09, 1, 101_000_000)[0] & 1, 0);
        assert_eq!(read(&mut m, 0x09, 1, 107_000_000)[0] & 1, 1);
        assert_eq!(read(&mut m, 0x02, 1, 107_000_000)[0] & 0x03, 0x02);
        read(&mut m, 0x03, 6, 108_000_000);
        assert_eq!(read(&mut m, 0x09, 1, 300_000_000)[0] & 1, 0);
    }

    #[test]
    fn partly_read_data_locks_until_all_six_are_read() {
        let mut m = Magnetometer::new(MagneticParams::default(), 0);
        write(&mut m, &[0x00, 0x18, 0x20, 0x00], 0); // 75 Hz, continuous
        let first = read(&mut m, 0x03, 2, 30_000_000);
        assert_eq!(read(&mut m, 0x09, 1, 30_000_000)[0], 0x03, "LOCK and RDY");
        // Later measurements are held back while locked: X still reads the same.
        assert_eq!(read(&mut m, 0x03, 2, 90_000_000), first);
        read(&mut m, 0x05, 4, 90_000_000);
        // All six read: unlocked, and the held measurement is there at once.
        assert_eq!(read(&mut m, 0x09, 1, 90_000_000)[0], 0x01);
    }
}
