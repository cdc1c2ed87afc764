//! The driver's decisions, pure: which wheel speeds to send given the commands seen, the
//! dead-man timer, the commands' own validity and the robot's wheel-drop state.

use reckon_ipc_types::WheelSpeedCommand;

/// Why the wheels are driven as they are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveReason {
    /// Following a valid command.
    Commanded,
    /// No command was ever received.
    NoCommand,
    /// No command within the dead-man timeout.
    DeadMan,
    /// The last command's `valid_until_ns` has passed.
    Expired,
    /// A wheel has dropped: stopped until the wheels are down and a new command arrives.
    WheelDrop,
    /// The safe stop is latched (by the daemon, or by the driver's own dead-man after the
    /// controller went away): stopped, every command ignored until the daemon clears it and a
    /// new command arrives.
    Latched,
}

/// The dead-man timer and command arbitration.
#[derive(Debug, Clone)]
pub struct DriveArbiter {
    dead_man_ns: u64,
    last: Option<(WheelSpeedCommand, u64)>,
    wheel_dropped: bool,
    latched: bool,
    /// When the driver latched by itself (dead-man with no command publisher left).
    own_latch_ns: Option<u64>,
    ignored_latched: u32,
}

impl DriveArbiter {
    /// An arbiter that stops the wheels `dead_man_ns` after the last command.
    pub fn new(dead_man_ns: u64) -> Self {
        Self {
            dead_man_ns,
            last: None,
            wheel_dropped: false,
            latched: false,
            own_latch_ns: None,
            ignored_latched: 0,
        }
    }

    /// A command arrived at `now_ns`. While the safe stop is latched it is ignored (and
    /// counted when it asked the wheels to move).
    pub fn on_command(&mut self, command: &WheelSpeedCommand, now_ns: u64) {
        if self.latched() {
            if command.left_mm_s != 0 || command.right_mm_s != 0 {
                self.ignored_latched = self.ignored_latched.saturating_add(1);
            }
            return;
        }
        self.last = Some((*command, now_ns));
    }

    /// The daemon's safe-stop latch and its latest clear. Latching forgets the last command,
    /// so after the latch is cleared the robot stays stopped until a new command arrives. A
    /// clear later than the driver's own latch releases that one too.
    pub fn on_latch(&mut self, latched: bool, cleared_at_ns: u64) {
        if latched && !self.latched {
            self.last = None;
        }
        self.latched = latched;
        if self.own_latch_ns.is_some_and(|since| cleared_at_ns > since) {
            self.own_latch_ns = None;
        }
    }

    /// Called when the wheels would stop for the dead-man at `now_ns`: with nobody left to
    /// command them (`command_publishers == 0`, the controller is gone) under a supervising
    /// daemon, the driver latches by itself until the daemon clears it; a late command from a
    /// stale process can then no longer move the robot.
    pub fn on_orphaned(&mut self, now_ns: u64, command_publishers: usize, supervised: bool) {
        if command_publishers == 0
            && supervised
            && self.own_latch_ns.is_none()
            && self.dead_man_elapsed(now_ns)
        {
            self.own_latch_ns = Some(now_ns);
            self.last = None;
        }
    }

    fn dead_man_elapsed(&self, now_ns: u64) -> bool {
        self.last
            .is_some_and(|(_, received_ns)| now_ns.saturating_sub(received_ns) > self.dead_man_ns)
    }

    /// True while the safe stop is latched, by the daemon or by the driver's own dead-man.
    pub fn latched(&self) -> bool {
        self.latched || self.own_latch_ns.is_some()
    }

    /// True while the driver's own dead-man latch holds.
    pub fn own_latch(&self) -> bool {
        self.own_latch_ns.is_some()
    }

    /// Moving commands ignored while latched, since the driver started.
    pub fn ignored_while_latched(&self) -> u32 {
        self.ignored_latched
    }

    /// The robot reported its wheel-drop state. A drop forgets the last command, so the robot
    /// stays stopped until a new command arrives after the wheels are back down.
    pub fn on_wheel_drop(&mut self, dropped: bool) {
        if dropped && !self.wheel_dropped {
            self.last = None;
        }
        self.wheel_dropped = dropped;
    }

