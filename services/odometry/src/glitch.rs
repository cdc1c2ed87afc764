//! Encoder glitch rejection: reject readings, not motion.
//!
//! Each wheel keeps its last *accepted* cumulative count. A reading is compared with it:
//! beyond the physical bound (1.25·v_max·dt plus a few counts) or inconsistent with the
//! commanded speed, it is rejected, and the next increment simply covers two periods, so a
//! single bad reading loses no distance. A rejected reading that the next reading confirms is
//! a persistent counter jump: the counter is re-baselined and the gap filled from the command.
//! While the bumper is pressed or a wheel has dropped, the command check is off (the robot is
//! blocked or lifted and cannot follow its command).

use reckon_ipc_types::constants::{COUNTS_PER_MM, MAX_WHEEL_SPEED_MM_S, encoder_delta};
use reckon_ipc_types::rejection_reason;

/// Tuning of the gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GlitchParams {
    /// Margin on the physical bound (1.25 = 25% over v_max).
    pub bound_factor: f64,
    /// Counts always allowed on top of either bound.
    pub slack_counts: f64,
    /// Relative tolerance of the command check.
    pub command_tolerance: f64,
    /// Largest plausible acceleration [mm/s²] (the motors' lag makes speed lag the command).
    pub max_accel_mm_s2: f64,
}

impl Default for GlitchParams {
    fn default() -> Self {
        Self {
            bound_factor: 1.25,
            slack_counts: 4.0,
            command_tolerance: 0.35,
            max_accel_mm_s2: 500.0,
        }
    }
}

/// What the gate decided for one wheel reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Accepted: the increment [counts] since the last accepted reading.
    Accepted(i32),
    /// A persistent jump was confirmed: the counter is re-baselined; the increment is the
    /// command's prediction for the whole gap [counts].
    Rebaselined(i32),
    /// Rejected for `reason` (see `rejection_reason`); no increment.
    Rejected(u8),
}

/// One wheel's gate state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGate {
    /// Last accepted counter reading.
    pub accepted_counts: u16,
    /// When it was read [ns].
    pub accepted_ns: u64,
    /// A rejected reading waiting to be confirmed as a persistent jump.
    pub pending: Option<(u16, u64)>,
    /// Commanded speed at the last reading [mm/s].
    pub last_command_mm_s: f64,
    /// Readings rejected in a row.
    pub consecutive_rejections: u32,
}

/// After this many rejections in a row the command check gives way (a stalled or pushed
/// robot must not lock the gate out for ever); the physical bound still holds.
pub const MAX_CONSECUTIVE_REJECTIONS: u32 = 8;

impl WheelGate {
    /// A gate starting from reading `counts` at `now_ns`.
    pub fn new(counts: u16, now_ns: u64) -> Self {
        Self {
            accepted_counts: counts,
            accepted_ns: now_ns,
            pending: None,
            last_command_mm_s: 0.0,
            consecutive_rejections: 0,
        }
    }

    fn plausible(
        params: &GlitchParams,
        delta: f64,
        dt_s: f64,
        command_a: f64,
        command_b: f64,
        check_command: bool,
    ) -> Result<(), u8> {
        let bound = params.bound_factor * f64::from(MAX_WHEEL_SPEED_MM_S) * dt_s * COUNTS_PER_MM
            + params.slack_counts;
        if delta.abs() > bound {
            return Err(rejection_reason::PHYSICAL_BOUND);
        }
        if check_command {
            let mean_command = 0.5 * (command_a + command_b);
            let expected = mean_command * dt_s * COUNTS_PER_MM;
            // The wheel may still be accelerating toward a new command.
            let transient = ((command_b - command_a).abs() + params.max_accel_mm_s2 * dt_s)
                * dt_s
                * COUNTS_PER_MM;
            let tolerance =
                params.command_tolerance * expected.abs() + transient + params.slack_counts;
            if (delta - expected).abs() > tolerance {
                return Err(rejection_reason::COMMAND_MISMATCH);
            }
        }
        Ok(())
    }

