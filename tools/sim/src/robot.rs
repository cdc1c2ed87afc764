//! The Create 2's Open Interface as a state machine: modes, exact argument counts, Safe-mode
//! reflexes, Stop and Reset, sensors / query list / stream, paced output. Pure: fed bytes,
//! the world and the time; writes what the robot would send into an [`Outbox`].

use crate::world::World;
use reckon_create2_oi::{self as oi, PacketValues, opcode};
use reckon_ipc_types::constants::{OI_BAUD, STREAM_PERIOD_NS, WHEEL_BASE_MM};
use reckon_ipc_types::oi_mode;
use std::collections::VecDeque;

/// Bytes the robot will send, each message due at a time, paced at the baud rate.
#[derive(Debug, Default)]
pub struct Outbox {
    queue: VecDeque<(u64, Vec<u8>)>,
    link_free_at_ns: u64,
    /// Processing latency before a reply starts [ns].
    pub reply_latency_ns: u64,
}

impl Outbox {
    /// An empty outbox with 1 ms of reply latency.
    pub fn new() -> Self {
        Self {
            queue: VecDeque::new(),
            link_free_at_ns: 0,
            reply_latency_ns: 1_000_000,
        }
    }

    fn transfer_ns(bytes: usize) -> u64 {
        bytes as u64 * 10 * 1_000_000_000 / u64::from(OI_BAUD)
    }

    /// Queues `bytes` to be complete on the wire `latency_ns` + their transfer time after
    /// `now_ns` (later if the link is still busy).
    pub fn send(&mut self, now_ns: u64, latency_ns: u64, bytes: Vec<u8>) {
        let start = (now_ns + latency_ns).max(self.link_free_at_ns);
        let done = start + Self::transfer_ns(bytes.len());
        self.link_free_at_ns = done;
        self.queue.push_back((done, bytes));
    }

    /// Queues text at an absolute time (boot banner), outside the pacing.
    pub fn send_at(&mut self, due_ns: u64, bytes: Vec<u8>) {
        let index = self
            .queue
            .iter()
            .position(|(due, _)| *due > due_ns)
            .unwrap_or(self.queue.len());
        self.queue.insert(index, (due_ns, bytes));
    }

    /// Takes the next message due by `now_ns`.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<Vec<u8>> {
        if self.queue.front().is_some_and(|(due, _)| *due <= now_ns) {
            self.queue.pop_front().map(|(_, bytes)| bytes)
        } else {
            None
        }
    }

    /// When the next message is due.
    pub fn next_due(&self) -> Option<u64> {
        self.queue.front().map(|(due, _)| *due)
    }

    /// Drops everything queued (client gone).
    pub fn clear(&mut self) {
        self.queue.clear();
    }
}

/// The robot's OI state.
#[derive(Debug)]
pub struct Robot {
    /// OI mode (see `oi_mode`).
    pub mode: u8,
    pending_op: Option<u8>,
    data: Vec<u8>,
    stream_ids: Vec<u8>,
    stream_paused: bool,
    next_frame_ns: u64,
    requested_velocity_mm_s: i16,
    requested_radius_mm: i16,
    requested_right_mm_s: i16,
    requested_left_mm_s: i16,
    distance_since_read_mm: f64,
    angle_since_read_deg: f64,
    last_travel_mm: (f64, f64),
    battery_charge_mah: f64,
    /// Print `bat:` telemetry once a second while in Off mode (the real firmware does).
    pub bat_text_in_off: bool,
    next_bat_ns: u64,
    /// Commands with bad or unknown opcodes seen.
    pub unknown_opcodes: u64,
}

impl Default for Robot {
    fn default() -> Self {
        Self::new()
    }
}

impl Robot {
    /// A robot that just powered on: Off.
    pub fn new() -> Self {
        Self {
            mode: oi_mode::OFF,
            pending_op: None,
            data: Vec::with_capacity(64),
            stream_ids: Vec::new(),
            stream_paused: false,
            next_frame_ns: 0,
            requested_velocity_mm_s: 0,
            requested_radius_mm: 0,
            requested_right_mm_s: 0,
            requested_left_mm_s: 0,
            distance_since_read_mm: 0.0,
            angle_since_read_deg: 0.0,
            last_travel_mm: (0.0, 0.0),
            battery_charge_mah: 2600.0,
            bat_text_in_off: false,
            next_bat_ns: 0,
            unknown_opcodes: 0,
        }
    }

    /// True while a stream is configured and not paused.
    pub fn streaming(&self) -> bool {
        !self.stream_ids.is_empty() && !self.stream_paused
    }

    /// The client went away: streams stop and half-received commands are dropped. The mode and
    /// the wheels stay as they were, as on the real robot when its cable is pulled.
    pub fn client_gone(&mut self) {
        self.stream_ids.clear();
        self.pending_op = None;
        self.data.clear();
    }

