//! The simulator's loop (I/O): the physics and the robot's 15 ms cycle in fixed steps, the
//! Open Interface on a pty (with the link's faults), the compass on the I2C socket, ground
//! truth on `sim/truth`, faults from `sim/faults`.

use crate::cli::SimArgs;
use crate::compass::{MagneticParams, Magnetometer, RobotState};
use crate::link::{LinkFaults, damage};
use crate::rng::Rng;
use crate::robot::{Outbox, Robot};
use crate::world::{World, WorldParams};
use crate::{i2c, pty};
use anyhow::Context;
use reckon_ipc_types::constants::TABLE_1_RUNS as TABLE_1;
use reckon_ipc_types::{
    DaemonEvent, FixedText, SimFault, SimTruth, event_kind, heartbeat_state, log_level, registry,
    sim_fault_kind,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{HeartbeatPublisher, IpcNode, TopicPublisher, TopicSubscriber};
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Runs the simulated robot until SIGTERM/SIGINT.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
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
        if link.on_fault(fault.kind, rate, now_ns, until) {
            return;
        }
        match fault.kind {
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