    /// Judges a reading of `counts` at `now_ns` with the wheel commanded at `command_mm_s`.
    pub fn judge(
        &mut self,
        params: &GlitchParams,
        counts: u16,
        now_ns: u64,
        command_mm_s: f64,
        gate_open: bool,
    ) -> Verdict {
        let dt_s = now_ns.saturating_sub(self.accepted_ns) as f64 * 1e-9;
        let previous_command = self.last_command_mm_s;
        self.last_command_mm_s = command_mm_s;
        let delta = f64::from(encoder_delta(counts, self.accepted_counts));
        let check_command = !gate_open && self.consecutive_rejections < MAX_CONSECUTIVE_REJECTIONS;
        match Self::plausible(
            params,
            delta,
            dt_s,
            previous_command,
            command_mm_s,
            check_command,
        ) {
            Ok(()) => {
                let increment = encoder_delta(counts, self.accepted_counts);
                self.accepted_counts = counts;
                self.accepted_ns = now_ns;
                self.pending = None;
                self.consecutive_rejections = 0;
                Verdict::Accepted(i32::from(increment))
            }
            Err(reason) => {
                // Does this reading confirm an earlier rejected one (a persistent jump)?
                if let Some((pending_counts, pending_ns)) = self.pending {
                    let since = now_ns.saturating_sub(pending_ns) as f64 * 1e-9;
                    let step = f64::from(encoder_delta(counts, pending_counts));
                    if Self::plausible(
                        params,
                        step,
                        since,
                        previous_command,
                        command_mm_s,
                        check_command,
                    )
                    .is_ok()
                    {
                        // Fill the whole gap (last accepted → now) from the command.
                        let gap_s = dt_s;
                        let predicted =
                            (0.5 * (previous_command + command_mm_s) * gap_s * COUNTS_PER_MM)
                                .round() as i32;
                        self.accepted_counts = counts;
                        self.accepted_ns = now_ns;
                        self.pending = None;
                        self.consecutive_rejections = 0;
                        return Verdict::Rebaselined(predicted);
                    }
                }
                self.pending = Some((counts, now_ns));
                self.consecutive_rejections += 1;
                Verdict::Rejected(reason)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STEP_NS: u64 = 15_000_000;

    fn run(readings: &[u16], command: f64) -> Vec<Verdict> {
        let params = GlitchParams::default();
        let mut gate = WheelGate::new(readings[0], 0);
        gate.last_command_mm_s = command;
        readings[1..]
            .iter()
            .enumerate()
            .map(|(i, c)| gate.judge(&params, *c, (i as u64 + 1) * STEP_NS, command, false))
            .collect()
    }

    #[test]
    fn a_single_glitch_is_rejected_and_loses_no_distance() {
        // 200 mm/s ≈ 6.75 counts per 15 ms.
        let readings = [100u16, 107, 114, 514, 127, 134];
        let verdicts = run(&readings, 200.0);
        assert_eq!(
            verdicts[2],
            Verdict::Rejected(rejection_reason::PHYSICAL_BOUND)
        );
        let total: i32 = verdicts
            .iter()
            .map(|v| match v {
                Verdict::Accepted(d) | Verdict::Rebaselined(d) => *d,
                _ => 0,
            })
            .sum();
        assert_eq!(total, 134 - 100);
    }

    #[test]
    fn a_plausible_looking_glitch_is_caught_by_the_command_check() {
        // +15 counts in one period is under the physical bound (21) but far from the command.
        let verdicts = run(&[100u16, 107, 129, 121], 200.0);
        assert_eq!(
            verdicts[1],
            Verdict::Rejected(rejection_reason::COMMAND_MISMATCH)
        );
        assert_eq!(verdicts[2], Verdict::Accepted(14));
    }

    #[test]
    fn a_persistent_jump_is_rebaselined_and_the_gap_filled_from_the_command() {
        let readings = [100u16, 107, 414, 421, 428];
        let verdicts = run(&readings, 200.0);
        assert!(matches!(verdicts[1], Verdict::Rejected(_)));
        match verdicts[2] {
            Verdict::Rebaselined(filled) => assert!((filled - 14).abs() <= 1, "{filled}"),
            other => panic!("expected a re-baseline, got {other:?}"),
        }
        assert_eq!(verdicts[3], Verdict::Accepted(7));
    }

    #[test]
    fn wraps_in_both_directions() {
        assert_eq!(run(&[65530u16, 1], 200.0)[0], Verdict::Accepted(7));
        assert_eq!(run(&[3u16, 65532], -200.0)[0], Verdict::Accepted(-7));
    }

    #[test]
    fn an_open_gate_accepts_a_stalled_wheel_and_a_closed_one_does_not_lock_out() {
        let params = GlitchParams::default();
        let step = 100_000_000; // 100 ms: a stall is far from the command's 45 counts
        let mut gate = WheelGate::new(100, 0);
        gate.last_command_mm_s = 200.0;
        // Bumper pressed: the wheel does not turn although commanded.
        assert_eq!(
            gate.judge(&params, 100, step, 200.0, true),
            Verdict::Accepted(0)
        );
        assert!(matches!(
            gate.judge(&params, 100, 2 * step, 200.0, false),
            Verdict::Rejected(_)
        ));
        // Still stalled after the bumper: the gate gives way instead of locking out.
        let later: Vec<Verdict> = (3..20)
            .map(|i| gate.judge(&params, 100, i * step, 200.0, false))
            .collect();
        assert!(later.contains(&Verdict::Accepted(0)), "{later:?}");
    }
}