    /// The wheel speeds (left, right) to send at `now_ns`, and why.
    pub fn wheel_speeds(&self, now_ns: u64) -> (i16, i16, DriveReason) {
        if self.latched() {
            return (0, 0, DriveReason::Latched);
        }
        if self.wheel_dropped {
            return (0, 0, DriveReason::WheelDrop);
        }
        let Some((command, received_ns)) = self.last else {
            return (0, 0, DriveReason::NoCommand);
        };
        if now_ns.saturating_sub(received_ns) > self.dead_man_ns {
            return (0, 0, DriveReason::DeadMan);
        }
        if command.valid_until_ns != 0 && now_ns > command.valid_until_ns {
            return (0, 0, DriveReason::Expired);
        }
        (
            crate::oi::clamp_speed(command.left_mm_s),
            crate::oi::clamp_speed(command.right_mm_s),
            DriveReason::Commanded,
        )
    }

    /// When the current command stops being followed (dead-man or validity), if it is.
    pub fn next_deadline_ns(&self) -> Option<u64> {
        let (command, received_ns) = self.last?;
        let dead_man = received_ns.saturating_add(self.dead_man_ns);
        Some(if command.valid_until_ns != 0 {
            dead_man.min(command.valid_until_ns)
        } else {
            dead_man
        })
    }
}

/// Something the command thread says once, when it starts to hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// No command within the dead-man timeout: the wheels stop.
    DeadMan,
    /// The last command's validity passed: the wheels stop.
    Expired,
    /// A wheel dropped: the wheels stop.
    WheelDrop,
    /// The dead-man ran out with no controller left: the driver latched the safe stop itself.
    OwnLatch,
}

/// A change of the daemon's safe-stop latch as the command thread sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchChange {
    /// The daemon latched it: wheels stopped, commands ignored.
    Latched,
    /// The daemon cleared it (and the driver's own latch with it).
    Cleared,
}

/// What the command thread does after a wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// Drive Direct (left, right) to write, when it differs from what the robot has.
    pub send: Option<(i16, i16)>,
    /// Why the wheels now do what they do, when that changed.
    pub notice: Option<Notice>,
    /// The safe stop is latched (stamped on the sensor frames).
    pub latched: bool,
}

/// The command thread's decisions around a [`DriveArbiter`]: what to write and when to wake,
/// each new command written even when unchanged (so the robot hears from the driver at the
/// command rate), a changed speed written until a write succeeds.
#[derive(Debug, Clone)]
pub struct Commander {
    arbiter: DriveArbiter,
    last_sent: Option<(i16, i16)>,
    last_reason: DriveReason,
}

impl Commander {
    /// Stops the wheels `dead_man_ns` after the last command.
    pub fn new(dead_man_ns: u64) -> Self {
        Self {
            arbiter: DriveArbiter::new(dead_man_ns),
            last_sent: None,
            last_reason: DriveReason::NoCommand,
        }
    }

    /// The arbitration state.
    pub fn arbiter(&self) -> &DriveArbiter {
        &self.arbiter
    }

    /// A command arrived at `now_ns`.
    pub fn on_command(&mut self, command: &WheelSpeedCommand, now_ns: u64) {
        self.arbiter.on_command(command, now_ns);
        self.last_sent = None;
    }

    /// The daemon's latch sample.
    pub fn on_latch(&mut self, latched: bool, cleared_at_ns: u64) -> Option<LatchChange> {
        let was_latched = self.arbiter.latched();
        self.arbiter.on_latch(latched, cleared_at_ns);
        if latched && !was_latched {
            Some(LatchChange::Latched)
        } else if was_latched && !self.arbiter.latched() {
            Some(LatchChange::Cleared)
        } else {
            None
        }
    }

    /// How long to wait from `now_ns`: until just after the current command stops being
    /// followed, at most `longest_ns` (the heartbeat period).
    pub fn wait_ns(&self, now_ns: u64, longest_ns: u64) -> u64 {
        const PAST_DEADLINE_NS: u64 = reckon_ipc_types::time::NS_PER_MS;
        self.arbiter
            .next_deadline_ns()
            .map(|deadline| deadline.saturating_sub(now_ns))
            .filter(|ns| *ns > 0)
            .map_or(longest_ns, |ns| {
                ns.saturating_add(PAST_DEADLINE_NS).min(longest_ns)
            })
    }

    /// The decision at `now_ns`, with the robot's wheel-drop state, the number of processes
    /// publishing commands, and whether a daemon supervises (it publishes the latch).
    pub fn step(
        &mut self,
        now_ns: u64,
        wheel_dropped: bool,
        command_publishers: usize,
        supervised: bool,
    ) -> Step {
        let mut notice = None;
        self.arbiter.on_wheel_drop(wheel_dropped);
        if self.arbiter.wheel_speeds(now_ns).2 == DriveReason::DeadMan && !self.arbiter.latched() {
            self.arbiter
                .on_orphaned(now_ns, command_publishers, supervised);
            if self.arbiter.own_latch() {
                notice = Some(Notice::OwnLatch);
            }
        }
        let (left, right, reason) = self.arbiter.wheel_speeds(now_ns);
        if reason != self.last_reason {
            notice = notice.or(match reason {
                DriveReason::DeadMan => Some(Notice::DeadMan),
                DriveReason::Expired => Some(Notice::Expired),
                DriveReason::WheelDrop => Some(Notice::WheelDrop),
                _ => None,
            });
            self.last_reason = reason;
        }
        Step {
            send: (self.last_sent != Some((left, right))).then_some((left, right)),
            notice,
            latched: self.arbiter.latched(),
        }
    }

