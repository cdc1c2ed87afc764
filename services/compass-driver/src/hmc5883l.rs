//! The HMC5883L over any embedded-hal 1.0 `I2c` bus: identification, configuration with
//! read-back, X/Z/Y MSB-first data, overflow, the one-sample gain lag, and the self test.
//!
//! Register facts are from the Honeywell datasheet (see `docs/design-notes.md`, "Sources").

use embedded_hal::i2c::{Error as _, ErrorKind, I2c, NoAcknowledgeSource};

/// 7-bit bus address of the HMC5883L.
pub const ADDRESS: u8 = 0x1E;
/// 7-bit bus address of the QMC5883L, the common clone with a different register map.
pub const QMC5883L_ADDRESS: u8 = 0x0D;
/// The value an axis register holds after an ADC or bias-math overflow.
pub const OVERFLOW_COUNTS: i16 = -4096;
/// Identification registers 0x0A–0x0C read "H43".
pub const ID: [u8; 3] = *b"H43";

/// Register addresses.
pub mod register {
    /// Configuration A: averaging, output rate, measurement (bias) mode.
    pub const CONFIG_A: u8 = 0x00;
    /// Configuration B: gain.
    pub const CONFIG_B: u8 = 0x01;
    /// Mode: continuous, single, idle.
    pub const MODE: u8 = 0x02;
    /// First data register (X MSB); then X LSB, Z MSB, Z LSB, Y MSB, Y LSB.
    pub const DATA_X_MSB: u8 = 0x03;
    /// Status: bit 1 LOCK, bit 0 RDY.
    pub const STATUS: u8 = 0x09;
    /// Identification A ('H'); B and C follow.
    pub const ID_A: u8 = 0x0A;
}

/// Status register bits.
pub mod status {
    /// Data output registers are locked (partly read).
    pub const LOCK: u8 = 1 << 1;
    /// New data is in all six data registers.
    pub const RDY: u8 = 1 << 0;
}

/// Samples averaged per measurement (CRA bits 6–5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
pub enum Averaging {
    /// One sample.
    #[serde(rename = "1")]
    One,
    /// Two samples.
    #[serde(rename = "2")]
    Two,
    /// Four samples.
    #[serde(rename = "4")]
    Four,
    /// Eight samples.
    #[serde(rename = "8")]
    Eight,
}

impl Averaging {
    /// CRA bits 6–5.
    pub fn bits(self) -> u8 {
        (match self {
            Averaging::One => 0,
            Averaging::Two => 1,
            Averaging::Four => 2,
            Averaging::Eight => 3,
        }) << 5
    }

    /// From a sample count.
    pub fn from_count(count: u32) -> Option<Self> {
        Some(match count {
            1 => Averaging::One,
            2 => Averaging::Two,
            4 => Averaging::Four,
            8 => Averaging::Eight,
            _ => return None,
        })
    }
}

/// Output rate in continuous mode (CRA bits 4–2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataRate {
    /// 0.75 Hz.
    Hz0_75,
    /// 1.5 Hz.
    Hz1_5,
    /// 3 Hz.
    Hz3,
    /// 7.5 Hz.
    Hz7_5,
    /// 15 Hz (power-on default).
    Hz15,
    /// 30 Hz.
    Hz30,
    /// 75 Hz (the stack's default).
    Hz75,
}

impl DataRate {
    /// Every rate, in register order.
    pub const ALL: [DataRate; 7] = [
        DataRate::Hz0_75,
        DataRate::Hz1_5,
        DataRate::Hz3,
        DataRate::Hz7_5,
        DataRate::Hz15,
        DataRate::Hz30,
        DataRate::Hz75,
    ];

    /// CRA bits 4–2.
    pub fn bits(self) -> u8 {
        (Self::ALL.iter().position(|r| *r == self).unwrap_or(4) as u8) << 2
    }

