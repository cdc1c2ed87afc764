//! `reckon-sim`: a simulated iRobot Create 2 on a pseudo-terminal.
//!
//! It serves the Open Interface (the same bytes a real robot sends and takes) on a pty whose
//! stable path it prints, runs the differential-drive physics with seeded noise models, can
//! inject link and encoder faults, and publishes ground truth on `sim/truth`. It also serves a
//! simulated HMC5883L compass on an I2C bus over a Unix socket, measuring the true yaw.

mod i2c;
mod pty;

use anyhow::Context;
use clap::Parser;
use reckon_ipc_types::{
    DaemonEvent, FixedText, SimFault, SimTruth, event_kind, heartbeat_state, log_level, registry,
    sim_fault_kind,
};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode, TopicPublisher, TopicSubscriber};
use reckon_sim::compass::{DeviceKind, MagneticParams, Magnetometer, RobotState};
use reckon_sim::rng::Rng;
use reckon_sim::robot::{Outbox, Robot};
use reckon_sim::world::{World, WorldParams};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Simulated iRobot Create 2 on a pseudo-terminal (speaks the real Open Interface).
///
/// Example: reckon-sim --link /tmp/create2 --left-diameter-scale 1.004 --glitch-rate 0.01
#[derive(Debug, Parser)]
#[command(name = "reckon-sim", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Stable path of the serial port (a symlink to the pty); default: `create2` in the stack's private run dir.
    #[arg(long)]
    link: Option<PathBuf>,
    /// Seed of every random choice: the same seed gives the same run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Do not quantise wheel speeds to ~28.5 mm/s steps.
    #[arg(long)]
    no_quantise: bool,
    /// Motor response time constant [s].
    #[arg(long, default_value_t = 0.05)]
    motor_lag_s: f64,
    /// Effective left wheel diameter / nominal (e.g. 1.004 drifts right).
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.2))]
    left_diameter_scale: f64,
    /// Effective right wheel diameter / nominal.
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.2))]
    right_diameter_scale: f64,
    /// Effective wheelbase / nominal: 1.03 turns 3 % less than the encoders say (a measured
    /// 360° spin is 350° in truth), as real Create 2s do.
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.25))]
    wheelbase_scale: f64,
    /// Carpet-like drift: the floor pushes the robot this fraction of the distance driven
    /// along --carpet-grain-deg, unseen by the encoders (0.001 = 1 mm per metre).
    #[arg(long, default_value_t = 0.0, value_parser = f64_in(0.0, 0.05))]
    carpet_drift: f64,
    /// Direction of the carpet's push in the world frame [deg] (ENU, 0 = the start heading).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = f64_in(-360.0, 360.0))]
    carpet_grain_deg: f64,
    /// Relative noise of wheel speed over the ground, per 15 ms step.
    #[arg(long, default_value_t = 0.0)]
    speed_noise: f64,
    /// Mean fraction of wheel rotation lost to slip.
    #[arg(long, default_value_t = 0.0)]
    slip: f64,
    /// Probability per reading and wheel of an encoder glitch (Table III-like jumps).
    #[arg(long, default_value_t = 0.0)]
    glitch_rate: f64,
    /// Fraction of glitches that persist.
    #[arg(long, default_value_t = 0.3)]
    persistent_glitch_fraction: f64,
    /// Initial left encoder register.
    #[arg(long, default_value_t = 0)]
    left_encoder_start: u16,
    /// Initial right encoder register.
    #[arg(long, default_value_t = 0)]
    right_encoder_start: u16,
    /// Probability per byte sent of a corrupted byte.
    #[arg(long, default_value_t = 0.0)]
    corrupt_rate: f64,
    /// Probability per byte sent of a dropped byte.
    #[arg(long, default_value_t = 0.0)]
    drop_rate: f64,
    /// Probability per byte sent of an extra inserted byte.
    #[arg(long, default_value_t = 0.0)]
    insert_rate: f64,
    /// Print the firmware's `bat:` telemetry lines while in Off mode.
    #[arg(long)]
    bat_text: bool,
    /// Unplug the port this many seconds after start (with --unplug-for-s).
    #[arg(long)]
    unplug_at_s: Option<f64>,
    /// How long an unplug lasts [s].
    #[arg(long, default_value_t = 2.0)]
    unplug_for_s: f64,
    /// Drive the paper's Table I run N (1–7) by itself: speed and time from Table I.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=7))]
    table1_test: Option<u8>,
    /// Unix socket of the simulated I2C bus; default: `i2c-1` in the stack's private run dir.
    #[arg(long)]
    i2c_socket: Option<PathBuf>,
    /// What answers on the I2C bus.
    #[arg(long, value_enum, default_value_t = DeviceKind::Hmc5883l)]
    compass_device: DeviceKind,
    /// Total earth field [gauss].
    #[arg(long, default_value_t = 0.5)]
    field_gauss: f64,
    /// Inclination (dip) of the earth field [deg].
    #[arg(long, default_value_t = 60.0)]
    inclination_deg: f64,
    /// Magnetic declination, east positive [deg].
    #[arg(long, default_value_t = 4.0)]
    declination_deg: f64,
    /// Hard-iron offset of the compass mount, x,y,z [gauss].
    #[arg(long, value_parser = parse_three, default_value = "0.12,-0.08,0.05")]
    hard_iron_gauss: [f64; 3],
    /// Soft iron of the mount on the horizontal axes, symmetric: xx,xy,yy.
    #[arg(long, value_parser = parse_three, default_value = "1.08,0.06,0.93")]
    soft_iron: [f64; 3],
    /// Noise per axis of one unaveraged compass sample [gauss].
    #[arg(long, default_value_t = 0.003)]
    compass_noise_gauss: f64,
    /// Field disturbance per ampere of motor current [gauss/A].
    #[arg(long, default_value_t = 0.02)]
    motor_disturbance_gauss_per_a: f64,
}

