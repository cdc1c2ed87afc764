//! The HMC5883L over any embedded-hal 1.0 `I2c` bus: identification, configuration with
//! read-back, X/Z/Y MSB-first data, overflow, the one-sample gain lag, and the self test.
//! The register map is the `reckon-hmc5883l` crate's (shared with the simulator), re-exported
//! here.

use embedded_hal::i2c::{Error as _, ErrorKind, I2c, NoAcknowledgeSource};
pub use reckon_hmc5883l::*;

/// Registers one poll reads: status, the ID, CRA, CRB, mode, then the six data registers.
const POLL_LEN: usize = 13;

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

    /// The newest measurement if RDY is set, else `None`, in one transfer: 13 registers
    /// from the status on, which the pointer walks as status, the ID (0x0A–0x0C), wraps to
    /// CRA, CRB and mode (0x00–0x02), then the six data registers (reading the last of them
    /// unlocks the data and sends the pointer back to 0x03). The ID is checked on the way:
    /// a read that does not say "H43" came from a sick bus or another device. The reading is
    /// labelled with its gain.
    pub fn read_if_ready(&mut self) -> Result<Option<Reading>, DriverError<I::Error>> {
        let mut registers = [0u8; POLL_LEN];
        self.read_registers(register::STATUS, &mut registers)?;
        let id = [registers[1], registers[2], registers[3]];
        if id != ID {
            return Err(DriverError::WrongId { found: id });
        }
        if registers[0] & status::RDY == 0 {
            return Ok(None);
        }
        let mut data = [0u8; 6];
        data.copy_from_slice(&registers[POLL_LEN - 6..]);
        Ok(Some(self.reading(&data)))
    }

    /// The reading of the six data registers' bytes (X, Z, Y, big-endian).
    fn reading(&mut self, data: &[u8; 6]) -> Reading {
        let (x, y, z) = decode_data(data);
        let overflow = [x, y, z].contains(&OVERFLOW_COUNTS);
        if overflow {
            self.overflow_count = self.overflow_count.wrapping_add(1);
        }
        let gain = self.gain_of_next;
        self.gain_of_next = self.gain_set;
        Reading {
            x_counts: x,
            y_counts: y,
            z_counts: z,
            gain,
            overflow,
        }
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
        self.set_gain(Gain::SELF_TEST)?;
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