    /// One byte from the client.
    pub fn receive(&mut self, byte: u8, world: &mut World, now_ns: u64, out: &mut Outbox) {
        let op = match self.pending_op {
            Some(op) => {
                self.data.push(byte);
                op
            }
            None => {
                if self.mode == oi_mode::OFF && byte != opcode::START && byte != opcode::RESET {
                    return; // Off listens only for Start (and Reset).
                }
                if !oi::is_known_opcode(byte) {
                    self.unknown_opcodes += 1;
                    return;
                }
                self.pending_op = Some(byte);
                self.data.clear();
                byte
            }
        };
        match oi::command_data_len(op, &self.data) {
            Some(needed) if self.data.len() >= needed => {
                self.pending_op = None;
                let data = std::mem::take(&mut self.data);
                self.execute(op, &data, world, now_ns, out);
                self.data = data;
                self.data.clear();
            }
            _ => {} // wait for more bytes, forever, as the real robot does
        }
    }

    fn actuators_allowed(&self) -> bool {
        self.mode == oi_mode::SAFE || self.mode == oi_mode::FULL
    }

    fn stop_motion(&mut self, world: &mut World) {
        world.command(0.0, 0.0);
        self.requested_left_mm_s = 0;
        self.requested_right_mm_s = 0;
        self.requested_velocity_mm_s = 0;
        self.requested_radius_mm = 0;
    }

    fn execute(&mut self, op: u8, data: &[u8], world: &mut World, now_ns: u64, out: &mut Outbox) {
        let word = |i: usize| i16::from_be_bytes([data[i], data[i + 1]]);
        match op {
            opcode::START => self.mode = oi_mode::PASSIVE,
            opcode::SAFE | opcode::CONTROL => self.mode = oi_mode::SAFE,
            opcode::FULL => self.mode = oi_mode::FULL,
            opcode::POWER | opcode::SPOT | opcode::CLEAN | opcode::MAX | opcode::SEEK_DOCK => {
                self.stop_motion(world);
                self.mode = oi_mode::PASSIVE;
            }
            opcode::STOP => {
                self.stop_motion(world);
                self.stream_ids.clear();
                self.mode = oi_mode::OFF;
                self.next_bat_ns = now_ns + 1_000_000_000;
            }
            opcode::RESET => {
                self.stop_motion(world);
                self.stream_ids.clear();
                self.mode = oi_mode::OFF;
                out.clear();
                out.send_at(now_ns + 15_000_000, b"Soft reset!\n".to_vec());
                out.send_at(now_ns + 1_000_000_000, vec![0xFE]);
                out.send_at(
                    now_ns + 3_000_000_000,
                    b"Roomba by iRobot!\r\nstm32\r\n2015-12-18-1607-L   \r\nbattery-current-zero 254\r\n"
                        .to_vec(),
                );
                out.send_at(
                    now_ns + 4_000_000_000,
                    b"\r\nr3-robot/tags/release-stm32-3.7.1:6174 CLEAN (reckon-sim)\r\n".to_vec(),
                );
                self.next_bat_ns = now_ns + 5_000_000_000;
            }
            opcode::DRIVE if self.actuators_allowed() => {
                let velocity = oi::clamp_speed(word(0));
                let radius = word(2);
                self.requested_velocity_mm_s = velocity;
                self.requested_radius_mm = radius;
                let v = f64::from(velocity);
                let (left, right) = match radius {
                    oi::RADIUS_STRAIGHT | 0x7FFF => (v, v),
                    oi::RADIUS_SPIN_CLOCKWISE => (v, -v),
                    oi::RADIUS_SPIN_COUNTER_CLOCKWISE => (-v, v),
                    r => {
                        let r = f64::from(r.clamp(-2000, 2000));
                        let half = WHEEL_BASE_MM / 2.0;
                        (v * (r - half) / r, v * (r + half) / r)
                    }
                };
                world.command(left, right);
            }
            opcode::DRIVE_DIRECT if self.actuators_allowed() => {
                let right = oi::clamp_speed(word(0));
                let left = oi::clamp_speed(word(2));
                self.requested_right_mm_s = right;
                self.requested_left_mm_s = left;
                world.command(f64::from(left), f64::from(right));
            }
            opcode::DRIVE_PWM if self.actuators_allowed() => {
                let scale = 500.0 / 255.0;
                let right = f64::from(word(0).clamp(-255, 255)) * scale;
                let left = f64::from(word(2).clamp(-255, 255)) * scale;
                world.command(left, right);
            }
            opcode::SENSORS => {
                let id = data[0];
                if let Some(size) = oi::data_size(id) {
                    let values = self.read_values(world);
                    let mut bytes = vec![0u8; size];
                    values.encode_packet(id, &mut bytes);
                    out.send(now_ns, out.reply_latency_ns, bytes);
                }
            }
            opcode::QUERY_LIST => {
                let ids = &data[1..];
                let values = self.read_values(world);
                let mut bytes = Vec::new();
                for id in ids {
                    if let Some(size) = oi::data_size(*id) {
                        let start = bytes.len();
                        bytes.resize(start + size, 0);
                        values.encode_packet(*id, &mut bytes[start..]);
                    }
                }
                out.send(now_ns, out.reply_latency_ns, bytes);
            }
            opcode::STREAM => {
                self.stream_ids = data[1..]
                    .iter()
                    .copied()
                    .filter(|id| oi::data_size(*id).is_some())
                    .collect();
                self.stream_paused = false;
                // The first frame cannot start before the command was received and processed.
                self.next_frame_ns = now_ns + out.reply_latency_ns;
            }
            opcode::PAUSE_RESUME => {
                self.stream_paused = data[0] == 0;
                if !self.stream_paused {
                    self.next_frame_ns = now_ns + out.reply_latency_ns;
                }
            }
            _ => {} // accepted, no effect in the simulation (LEDs, songs, schedule, …)
        }
    }