    /// The robot took the speeds of the last step.
    pub fn sent(&mut self, speeds: (i16, i16)) {
        self.last_sent = Some(speeds);
    }
}

/// A change of the serial link's state ([`LinkMonitor`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkChange {
    /// Good frames arrive (again).
    Up,
    /// No good frame within the timeout: the robot may have been reset or switched off.
    Silent,
}

/// The serial link's health from the good frames that arrive: up at the first one, silent
/// once after `timeout_ns` without one (the driver then asks for the stream again).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkMonitor {
    timeout_ns: u64,
    last_frame_ns: u64,
    up: bool,
    silent: bool,
}

impl LinkMonitor {
    /// A link opened at `now_ns`: the timeout runs from there.
    pub fn opened(timeout_ns: u64, now_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_frame_ns: now_ns,
            up: false,
            silent: false,
        }
    }

    /// Good frames arrived at `now_ns`: [`LinkChange::Up`] when the link was not up.
    pub fn on_frames(&mut self, now_ns: u64) -> Option<LinkChange> {
        self.last_frame_ns = now_ns;
        self.silent = false;
        (!std::mem::replace(&mut self.up, true)).then_some(LinkChange::Up)
    }

    /// At `now_ns`: [`LinkChange::Silent`] once per silence longer than the timeout.
    pub fn check(&mut self, now_ns: u64) -> Option<LinkChange> {
        if self.silent || now_ns.saturating_sub(self.last_frame_ns) <= self.timeout_ns {
            return None;
        }
        self.silent = true;
        self.up = false;
        Some(LinkChange::Silent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_link_is_up_at_its_first_frame_and_silent_once_per_silence() {
        let ms = 1_000_000;
        let mut link = LinkMonitor::opened(500 * ms, 0);
        assert_eq!(link.check(400 * ms), None);
        assert_eq!(link.on_frames(450 * ms), Some(LinkChange::Up));
        assert_eq!(link.on_frames(465 * ms), None);
        assert_eq!(link.check(965 * ms), None);
        assert_eq!(link.check(966 * ms), Some(LinkChange::Silent));
        assert_eq!(link.check(5_000 * ms), None, "once per silence");
        assert_eq!(link.on_frames(5_001 * ms), Some(LinkChange::Up));
        // Never a frame: silent after the timeout from the opening.
        assert_eq!(
            LinkMonitor::opened(500 * ms, 0).check(501 * ms),
            Some(LinkChange::Silent)
        );
    }

    fn command(left: i16, right: i16, valid_until_ns: u64) -> WheelSpeedCommand {
        WheelSpeedCommand {
            left_mm_s: left,
            right_mm_s: right,
            valid_until_ns,
            ..Default::default()
        }
    }

    const MS: u64 = reckon_ipc_types::time::NS_PER_MS;

    #[test]
    fn the_commander_writes_each_new_command_and_a_changed_speed_until_it_is_taken() {
        let mut commander = Commander::new(500 * MS);
        let step = commander.step(0, false, 1, true);
        assert_eq!(step.send, Some((0, 0)), "the first wake writes a stop");
        commander.sent((0, 0));
        assert_eq!(commander.step(MS, false, 1, true).send, None);
        commander.on_command(&command(100, 120, 0), 2 * MS);
        let step = commander.step(2 * MS, false, 1, true);
        assert_eq!(step.send, Some((100, 120)));
        // Not taken (the port was closed): asked again.
        assert_eq!(
            commander.step(3 * MS, false, 1, true).send,
            Some((100, 120))
        );
        commander.sent((100, 120));
        assert_eq!(commander.step(4 * MS, false, 1, true).send, None);
        // The same command again is written again.
        commander.on_command(&command(100, 120, 0), 5 * MS);
        assert_eq!(
            commander.step(5 * MS, false, 1, true).send,
            Some((100, 120))
        );
    }

    #[test]
    fn the_commander_says_once_why_the_wheels_stop() {
        let mut commander = Commander::new(500 * MS);
        commander.on_command(&command(100, 100, 0), 0);
        assert_eq!(commander.step(0, false, 1, true).notice, None);
        let step = commander.step(501 * MS, false, 1, true);
        assert_eq!(
            (step.send, step.notice),
            (Some((0, 0)), Some(Notice::DeadMan))
        );
        assert_eq!(commander.step(600 * MS, false, 1, true).notice, None);
        commander.on_command(&command(100, 100, 700 * MS), 650 * MS);
        assert_eq!(commander.step(650 * MS, false, 1, true).notice, None);
        assert_eq!(
            commander.step(701 * MS, false, 1, true).notice,
            Some(Notice::Expired)
        );
        commander.on_command(&command(100, 100, 0), 710 * MS);
        let step = commander.step(711 * MS, true, 1, true);
        assert_eq!(
            (step.send, step.notice),
            (Some((0, 0)), Some(Notice::WheelDrop))
        );
    }

    #[test]
    fn the_commander_latches_itself_once_when_the_controller_is_gone() {
        let mut commander = Commander::new(500 * MS);
        commander.on_command(&command(100, 100, 0), 0);
        commander.step(0, false, 1, true);
        let step = commander.step(501 * MS, false, 0, true);
        assert_eq!(step.notice, Some(Notice::OwnLatch));
        assert!(step.latched);
        assert_eq!(commander.step(600 * MS, false, 0, true).notice, None);
        commander.on_command(&command(100, 100, 0), 610 * MS);
        assert_eq!(commander.step(610 * MS, false, 1, true).send, Some((0, 0)));
        assert_eq!(commander.arbiter().ignored_while_latched(), 1);
        // The daemon's clear releases it; the next command drives.
        assert_eq!(
            commander.on_latch(false, 700 * MS),
            Some(LatchChange::Cleared)
        );
        commander.on_command(&command(50, 50, 0), 710 * MS);
        assert_eq!(
            commander.step(710 * MS, false, 1, true).send,
            Some((50, 50))
        );
        // Unsupervised (no daemon): never latched by itself.
        let mut alone = Commander::new(500 * MS);
        alone.on_command(&command(100, 100, 0), 0);
        assert_eq!(
            alone.step(501 * MS, false, 0, false).notice,
            Some(Notice::DeadMan)
        );
    }

    #[test]
    fn the_commander_wakes_just_after_the_deadline_or_at_the_heartbeat() {
        let heartbeat_ns = 100 * MS;
        let mut commander = Commander::new(500 * MS);
        assert_eq!(commander.wait_ns(0, heartbeat_ns), heartbeat_ns);
        commander.on_command(&command(100, 100, 30 * MS), 0);
        assert_eq!(commander.wait_ns(10 * MS, heartbeat_ns), 21 * MS);
        assert_eq!(commander.wait_ns(40 * MS, heartbeat_ns), heartbeat_ns);
        assert_eq!(commander.on_latch(true, 0), Some(LatchChange::Latched));
        assert_eq!(commander.on_latch(true, 0), None);
    }

    #[test]
    fn a_latched_safe_stop_ignores_and_counts_commands_until_cleared_and_commanded_anew() {
        let mut arbiter = DriveArbiter::new(250 * MS);
        arbiter.on_command(&command(200, 200, 0), 0);
        assert_eq!(arbiter.wheel_speeds(MS).2, DriveReason::Commanded);
        arbiter.on_latch(true, 0);
        assert_eq!(arbiter.wheel_speeds(2 * MS), (0, 0, DriveReason::Latched));
        for i in 0..200u64 {
            arbiter.on_command(&command(200, 200, 0), (3 + i) * MS);
            assert_eq!(
                arbiter.wheel_speeds((3 + i) * MS),
                (0, 0, DriveReason::Latched)
            );
        }
        // The daemon's own zero commands are not counted.
        arbiter.on_command(&command(0, 0, 0), 300 * MS);
        assert_eq!(arbiter.ignored_while_latched(), 200);
        assert_eq!(arbiter.next_deadline_ns(), None);
        // Cleared: still stopped until a new command arrives.
        arbiter.on_latch(false, 0);
        assert_eq!(arbiter.wheel_speeds(301 * MS).2, DriveReason::NoCommand);
        arbiter.on_command(&command(100, 100, 0), 302 * MS);
        assert_eq!(
            arbiter.wheel_speeds(303 * MS),
            (100, 100, DriveReason::Commanded)
        );
    }

    #[test]
    fn the_dead_man_latches_when_the_controller_is_gone_until_a_later_daemon_clear() {
        let mut arbiter = DriveArbiter::new(250 * MS);
        // Never commanded, or the controller still there, or no daemon: no latch.
        arbiter.on_orphaned(1000 * MS, 0, true);
        assert!(!arbiter.latched());
        arbiter.on_command(&command(100, 100, 0), 1000 * MS);
        arbiter.on_orphaned(1100 * MS, 0, true);
        assert!(!arbiter.latched(), "the dead-man has not fired yet");
        arbiter.on_orphaned(1300 * MS, 1, true);
        arbiter.on_orphaned(1300 * MS, 0, false);
        assert!(!arbiter.latched());
        // The controller gone under a daemon: latched, a stale command is ignored and counted.
        arbiter.on_orphaned(1300 * MS, 0, true);
        assert!(arbiter.own_latch());
        arbiter.on_command(&command(200, 200, 0), 1310 * MS);
        assert_eq!(
            arbiter.wheel_speeds(1320 * MS),
            (0, 0, DriveReason::Latched)
        );
        assert_eq!(arbiter.ignored_while_latched(), 1);
        // A clear from before the latch does not release it; a later one does.
        arbiter.on_latch(false, 1200 * MS);
        assert!(arbiter.latched());
        arbiter.on_latch(false, 1400 * MS);
        assert!(!arbiter.latched());
        assert_eq!(arbiter.wheel_speeds(1410 * MS).2, DriveReason::NoCommand);
        arbiter.on_command(&command(50, 50, 0), 1420 * MS);
        assert_eq!(
            arbiter.wheel_speeds(1430 * MS),
            (50, 50, DriveReason::Commanded)
        );
    }

    #[test]
    fn stops_when_commands_stop_for_the_dead_man_timeout() {
        let mut arbiter = DriveArbiter::new(250 * MS);
        assert_eq!(arbiter.wheel_speeds(0).2, DriveReason::NoCommand);
        arbiter.on_command(&command(100, 120, 0), 1000 * MS);
        assert_eq!(
            arbiter.wheel_speeds(1200 * MS),
            (100, 120, DriveReason::Commanded)
        );
        assert_eq!(
            arbiter.wheel_speeds(1251 * MS),
            (0, 0, DriveReason::DeadMan)
        );
        assert_eq!(arbiter.next_deadline_ns(), Some(1250 * MS));
    }

    #[test]
    fn honours_the_commands_own_validity_and_clamps() {
        let mut arbiter = DriveArbiter::new(250 * MS);
        arbiter.on_command(&command(900, -900, 1100 * MS), 1000 * MS);
        assert_eq!(
            arbiter.wheel_speeds(1050 * MS),
            (500, -500, DriveReason::Commanded)
        );
        assert_eq!(arbiter.wheel_speeds(1101 * MS).2, DriveReason::Expired);
    }

    #[test]
    fn a_wheel_drop_stops_until_a_new_command_after_it() {
        let mut arbiter = DriveArbiter::new(250 * MS);
        arbiter.on_command(&command(100, 100, 0), 0);
        arbiter.on_wheel_drop(true);
        assert_eq!(arbiter.wheel_speeds(MS).2, DriveReason::WheelDrop);
        arbiter.on_wheel_drop(false);
        assert_eq!(arbiter.wheel_speeds(2 * MS).2, DriveReason::NoCommand);
        arbiter.on_command(&command(50, 50, 0), 3 * MS);
        assert_eq!(
            arbiter.wheel_speeds(4 * MS),
            (50, 50, DriveReason::Commanded)
        );
    }

    mod properties {
        //! Arbitrary commands, validity times and clocks: never a panic, the wheels always within
        //! ±500 mm/s, and stopped once the dead-man time has passed.
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn arbitration_never_panics_and_stays_within_limits(
                dead_man_ns in any::<u64>(),
                commands in proptest::collection::vec((any::<i16>(), any::<i16>(), any::<u64>(), any::<u64>(), any::<bool>()), 1..5),
                now in any::<u64>(),
            ) {
                let mut arbiter = DriveArbiter::new(dead_man_ns);
                for (left, right, valid_until_ns, at_ns, dropped) in commands {
                    arbiter.on_wheel_drop(dropped);
                    arbiter.on_command(&WheelSpeedCommand { left_mm_s: left, right_mm_s: right, valid_until_ns, ..WheelSpeedCommand::default() }, at_ns);
                    let _ = arbiter.next_deadline_ns();
                }
                let (left, right, reason) = arbiter.wheel_speeds(now);
                prop_assert!(left.abs() <= 500 && right.abs() <= 500);
                if reason != DriveReason::Commanded {
                    prop_assert_eq!((left, right), (0, 0));
                }
            }
        }
    }
}