    /// The rate [Hz].
    pub fn hz(self) -> f64 {
        [0.75, 1.5, 3.0, 7.5, 15.0, 30.0, 75.0]
            [Self::ALL.iter().position(|r| *r == self).unwrap_or(4)]
    }

    /// The rate nearest to `hz` among those the device offers, if it is one of them.
    pub fn from_hz(hz: f64) -> Option<Self> {
        Self::ALL
            .iter()
            .copied()
            .find(|rate| (rate.hz() - hz).abs() < 1e-6)
    }
}

/// Gain (CRB bits 7–5) with its field range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gain(u8);

impl Gain {
    /// LSB per gauss by GN code.
    pub const LSB_PER_GAUSS: [u16; 8] = [1370, 1090, 820, 660, 440, 390, 330, 230];
    /// Field range by GN code [gauss].
    pub const RANGE_GAUSS: [f64; 8] = [0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6, 8.1];
    /// The power-on default: ±1.3 Ga, 1090 LSB/Ga.
    pub const DEFAULT: Gain = Gain(1);

    /// GN code 0–7.
    pub fn from_code(code: u8) -> Option<Self> {
        (code < 8).then_some(Gain(code))
    }

    /// The gain whose range is `range_gauss`.
    pub fn from_range_gauss(range_gauss: f64) -> Option<Self> {
        Self::RANGE_GAUSS
            .iter()
            .position(|r| (r - range_gauss).abs() < 1e-6)
            .map(|code| Gain(code as u8))
    }

    /// From the CRB register.
    pub fn from_crb(crb: u8) -> Self {
        Gain(crb >> 5)
    }

    /// GN code.
    pub fn code(self) -> u8 {
        self.0
    }

    /// The CRB register value.
    pub fn crb(self) -> u8 {
        self.0 << 5
    }

    /// Counts per gauss.
    pub fn lsb_per_gauss(self) -> u16 {
        Self::LSB_PER_GAUSS[usize::from(self.0)]
    }

    /// Field range [gauss].
    pub fn range_gauss(self) -> f64 {
        Self::RANGE_GAUSS[usize::from(self.0)]
    }
}

/// Measurement configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Config {
    /// Samples averaged.
    pub averaging: Averaging,
    /// Output rate.
    pub rate: DataRate,
    /// Gain.
    pub gain: Gain,
}

impl Default for Config {
    /// 8-sample average, 75 Hz, ±1.3 Ga: the stack's default.
    fn default() -> Self {
        Self {
            averaging: Averaging::Eight,
            rate: DataRate::Hz75,
            gain: Gain::DEFAULT,
        }
    }
}

impl Config {
    /// The CRA register in normal measurement mode.
    pub fn cra(&self) -> u8 {
        self.averaging.bits() | self.rate.bits()
    }
}

/// Mode register values.
pub mod mode {
    /// Continuous measurement.
    pub const CONTINUOUS: u8 = 0x00;
    /// One measurement, then idle.
    pub const SINGLE: u8 = 0x01;
    /// Idle.
    pub const IDLE: u8 = 0x02;
}

/// One measurement as read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reading {
    /// X axis [counts].
    pub x_counts: i16,
    /// Y axis [counts].
    pub y_counts: i16,
    /// Z axis [counts].
    pub z_counts: i16,
    /// The gain this measurement was made with (the previous one right after a change).
    pub gain: Gain,
    /// An axis read −4096.
    pub overflow: bool,
}

impl Reading {
    /// The field [gauss] as (x, y, z), from the counts and the measurement's gain.
    pub fn field_gauss(&self) -> [f64; 3] {
        let scale = 1.0 / f64::from(self.gain.lsb_per_gauss());
        [
            f64::from(self.x_counts) * scale,
            f64::from(self.y_counts) * scale,
            f64::from(self.z_counts) * scale,
        ]
    }
}