    /// Values of every packet for one reading: distance and angle reset, encoders read once.
    pub fn read_values(&mut self, world: &mut World) -> PacketValues {
        let mut values = PacketValues::default();
        for id in 7..=58u8 {
            values.set(id, 0);
        }
        values.set(7, i32::from(world.bumps_wheel_drops));
        values.set(
            19,
            self.distance_since_read_mm.round().clamp(-32768.0, 32767.0) as i32,
        );
        values.set(
            20,
            self.angle_since_read_deg.round().clamp(-32768.0, 32767.0) as i32,
        );
        self.distance_since_read_mm = 0.0;
        self.angle_since_read_deg = 0.0;
        let speed = world.left.rotation_mm_s.abs() + world.right.rotation_mm_s.abs();
        let current_ma = -(180.0 + 0.6 * speed);
        values.set(21, 0);
        values.set(22, (15_800.0 + self.battery_charge_mah * 0.5) as i32);
        values.set(23, current_ma as i32);
        values.set(24, 27);
        values.set(25, self.battery_charge_mah as i32);
        values.set(26, 2696);
        values.set(35, i32::from(self.mode));
        values.set(39, i32::from(self.requested_velocity_mm_s));
        values.set(40, i32::from(self.requested_radius_mm));
        values.set(41, i32::from(self.requested_right_mm_s));
        values.set(42, i32::from(self.requested_left_mm_s));
        let (left, right) = world.read_encoders();
        values.set(43, i32::from(left));
        values.set(44, i32::from(right));
        values.set(54, (world.left.rotation_mm_s.abs() * 0.4) as i32);
        values.set(55, (world.right.rotation_mm_s.abs() * 0.4) as i32);
        let forward = world.left.rotation_mm_s > 5.0 && world.right.rotation_mm_s > 5.0;
        values.set(58, i32::from(forward));
        values
    }

    /// After each physics step: reflexes, odometry packets, battery, stream frames, texts.
    pub fn tick(&mut self, world: &mut World, dt_s: f64, now_ns: u64, out: &mut Outbox) {
        let dl = world.left.travel_mm - self.last_travel_mm.0;
        let dr = world.right.travel_mm - self.last_travel_mm.1;
        self.last_travel_mm = (world.left.travel_mm, world.right.travel_mm);
        self.distance_since_read_mm += 0.5 * (dl + dr);
        self.angle_since_read_deg += ((dr - dl) / WHEEL_BASE_MM).to_degrees();
        let speed = world.left.rotation_mm_s.abs() + world.right.rotation_mm_s.abs();
        self.battery_charge_mah =
            (self.battery_charge_mah - (180.0 + 0.6 * speed) * dt_s / 3600.0).max(0.0);

        // Safe mode: a wheel drop stops the motors and falls back to Passive.
        let dropped = world.bumps_wheel_drops & 0b1100 != 0;
        if self.mode == oi_mode::SAFE && dropped {
            self.stop_motion(world);
            self.mode = oi_mode::PASSIVE;
        }

        if self.streaming() && now_ns >= self.next_frame_ns {
            let values = self.read_values(world);
            let mut frame = [0u8; 512];
            let len = oi::encode_stream_frame(&self.stream_ids, &values, &mut frame);
            // More than fits in 15 ms corrupts the stream, as on the robot.
            let len = len.min(oi::MAX_STREAM_BODY + 3);
            if len > 0 {
                out.send(now_ns, 0, frame[..len].to_vec());
            }
            self.next_frame_ns = now_ns.max(self.next_frame_ns) + STREAM_PERIOD_NS;
            if self.next_frame_ns + STREAM_PERIOD_NS < now_ns {
                self.next_frame_ns = now_ns + STREAM_PERIOD_NS;
            }
        }

        if self.bat_text_in_off && self.mode == oi_mode::OFF && now_ns >= self.next_bat_ns {
            out.send(now_ns, 0, self.bat_line(now_ns).into_bytes());
            self.next_bat_ns = now_ns + 1_000_000_000;
        }
    }