use reckon_ipc_types::constants::TABLE_1_RUNS as TABLE_1;

/// Link faults active now, from flags or from `sim/faults`.
#[derive(Debug, Default)]
struct LinkFaults {
    corrupt_rate: f64,
    drop_rate: f64,
    insert_rate: f64,
    bat_text_until_ns: u64,
    unplug_start_ns: u64,
    unplugged_until_ns: u64,
    corrupt_until_ns: u64,
    drop_until_ns: u64,
    insert_until_ns: u64,
    transient_rates: (f64, f64, f64),
}

impl LinkFaults {
    fn rates(&self, now_ns: u64) -> (f64, f64, f64) {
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
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    let prefix = args.common.prefix()?;
    let link = args
        .link
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::runtime_dir(&prefix).join("create2"));
    let stop = reckon_kit::signals::StopFlag::install()?;
    let node = IpcNode::new(&prefix, "simulator")?;
    let mut truth_publisher = TopicPublisher::<SimTruth>::new(&node, registry::SIM_TRUTH)?;
    let faults =
        TopicSubscriber::<SimFault>::new(&node, registry::SIM_FAULTS, SubscriberOptions::LATEST)?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "simulator")?;
    // Each fault applied is an event (so it lands in the log, and `reckon fault` sees it done).
    let mut events = TopicPublisher::<DaemonEvent>::new(&node, registry::DAEMON_EVENTS)?;

    let params = WorldParams {
        seed: args.seed,
        quantise_speed: !args.no_quantise,
        motor_lag_s: args.motor_lag_s,
        left_diameter_scale: args.left_diameter_scale,
        right_diameter_scale: args.right_diameter_scale,
        wheelbase_scale: args.wheelbase_scale,
        carpet_drift: args.carpet_drift,
        carpet_grain_rad: args.carpet_grain_deg.to_radians(),
        speed_noise: args.speed_noise,
        slip: args.slip,
        glitch_rate: args.glitch_rate,
        persistent_glitch_fraction: args.persistent_glitch_fraction,
        left_encoder_start: args.left_encoder_start,
        right_encoder_start: args.right_encoder_start,
    };
    let mut world = World::new(params);
    let mut robot = Robot::new();
    robot.bat_text_in_off = args.bat_text;
    let mut outbox = Outbox::new();
    let mut link_faults = LinkFaults {
        corrupt_rate: args.corrupt_rate,
        drop_rate: args.drop_rate,
        insert_rate: args.insert_rate,
        ..LinkFaults::default()
    };
    let mut fault_rng = Rng::new(args.seed ^ 0x5EED_F417);

    let magnetic = MagneticParams {
        field_gauss: args.field_gauss,
        inclination_deg: args.inclination_deg,
        declination_deg: args.declination_deg,
        hard_iron_gauss: args.hard_iron_gauss,
        soft_iron: args.soft_iron,
        noise_gauss: args.compass_noise_gauss,
        motor_gauss_per_a: [
            args.motor_disturbance_gauss_per_a,
            -0.5 * args.motor_disturbance_gauss_per_a,
            0.5 * args.motor_disturbance_gauss_per_a,
        ],
        device: args.compass_device,
        seed: args.seed,
    };
    let magnetometer = Arc::new(Mutex::new(Magnetometer::new(
        magnetic,
        reckon_kit::monotonic_ns(),
    )));
    let i2c_path = args
        .i2c_socket
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::runtime_dir(&prefix).join("i2c-1"));
    let _i2c = i2c::I2cServer::start(&i2c_path, Arc::clone(&magnetometer))?;

    let mut pty = Some(pty::Pty::open(&link)?);
    let start_ns = reckon_kit::monotonic_ns();
    if let Some(at) = args.unplug_at_s {
        link_faults.schedule_unplug(start_ns + (at * 1e9) as u64, args.unplug_for_s);
    }
    {
        let pty = pty.as_ref().context("pty")?;
        println!(
            "reckon-sim: Create 2 Open Interface on {} -> {}",
            link.display(),
            pty.slave_path.display()
        );
        println!(
            "reckon-sim: HMC5883L ({:?}) on the I2C bus at {}",
            args.compass_device,
            i2c_path.display()
        );
        std::io::stdout().flush()?;
    }
    tracing::info!(link = %link.display(), "simulator running");

    let period_ns = reckon_ipc_types::constants::STREAM_PERIOD_NS;
    let mut next_tick_ns = start_ns + period_ns;
    let mut next_heartbeat_ns = start_ns;
    let mut connected = false;
    let mut input = [0u8; 512];
    let scenario = args.table1_test.map(|n| TABLE_1[usize::from(n - 1)]);
    if let Some((speed, seconds)) = scenario {
        tracing::info!(
            speed_mm_s = speed,
            seconds,
            "driving Table I run {}",
            args.table1_test.unwrap_or(0)
        );
        world.command(speed, speed);
    }
    let mut scenario_done = false;

    while !stop.is_set() {
        let now = reckon_kit::monotonic_ns();

        // Physics and the robot's 15 ms cycle, in fixed steps (catching up if late).
        while next_tick_ns <= now {
            world.step(period_ns as f64 * 1e-9);
            robot.tick(
                &mut world,
                period_ns as f64 * 1e-9,
                next_tick_ns,
                &mut outbox,
            );
            if let Some((_, seconds)) = scenario
                && !scenario_done
                && world.time_ns as f64 * 1e-9 >= seconds
            {
                world.command(0.0, 0.0);
                scenario_done = true;
                tracing::info!(
                    x_m = world.x_m,
                    y_m = world.y_m,
                    distance_m = world.odometer_mm / 1000.0,
                    "Table I run finished"
                );
            }
            let truth = SimTruth {
                x_m: world.x_m,
                y_m: world.y_m,
                yaw_rad: world.yaw_wrapped(),
                left_speed_mm_s: world.left.ground_mm_s,
                right_speed_mm_s: world.right.ground_mm_s,
                left_travel_mm: world.left.travel_mm,
                right_travel_mm: world.right.travel_mm,
                odometer_mm: world.odometer_mm,
                left_encoder_counts: world.left.register(),
                right_encoder_counts: world.right.register(),
                oi_mode: robot.mode,
                bumps_wheel_drops: world.bumps_wheel_drops,
                client_connected: u8::from(connected),
                ..SimTruth::default()
            };
            truth_publisher.publish(truth, next_tick_ns)?;
            if let Ok(mut magnetometer) = magnetometer.lock() {
                magnetometer.set_robot(robot_state(&world, next_tick_ns));
            }
            next_tick_ns += period_ns;
            apply_fault_commands(
                &faults,
                &mut events,
                &mut link_faults,
                &mut world,
                &magnetometer,
                next_tick_ns,
            )?;
        }

        // Unplug: the port vanishes, then a new one appears at the same path.
        if link_faults.unplugged(now) {
            if pty.is_some() {
                tracing::warn!("fault: unplugging the serial port");
                pty = None;
                robot.client_gone();
                outbox.clear();
                connected = false;
            }
        } else if pty.is_none() {
            tracing::warn!("fault: plugging the serial port back in");
            pty = Some(pty::Pty::open(&link)?);
        }

        // Output that is due.
        if let Some(pty) = pty.as_ref().filter(|_| connected) {
            while let Some(bytes) = outbox.pop_due(now) {
                let damaged = damage(&bytes, link_faults.rates(now), &mut fault_rng);
                pty.write(&damaged);
            }
            if now < link_faults.bat_text_until_ns
                && now / 1_000_000_000 != (now - period_ns) / 1_000_000_000
            {
                pty.write(robot.bat_line(now).as_bytes());
            }
        } else {
            while outbox.pop_due(now).is_some() {}
        }

        if now >= next_heartbeat_ns {
            heartbeat.beat(heartbeat_state::RUNNING)?;
            next_heartbeat_ns = now + 100_000_000;
        }

        // Sleep until the next tick or output, waking early on client bytes.
        let now = reckon_kit::monotonic_ns();
        let mut wake_ns = next_tick_ns.min(next_heartbeat_ns);
        if let Some(due) = outbox.next_due() {
            wake_ns = wake_ns.min(due);
        }
        let timeout_ms = ((wake_ns.saturating_sub(now)).div_ceil(1_000_000)).min(1000) as u16;
        match pty.as_ref().map(|p| p.wait(timeout_ms)) {
            Some(pty::Readiness::Readable) => {
                if !connected {
                    tracing::info!("client connected");
                }
                connected = true;
                let pty = pty.as_ref().context("pty")?;
                let count = pty.read(&mut input);
                let now = reckon_kit::monotonic_ns();
                for byte in &input[..count] {
                    robot.receive(*byte, &mut world, now, &mut outbox);
                }
            }
            Some(pty::Readiness::Idle) => connected = true,
            Some(pty::Readiness::NoClient) | None => {
                if connected {
                    tracing::info!("client disconnected");
                    robot.client_gone();
                    outbox.clear();
                }
                connected = false;
                std::thread::sleep(Duration::from_millis(u64::from(timeout_ms)));
            }
        }
    }
    tracing::info!("simulator stopping");
    Ok(())
}

