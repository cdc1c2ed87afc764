//! # reckon-hmc5883l
//!
//! The HMC5883L's register map in one place for the compass driver and the simulator: the
//! addresses, the registers and their fields, the gains and rates, the data format and the
//! self test's bias field and limits (pure). [`sim_wire`] is the framing of I2C transactions
//! over the simulator's Unix socket, which both ends speak.
//!
//! Register facts are from the Honeywell datasheet (see `docs/design-notes.md`, "Sources").

pub mod sim_wire;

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
    /// Last data register (Y LSB).
    pub const DATA_LAST: u8 = 0x08;
    /// Identification A ('H'); B and C follow.
    pub const ID_A: u8 = 0x0A;
    /// Identification C ('3'), the last register.
    pub const ID_C: u8 = 0x0C;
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

    /// The rate of CRA bits 4–2 (`DO` code 7 is reserved: taken as 75 Hz, as the simulator
    /// does).
    pub fn from_cra(cra: u8) -> Self {
        Self::ALL
            .get(usize::from((cra >> 2) & 0x07))
            .copied()
            .unwrap_or(DataRate::Hz75)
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
    /// The self test's gain: ±4.7 Ga, where [`SELF_TEST_LIMITS`] hold.
    pub const SELF_TEST: Gain = Gain(5);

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

/// Decodes the six data bytes: X, Z, Y, each most significant byte first.
pub fn decode_data(bytes: &[u8; 6]) -> (i16, i16, i16) {
    let x = i16::from_be_bytes([bytes[0], bytes[1]]);
    let z = i16::from_be_bytes([bytes[2], bytes[3]]);
    let y = i16::from_be_bytes([bytes[4], bytes[5]]);
    (x, y, z)
}

/// Self-test limits at gain 5 (±4.7 Ga) [counts].
pub const SELF_TEST_LIMITS: (i16, i16) = (243, 575);

/// The self test's bias field (x, y, z) in positive bias mode [gauss].
pub const SELF_TEST_BIAS_GAUSS: [f64; 3] = [1.16, 1.16, 1.08];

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

    #[test]
    fn every_rate_reads_back_from_its_cra_bits() {
        for rate in DataRate::ALL {
            assert_eq!(DataRate::from_cra(rate.bits()), rate);
        }
        assert_eq!(
            DataRate::from_cra(0x07 << 2),
            DataRate::Hz75,
            "reserved code 7"
        );
        assert_eq!(DataRate::from_cra(0x10).hz(), 15.0, "power-on default");
    }
}