    /// A line of the firmware's battery telemetry.
    pub fn bat_line(&self, now_ns: u64) -> String {
        let seconds = now_ns / 1_000_000_000;
        format!(
            "bat:   min {}  sec {}  mV {}  mA {}  tenths-deg-C 270  mAH {}  state 5  \r\n",
            seconds / 60,
            seconds % 60,
            (15_800.0 + self.battery_charge_mah * 0.5) as i32,
            -180,
            self.battery_charge_mah as i32
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldParams;

    fn feed(robot: &mut Robot, world: &mut World, out: &mut Outbox, bytes: &[u8]) {
        for byte in bytes {
            robot.receive(*byte, world, 0, out);
        }
    }

    #[test]
    fn off_listens_only_for_start() {
        let (mut robot, mut world, mut out) = (
            Robot::new(),
            World::new(WorldParams::default()),
            Outbox::new(),
        );
        feed(
            &mut robot,
            &mut world,
            &mut out,
            &[131, 145, 0, 100, 0, 100],
        );
        assert_eq!(robot.mode, oi_mode::OFF);
        assert_eq!(world.left.commanded_mm_s, 0.0);
        feed(&mut robot, &mut world, &mut out, &[128]);
        assert_eq!(robot.mode, oi_mode::PASSIVE);
    }

    #[test]
    fn passive_ignores_drive_and_safe_obeys_it_right_wheel_first() {
        let (mut robot, mut world, mut out) = (
            Robot::new(),
            World::new(WorldParams::default()),
            Outbox::new(),
        );
        feed(
            &mut robot,
            &mut world,
            &mut out,
            &[128, 145, 0, 200, 0, 100],
        );
        assert_eq!(world.right.commanded_mm_s, 0.0);
        feed(
            &mut robot,
            &mut world,
            &mut out,
            &[131, 145, 0, 200, 0, 100],
        );
        assert_eq!(robot.mode, oi_mode::SAFE);
        assert_eq!(world.right.commanded_mm_s, 199.5); // quantised 200 → 7 × 28.5
        assert_eq!(world.left.commanded_mm_s, 114.0);
    }

    #[test]
    fn waits_for_every_argument_byte() {
        let (mut robot, mut world, mut out) = (
            Robot::new(),
            World::new(WorldParams::default()),
            Outbox::new(),
        );
        feed(
            &mut robot,
            &mut world,
            &mut out,
            &[128, 131, 145, 0, 200, 0],
        );
        assert_eq!(world.right.commanded_mm_s, 0.0);
        // The next byte completes the command, whatever it is.
        feed(&mut robot, &mut world, &mut out, &[128]);
        assert!(world.left.commanded_mm_s > 100.0);
        assert_eq!(robot.mode, oi_mode::SAFE);
    }

    #[test]
    fn wheel_drop_in_safe_stops_and_falls_back_to_passive() {
        let (mut robot, mut world, mut out) = (
            Robot::new(),
            World::new(WorldParams::default()),
            Outbox::new(),
        );
        feed(
            &mut robot,
            &mut world,
            &mut out,
            &[128, 131, 145, 0, 200, 0, 200],
        );
        world.bumps_wheel_drops = 0b0100;
        robot.tick(&mut world, 0.015, 15_000_000, &mut out);
        assert_eq!(robot.mode, oi_mode::PASSIVE);
        assert_eq!(world.left.commanded_mm_s, 0.0);
    }

    #[test]
    fn sensors_reply_is_data_only_and_stream_frames_every_15_ms() {
        let (mut robot, mut world, mut out) = (
            Robot::new(),
            World::new(WorldParams::default()),
            Outbox::new(),
        );
        feed(&mut robot, &mut world, &mut out, &[128, 142, 35]);
        assert_eq!(out.pop_due(u64::MAX), Some(vec![oi_mode::PASSIVE]));
        feed(&mut robot, &mut world, &mut out, &[148, 2, 43, 44]);
        let mut frames = 0;
        for step in 1..=10u64 {
            robot.tick(&mut world, 0.015, step * 15_000_000, &mut out);
            while let Some(bytes) = out.pop_due(u64::MAX) {
                assert_eq!(bytes[0], 19);
                assert_eq!(bytes.iter().fold(0u8, |a, b| a.wrapping_add(*b)), 0);
                frames += 1;
            }
        }
        assert_eq!(frames, 10);
        feed(&mut robot, &mut world, &mut out, &[173]);
        assert_eq!(robot.mode, oi_mode::OFF);
        assert!(!robot.streaming());
    }
}