impl LinkFaults {
    fn schedule_unplug(&mut self, start_ns: u64, seconds: f64) {
        self.unplug_start_ns = start_ns;
        self.unplugged_until_ns = start_ns + (seconds.max(0.0) * 1e9) as u64;
    }

    fn unplugged(&self, now_ns: u64) -> bool {
        (self.unplug_start_ns..self.unplugged_until_ns).contains(&now_ns)
    }
}

/// What the magnetometer needs of the world at `stamp_ns`.
fn robot_state(world: &World, stamp_ns: u64) -> RobotState {
    let wheel_base_mm = reckon_ipc_types::constants::WHEEL_BASE_MM;
    // About 30 mA idle and 1 mA per mm/s per wheel motor.
    let current = |speed_mm_s: f64| 0.03 + 0.001 * speed_mm_s.abs();
    RobotState {
        yaw_rad: world.yaw_wrapped(),
        yaw_rate_rad_s: (world.right.ground_mm_s - world.left.ground_mm_s) / wheel_base_mm,
        motor_current_a: current(world.left.rotation_mm_s) + current(world.right.rotation_mm_s),
        stamp_ns,
    }
}

/// Three comma-separated numbers, e.g. `0.12,-0.08,0.05`.
fn parse_three(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}")))
        .collect::<Result<_, _>>()?;
    <[f64; 3]>::try_from(values.as_slice())
        .map_err(|_| format!("{} values; give three, comma-separated", values.len()))
}

