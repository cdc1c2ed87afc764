//! Faults of the serial link, pure: the rates of corruption, drops and insertions (from the
//! flags, raised for a while by `sim/faults`), the `bat:` text, an unplug, and the damage they
//! do to outgoing bytes.

use crate::rng::Rng;
use reckon_ipc_types::sim_fault_kind;

/// Link faults active now, from flags or from `sim/faults`.
#[derive(Debug, Default)]
pub struct LinkFaults {
    pub corrupt_rate: f64,
    pub drop_rate: f64,
    pub insert_rate: f64,
    pub bat_text_until_ns: u64,
    pub unplug_start_ns: u64,
    pub unplugged_until_ns: u64,
    pub corrupt_until_ns: u64,
    pub drop_until_ns: u64,
    pub insert_until_ns: u64,
    pub transient_rates: (f64, f64, f64),
}

impl LinkFaults {
    pub fn rates(&self, now_ns: u64) -> (f64, f64, f64) {
        let pick = |base: f64, until: u64, transient: f64| {
            if now_ns < until {
                transient.max(base)
            } else {
                base
            }
        };
        (
            pick(
                self.corrupt_rate,
                self.corrupt_until_ns,
                self.transient_rates.0,
            ),
            pick(self.drop_rate, self.drop_until_ns, self.transient_rates.1),
            pick(
                self.insert_rate,
                self.insert_until_ns,
                self.transient_rates.2,
            ),
        )
    }

    pub fn schedule_unplug(&mut self, start_ns: u64, seconds: f64) {
        self.unplug_start_ns = start_ns;
        self.unplugged_until_ns = start_ns + (seconds.max(0.0) * 1e9) as u64;
    }

    pub fn unplugged(&self, now_ns: u64) -> bool {
        (self.unplug_start_ns..self.unplugged_until_ns).contains(&now_ns)
    }

    /// Takes a link fault from `sim/faults` (`kind`, its `rate`, until `until_ns`); false when
    /// `kind` is not a link fault.
    pub fn on_fault(&mut self, kind: u8, rate: f64, now_ns: u64, until_ns: u64) -> bool {
        match kind {
            sim_fault_kind::SERIAL_CORRUPT => {
                self.corrupt_until_ns = until_ns;
                self.transient_rates.0 = rate;
            }
            sim_fault_kind::SERIAL_DROP => {
                self.drop_until_ns = until_ns;
                self.transient_rates.1 = rate;
            }
            sim_fault_kind::SERIAL_INSERT => {
                self.insert_until_ns = until_ns;
                self.transient_rates.2 = rate;
            }
            sim_fault_kind::SERIAL_BAT_TEXT => self.bat_text_until_ns = until_ns,
            sim_fault_kind::SERIAL_UNPLUG => {
                self.schedule_unplug(now_ns, until_ns.saturating_sub(now_ns) as f64 * 1e-9)
            }
            _ => return false,
        }
        true
    }
}

/// Applies corruption, drops and insertions to outgoing bytes.
pub fn damage(bytes: &[u8], (corrupt, drop, insert): (f64, f64, f64), rng: &mut Rng) -> Vec<u8> {
    if corrupt <= 0.0 && drop <= 0.0 && insert <= 0.0 {
        return bytes.to_vec();
    }
    let mut out = Vec::with_capacity(bytes.len() + 4);
    for byte in bytes {
        if rng.chance(insert) {
            out.push((rng.next_u64() & 0xFF) as u8);
        }
        if rng.chance(drop) {
            continue;
        }
        if rng.chance(corrupt) {
            out.push(byte ^ (1 << (rng.next_u64() % 8)) as u8);
        } else {
            out.push(*byte);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_transient_fault_raises_a_rate_until_it_ends() {
        let mut link = LinkFaults {
            corrupt_rate: 0.001,
            ..LinkFaults::default()
        };
        assert_eq!(link.rates(0), (0.001, 0.0, 0.0));
        assert!(link.on_fault(sim_fault_kind::SERIAL_CORRUPT, 0.05, 0, 2 * S));
        assert!(link.on_fault(sim_fault_kind::SERIAL_DROP, 0.02, 0, S));
        assert_eq!(link.rates(S / 2), (0.05, 0.02, 0.0));
        assert_eq!(link.rates(3 * S / 2), (0.05, 0.0, 0.0));
        assert_eq!(link.rates(2 * S), (0.001, 0.0, 0.0));
        // A transient rate below the flag's does not lower it.
        assert!(link.on_fault(sim_fault_kind::SERIAL_CORRUPT, 0.0001, 2 * S, 3 * S));
        assert_eq!(link.rates(2 * S).0, 0.001);
    }

    #[test]
    fn an_unplug_lasts_its_duration_and_other_kinds_are_not_link_faults() {
        let mut link = LinkFaults::default();
        assert!(link.on_fault(sim_fault_kind::SERIAL_UNPLUG, 0.0, 10 * S, 12 * S));
        assert!(!link.unplugged(10 * S - 1));
        assert!(link.unplugged(10 * S));
        assert!(link.unplugged(12 * S - 1));
        assert!(!link.unplugged(12 * S));
        assert!(link.on_fault(sim_fault_kind::SERIAL_BAT_TEXT, 0.0, 0, 5 * S));
        assert_eq!(link.bat_text_until_ns, 5 * S);
        for kind in [
            sim_fault_kind::ENCODER_GLITCH,
            sim_fault_kind::COMPASS_EMI,
            sim_fault_kind::COMPASS_BUS_ERROR,
            200,
        ] {
            assert!(!link.on_fault(kind, 0.5, 0, S));
        }
    }

    #[test]
    fn damage_is_none_at_rate_zero_and_seeded_otherwise() {
        let bytes: Vec<u8> = (0..=255).collect();
        let mut rng = Rng::new(7);
        assert_eq!(damage(&bytes, (0.0, 0.0, 0.0), &mut rng), bytes);
        let damaged = damage(&bytes, (0.1, 0.0, 0.0), &mut Rng::new(7));
        assert_eq!(damaged.len(), bytes.len(), "corruption keeps the length");
        assert_ne!(damaged, bytes);
        assert_eq!(damaged, damage(&bytes, (0.1, 0.0, 0.0), &mut Rng::new(7)));
        assert!(damage(&bytes, (0.0, 0.2, 0.0), &mut Rng::new(7)).len() < bytes.len());
        assert!(damage(&bytes, (0.0, 0.0, 0.2), &mut Rng::new(7)).len() > bytes.len());
    }
}
