//! A setpoint that came over the network, made safe for the robot. Its deadline was on the
//! sender's clock: what is kept is how long it had left when sent, counted from its arrival
//! on the robot and never more than the bridge's command validity, so a ground station that
//! falls silent (or a link that drops) stops the robot instead of leaving it driving.

use reckon_ipc_types::{HeadingSetpoint, setpoint_mode};

/// The setpoint to publish on the robot for `remote`, received at `now_ns` (robot clock).
/// Stops keep no deadline (a stop is safe for ever); everything else expires within
/// `max_validity_ns` of arrival. The header is the publisher's to stamp.
pub fn localise(remote: &HeadingSetpoint, now_ns: u64, max_validity_ns: u64) -> HeadingSetpoint {
    let mut local = *remote;
    local.header = Default::default();
    if remote.mode == setpoint_mode::STOP {
        local.deadline_ns = 0;
        return local;
    }
    let left_ns = if remote.deadline_ns == 0 {
        max_validity_ns
    } else {
        remote
            .deadline_ns
            .saturating_sub(remote.header.published_ns)
            .min(max_validity_ns)
    };
    local.deadline_ns = now_ns + left_ns;
    local
}

#[cfg(test)]
mod tests {
    use super::*;

    fn remote(mode: u8, published_ns: u64, deadline_ns: u64) -> HeadingSetpoint {
        let mut setpoint = HeadingSetpoint {
            mode,
            yaw_rad: 1.5,
            speed_mm_s: 100.0,
            deadline_ns,
            ..HeadingSetpoint::default()
        };
        setpoint.header.published_ns = published_ns;
        setpoint.header.sequence = 9;
        setpoint
    }

    #[test]
    fn the_deadline_moves_to_the_robot_clock_and_is_bounded() {
        let max = 1_000_000_000;
        // 300 ms left on a clock far from the robot's.
        let local = localise(
            &remote(
                setpoint_mode::HOLD_HEADING,
                900_000_000_000,
                900_300_000_000,
            ),
            5_000,
            max,
        );
        assert_eq!(local.deadline_ns, 5_000 + 300_000_000);
        assert_eq!((local.yaw_rad, local.speed_mm_s), (1.5, 100.0));
        assert_eq!(local.header.sequence, 0);
        // "Never" and "in an hour" both become the validity.
        let never = localise(&remote(setpoint_mode::TURN_IN_PLACE, 7, 0), 5_000, max);
        assert_eq!(never.deadline_ns, 5_000 + max);
        let hour = localise(
            &remote(setpoint_mode::SPIN, 7, 3_600_000_000_007),
            5_000,
            max,
        );
        assert_eq!(hour.deadline_ns, 5_000 + max);
        // Already expired when sent: expires on arrival.
        let late = localise(&remote(setpoint_mode::HOLD_HEADING, 100, 50), 5_000, max);
        assert_eq!(late.deadline_ns, 5_000);
    }

    #[test]
    fn a_stop_has_no_deadline() {
        let stop = localise(&remote(setpoint_mode::STOP, 7, 99), 5_000, 1_000);
        assert_eq!(stop.deadline_ns, 0);
        assert_eq!(stop.mode, setpoint_mode::STOP);
    }
}