fn apply_fault_commands(
    faults: &TopicSubscriber<SimFault>,
    events: &mut TopicPublisher<DaemonEvent>,
    link: &mut LinkFaults,
    world: &mut World,
    magnetometer: &Mutex<Magnetometer>,
    now_ns: u64,
) -> anyhow::Result<()> {
    faults.drain(|fault| {
        let until = now_ns.saturating_add(reckon_ipc_types::time::ms_to_ns(u64::from(
            fault.duration_ms,
        )));
        let rate = if fault.rate > 0.0 { fault.rate } else { 0.01 };
        tracing::warn!(
            kind = sim_fault_kind::name(fault.kind),
            rate,
            duration_ms = fault.duration_ms,
            "fault injected"
        );
        let message = format!(
            "fault: {} for {} ms (rate {})",
            sim_fault_kind::name(fault.kind),
            fault.duration_ms,
            fault.rate
        );
        let event = DaemonEvent {
            kind: event_kind::FAULT_INJECTED,
            level: log_level::WARNING,
            value: u64::from(fault.duration_ms),
            pid: std::process::id(),
            service: FixedText::new("simulator"),
            message: FixedText::new(&message),
            ..DaemonEvent::default()
        };
        if let Err(error) = events.publish(event, now_ns) {
            tracing::warn!("cannot publish the fault event: {error:#}");
        }
        match fault.kind {
            sim_fault_kind::SERIAL_CORRUPT => {
                link.corrupt_until_ns = until;
                link.transient_rates.0 = rate;
            }
            sim_fault_kind::SERIAL_DROP => {
                link.drop_until_ns = until;
                link.transient_rates.1 = rate;
            }
            sim_fault_kind::SERIAL_INSERT => {
                link.insert_until_ns = until;
                link.transient_rates.2 = rate;
            }
            sim_fault_kind::SERIAL_BAT_TEXT => link.bat_text_until_ns = until,
            sim_fault_kind::SERIAL_UNPLUG => {
                link.schedule_unplug(now_ns, f64::from(fault.duration_ms) / 1000.0)
            }
            sim_fault_kind::ENCODER_GLITCH => {
                let persistent = fault.rate >= 1.0;
                world.inject_glitch(350, persistent);
            }
            sim_fault_kind::COMPASS_EMI => {
                if let Ok(mut magnetometer) = magnetometer.lock() {
                    magnetometer.emi_burst(until);
                }
            }
            sim_fault_kind::COMPASS_BUS_ERROR => {
                if let Ok(mut magnetometer) = magnetometer.lock() {
                    magnetometer.bus_errors(rate.clamp(0.0, 1.0), until);
                }
            }
            _ => tracing::warn!("unknown fault kind {} ignored", fault.kind),
        }
    })?;
    Ok(())
}

/// Applies corruption, drops and insertions to outgoing bytes.
fn damage(bytes: &[u8], (corrupt, drop, insert): (f64, f64, f64), rng: &mut Rng) -> Vec<u8> {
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