/// Decodes the six data bytes: X, Z, Y, each most significant byte first.
pub fn decode_data(bytes: &[u8; 6]) -> (i16, i16, i16) {
    let x = i16::from_be_bytes([bytes[0], bytes[1]]);
    let z = i16::from_be_bytes([bytes[2], bytes[3]]);
    let y = i16::from_be_bytes([bytes[4], bytes[5]]);
    (x, y, z)
}

/// Why the driver could not do what was asked.
#[derive(Debug, thiserror::Error)]
pub enum DriverError<E: core::fmt::Debug> {
    /// Nothing answers at 0x1E, nor at the QMC5883L's address.
    #[error("no HMC5883L at I2C address 0x1E: nothing acknowledged (is it wired and powered?)")]
    NotFound,
    /// Nothing at 0x1E, but a QMC5883L answers at 0x0D.
    #[error(
        "no HMC5883L at 0x1E, but a QMC5883L clone answers at 0x0D: it has a different register map and is not supported"
    )]
    Qmc5883l,
    /// Something at 0x1E that is not an HMC5883L.
    #[error(
        "the device at 0x1E is not an HMC5883L: ID registers read {found:02X?}, expected \"H43\" (48 34 33)"
    )]
    WrongId {
        /// What 0x0A–0x0C read.
        found: [u8; 3],
    },
    /// A written register read back differently.
    #[error("register 0x{register:02X} reads back 0x{read:02X} after writing 0x{written:02X}")]
    ReadBack {
        /// Register.
        register: u8,
        /// Written value.
        written: u8,
        /// Read value.
        read: u8,
    },
    /// The self test's readings were outside the datasheet's limits.
    #[error("self test failed: bias readings x {x}, y {y}, z {z} counts, limits {low}..={high}")]
    SelfTest {
        /// X [counts].
        x: i16,
        /// Y [counts].
        y: i16,
        /// Z [counts].
        z: i16,
        /// Lower limit.
        low: i16,
        /// Upper limit.
        high: i16,
    },
    /// The device did not produce data in time.
    #[error("no measurement ready after {waited_ms} ms")]
    Timeout {
        /// How long it waited.
        waited_ms: u32,
    },
    /// The bus failed.
    #[error("I2C bus error ({kind:?}): {error}")]
    Bus {
        /// The embedded-hal classification.
        kind: ErrorKind,
        /// The bus's own error.
        error: E,
    },
}

impl<E: embedded_hal::i2c::Error> From<E> for DriverError<E> {
    fn from(error: E) -> Self {
        DriverError::Bus {
            kind: error.kind(),
            error,
        }
    }
}

/// Self-test limits at gain 5 (±4.7 Ga) [counts].
pub const SELF_TEST_LIMITS: (i16, i16) = (243, 575);

/// The driver. Owns the bus.
#[derive(Debug)]
pub struct Hmc5883l<I> {
    bus: I,
    /// The gain of the next measurement.
    gain_of_next: Gain,
    /// The gain set in CRB, effective one measurement after `gain_of_next`.
    gain_set: Gain,
    /// Readings with an overflowed axis since creation.
    pub overflow_count: u32,
}

impl<I: I2c> Hmc5883l<I> {
    /// Wraps a bus; no transfer yet.
    pub fn new(bus: I) -> Self {
        Self {
            bus,
            gain_of_next: Gain::DEFAULT,
            gain_set: Gain::DEFAULT,
            overflow_count: 0,
        }
    }

    /// The bus back.
    pub fn release(self) -> I {
        self.bus
    }

    /// Mutable access to the bus (for tests and fault handling).
    pub fn bus_mut(&mut self) -> &mut I {
        &mut self.bus
    }

    /// Reads `buffer.len()` registers from `register` on (the pointer auto-increments).
    pub fn read_registers(
        &mut self,
        register: u8,
        buffer: &mut [u8],
    ) -> Result<(), DriverError<I::Error>> {
        self.bus.write_read(ADDRESS, &[register], buffer)?;
        Ok(())
    }

    /// Writes one register.
    pub fn write_register(&mut self, register: u8, value: u8) -> Result<(), DriverError<I::Error>> {
        self.bus.write(ADDRESS, &[register, value])?;
        Ok(())
    }

    /// Checks the ID registers; tells a missing device, a QMC5883L clone and a wrong ID apart.
    pub fn identify(&mut self) -> Result<(), DriverError<I::Error>> {
        let mut id = [0u8; 3];
        match self.bus.write_read(ADDRESS, &[register::ID_A], &mut id) {
            Ok(()) => {}
            Err(error)
                if matches!(
                    error.kind(),
                    ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)
                ) =>
            {
                // The QMC5883L's chip-id register 0x0D reads 0xFF.
                let mut chip_id = [0u8; 1];
                return Err(
                    match self.bus.write_read(QMC5883L_ADDRESS, &[0x0D], &mut chip_id) {
                        Ok(()) => DriverError::Qmc5883l,
                        Err(_) => DriverError::NotFound,
                    },
                );
            }
            Err(error) => return Err(error.into()),
        }
        if id != ID {
            return Err(DriverError::WrongId { found: id });
        }
        Ok(())
    }

    /// Identifies the device, writes CRA, CRB and continuous mode, and reads all three back.
    pub fn configure(&mut self, config: &Config) -> Result<(), DriverError<I::Error>> {
        self.identify()?;
        // The gain the device has now, so that the gain lag is tracked from the truth.
        let mut crb = [0u8; 1];
        self.read_registers(register::CONFIG_B, &mut crb)?;
        self.gain_set = Gain::from_crb(crb[0]);
        self.gain_of_next = self.gain_set;
        self.write_checked(register::CONFIG_A, config.cra())?;
        self.set_gain(config.gain)?;
        self.start_continuous()
    }

    /// Continuous mode, read back; then the six data registers are read once, because reading
    /// the mode register sets LOCK and only that clears it.
    fn start_continuous(&mut self) -> Result<(), DriverError<I::Error>> {
        self.write_checked(register::MODE, mode::CONTINUOUS)?;
        let mut data = [0u8; 6];
        self.read_registers(register::DATA_X_MSB, &mut data)?;
        Ok(())
    }

    fn write_checked(&mut self, register: u8, value: u8) -> Result<(), DriverError<I::Error>> {
        self.write_register(register, value)?;
        let mut read = [0u8; 1];
        self.read_registers(register, &mut read)?;
        if read[0] != value {
            return Err(DriverError::ReadBack {
                register,
                written: value,
                read: read[0],
            });
        }
        Ok(())
    }

    /// Sets the gain. The datasheet: the first measurement after a change keeps the old gain;
    /// [`Reading::gain`] says which gain each reading was made with (assuming every
    /// measurement is read, as the service does).
    pub fn set_gain(&mut self, gain: Gain) -> Result<(), DriverError<I::Error>> {
        self.write_checked(register::CONFIG_B, gain.crb())?;
        if gain != self.gain_set {
            // Data already in the registers was measured before the change: drop it.
            let mut status_byte = [0u8; 1];
            self.read_registers(register::STATUS, &mut status_byte)?;
            if status_byte[0] & status::RDY != 0 {
                let mut data = [0u8; 6];
                self.read_registers(register::DATA_X_MSB, &mut data)?;
            }
            self.gain_of_next = self.gain_set;
            self.gain_set = gain;
        }
        Ok(())
    }

    /// The status register.
    pub fn status(&mut self) -> Result<u8, DriverError<I::Error>> {
        let mut status_byte = [0u8; 1];
        self.read_registers(register::STATUS, &mut status_byte)?;
        Ok(status_byte[0])
    }

    /// The newest measurement if RDY is set, else `None`. Reads the six data registers in one
    /// transfer (which unlocks them) and labels the reading with its gain.
    pub fn read_if_ready(&mut self) -> Result<Option<Reading>, DriverError<I::Error>> {
        if self.status()? & status::RDY == 0 {
            return Ok(None);
        }
        self.read_data().map(Some)
    }

    /// Reads the six data registers now.
    pub fn read_data(&mut self) -> Result<Reading, DriverError<I::Error>> {
        let mut data = [0u8; 6];
        self.read_registers(register::DATA_X_MSB, &mut data)?;
        let (x, y, z) = decode_data(&data);
        let overflow = [x, y, z].contains(&OVERFLOW_COUNTS);
        if overflow {
            self.overflow_count = self.overflow_count.wrapping_add(1);
        }
        let gain = self.gain_of_next;
        self.gain_of_next = self.gain_set;
        Ok(Reading {
            x_counts: x,
            y_counts: y,
            z_counts: z,
            gain,
            overflow,
        })
    }

    /// The datasheet's positive self test at gain 5, then `restore` again. `wait` sleeps the
    /// given milliseconds (the driver does not own a clock).
    pub fn self_test(
        &mut self,
        restore: &Config,
        mut wait: impl FnMut(u32),
    ) -> Result<(i16, i16, i16), DriverError<I::Error>> {
        self.identify()?;
        // 8-average, 15 Hz, positive bias; gain 5; continuous.
        self.write_checked(register::CONFIG_A, 0x70 | 0x01)?;
        self.set_gain(Gain(5))?;
        self.start_continuous()?;
        // The first measurement keeps the old gain: take the second.
        let mut reading = None;
        for _ in 0..2 {
            reading = Some(self.wait_ready(&mut wait, 300)?);
        }
        let reading = reading.ok_or(DriverError::Timeout { waited_ms: 0 })?;
        let result = (reading.x_counts, reading.y_counts, reading.z_counts);
        self.configure(restore)?;
        let (low, high) = SELF_TEST_LIMITS;
        let inside = |v: i16| (low..=high).contains(&v);
        if !(inside(result.0) && inside(result.1) && inside(result.2)) {
            return Err(DriverError::SelfTest {
                x: result.0,
                y: result.1,
                z: result.2,
                low,
                high,
            });
        }
        Ok(result)
    }

    fn wait_ready(
        &mut self,
        wait: &mut impl FnMut(u32),
        limit_ms: u32,
    ) -> Result<Reading, DriverError<I::Error>> {
        let mut waited_ms = 0;
        loop {
            if let Some(reading) = self.read_if_ready()? {
                return Ok(reading);
            }
            if waited_ms >= limit_ms {
                return Err(DriverError::Timeout { waited_ms });
            }
            wait(5);
            waited_ms += 5;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_is_x_z_y_most_significant_byte_first() {
        // X = 300 (0x012C), Z = −200 (0xFF38), Y = 100 (0x0064).
        let bytes = [0x01, 0x2C, 0xFF, 0x38, 0x00, 0x64];
        assert_eq!(decode_data(&bytes), (300, 100, -200));
    }

    #[test]
    fn register_fields_match_the_datasheet() {
        let config = Config {
            averaging: Averaging::Eight,
            rate: DataRate::Hz15,
            gain: Gain::from_code(5).unwrap(),
        };
        assert_eq!(config.cra(), 0x70);
        assert_eq!(config.gain.crb(), 0xA0);
        assert_eq!(Config::default().cra(), 0x78);
        assert_eq!(Gain::DEFAULT.crb(), 0x20);
        assert_eq!(Gain::DEFAULT.lsb_per_gauss(), 1090);
        assert_eq!(DataRate::from_hz(75.0), Some(DataRate::Hz75));
        assert_eq!(DataRate::from_hz(60.0), None);
        assert_eq!(
            Gain::from_range_gauss(1.9).map(Gain::lsb_per_gauss),
            Some(820)
        );
    }
}
