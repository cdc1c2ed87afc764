//! `reckon-serial-driver`: the Create 2 serial driver service.
//!
//! A reader thread owns the port: it opens it (115200 8N1, input flushed), sends Start →
//! Safe (or Full) and the Stream request, decodes frames and publishes `create2/sensors` per
//! good frame, and reopens the port with backoff when it is lost. The main thread waits on a
//! WaitSet for wheel commands, the dead-man deadline and the heartbeat tick, and writes Drive
//! Direct. On SIGTERM the wheels are stopped and the robot returned to Passive.

use anyhow::Context;
use clap::Parser;
use iceoryx2::prelude::*;
use reckon_config::serial::{DriveMode, InputFormat, SerialConfig};
use reckon_ipc_types::{
    Compass, Create2Sensors, WheelSpeedCommand, heartbeat_state, link_state, registry,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode, TopicPublisher, TopicSubscriber};
use reckon_serial_driver::ascii::{LineReader, Odometer};
use reckon_serial_driver::core::{DriveArbiter, DriveReason, LinkChange, LinkMonitor};
use reckon_serial_driver::oi::{self, DRIVER_STREAM_IDS, StreamDecoder};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, Ordering};
use std::sync::{Arc, Barrier, Mutex};
use std::time::Duration;

/// Serial driver of the iRobot Create 2 (Open Interface over 115200 8N1).
///
/// Example: reckon-serial-driver --port /dev/ttyUSB0 --mode safe
#[derive(Debug, Parser)]
#[command(name = "reckon-serial-driver", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Configuration file ([serial] table); flags given here override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serial port (default /dev/ttyUSB0, or the config's).
    #[arg(long)]
    port: Option<PathBuf>,
    /// OI mode to drive in.
    #[arg(long, value_enum)]
    mode: Option<DriveMode>,
    /// What the port speaks: the Create's Open Interface, or the seed paper's Arduino lines.
    #[arg(long, value_enum)]
    input: Option<InputFormat>,
    /// Stop the wheels after this long without a valid command [ms].
    #[arg(long)]
    dead_man_ms: Option<u64>,
}

/// Most frames one read can complete (1024 bytes of the shortest lines).
const READY_CAPACITY: usize = 256;

/// A compass sample from the ASCII input's heading (clockwise from north, degrees).
fn compass_from_heading(heading_deg: f64) -> Compass {
    let yaw = std::f64::consts::FRAC_PI_2 - heading_deg.to_radians();
    Compass {
        yaw_rad: yaw.sin().atan2(yaw.cos()),
        heading_deg: heading_deg.rem_euclid(360.0) as f32,
        yaw_variance_rad2: (5.0f32).to_radians().powi(2),
        field_norm_ratio: 1.0,
        valid: 1,
        flags: reckon_ipc_types::compass_flags::UNCALIBRATED,
        ..Compass::default()
    }
}

/// What the two threads share.
struct Shared {
    writer: Mutex<Option<TTYPort>>,
    link: AtomicU8,
    wheel_dropped: AtomicBool,
    stop: AtomicBool,
    /// The safe-stop latch as the command thread holds it, and the commands it ignored.
    latched: AtomicBool,
    ignored_latched: AtomicU32,
    /// Both threads meet here twice: once every port is open, and once the process may use
    /// the serial port (at once, or when promoted from a warm standby).
    start: Barrier,
}

impl Shared {
    /// Writes to the robot if the port is open; a failed write is the reader's to notice.
    fn write(&self, bytes: &[u8]) -> bool {
        let Ok(mut guard) = self.writer.lock() else {
            return false;
        };
        match guard.as_mut() {
            Some(port) => port.write_all(bytes).and_then(|_| port.flush()).is_ok(),
            None => false,
        }
    }
}

fn main() {
    reckon_kit::service::main(run);
}

fn load_config(args: &Args) -> anyhow::Result<SerialConfig> {
    // The [serial] table of the daemon's file (`--config {config}`), then the flags.
    let mut config = reckon_config::serial::load(args.config.as_deref())?;
    if let Some(port) = &args.port {
        config.port = port.clone();
    }
    if let Some(mode) = args.mode {
        config.mode = mode;
    }
    if let Some(input) = args.input {
        config.input = input;
    }
    if let Some(ms) = args.dead_man_ms {
        config.dead_man_ms = ms;
    }
    if let Err((key, message)) = reckon_config::serial::check_values(&config) {
        anyhow::bail!("{key} (after the command-line flags): {message}");
    }
    Ok(config)
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = load_config(&args)?;
    let prefix = args.common.prefix()?;
    tracing::info!(port = %config.port.display(), mode = ?config.mode, input = ?config.input, "serial driver starting");
    let shared = Arc::new(Shared {
        writer: Mutex::new(None),
        link: AtomicU8::new(link_state::CONNECTING),
        wheel_dropped: AtomicBool::new(false),
        stop: AtomicBool::new(false),
        latched: AtomicBool::new(false),
        ignored_latched: AtomicU32::new(0),
        start: Barrier::new(2),
    });

    let reader = {
        let shared = Arc::clone(&shared);
        let config = config.clone();
        let prefix = prefix.clone();
        std::thread::Builder::new()
            .name("serial-reader".into())
            .spawn(move || {
                if let Err(error) = reader_thread(&prefix, &config, &shared) {
                    tracing::error!("serial reader failed: {error:#}");
                    std::process::exit(1);
                }
            })?
    };

    let node = IpcNode::new(&prefix, "serial-driver")?;
    let commands = TopicSubscriber::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions::LATEST,
    )?;
    // The daemon's safe-stop latch (its latest state comes from the history on connect).
    let latch = TopicSubscriber::<reckon_ipc_types::SafeStop>::new(
        &node,
        registry::SAFE_STOP,
        SubscriberOptions::LATEST,
    )?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "serial-driver")?;
    let dead_man_ns = reckon_ipc_types::time::ms_to_ns(config.dead_man_ms);
    let mut arbiter = DriveArbiter::new(dead_man_ns);
    let mut last_sent: Option<(i16, i16)> = None;
    let mut last_reason = DriveReason::NoCommand;

    let waitset = node.waitset()?;
    let command_guard = waitset
        .attach_deadline(
            commands.listener(),
            Duration::from_millis(config.dead_man_ms),
        )
        .map_err(|e| anyhow::anyhow!("attach commands: {e:?}"))?;
    let tick = waitset
        .attach_interval(reckon_kit::heartbeat::HEARTBEAT_PERIOD)
        .map_err(|e| anyhow::anyhow!("attach tick: {e:?}"))?;
    let latch_guard = waitset
        .attach_notification(latch.listener())
        .map_err(|e| anyhow::anyhow!("attach latch: {e:?}"))?;
    // Every port of both threads is open; a standby waits here until promoted, then the
    // reader opens the serial port.
    shared.start.wait();
    reckon_kit::standby::hold(&mut heartbeat)?;
    shared.start.wait();
    let mut failure: Option<anyhow::Error> = None;

    loop {
        // Wake for a command, the heartbeat tick, or the moment the current command stops
        // being followed (its validity or the dead-man), whichever comes first.
        let timeout = arbiter
            .next_deadline_ns()
            .map(|deadline| deadline.saturating_sub(reckon_kit::monotonic_ns()))
            .filter(|ns| *ns > 0)
            .map_or(reckon_kit::heartbeat::HEARTBEAT_PERIOD, |ns| {
                Duration::from_nanos(ns + 1_000_000).min(reckon_kit::heartbeat::HEARTBEAT_PERIOD)
            });
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                let now = reckon_kit::monotonic_ns();
                // The latch first: a command that arrives with it is already ignored.
                if id.has_event_from(&latch_guard) || id.has_event_from(&tick) {
                    let drained = latch.drain(|sample| {
                        let latched = sample.latched == 1;
                        let was_latched = arbiter.latched();
                        arbiter.on_latch(latched, sample.cleared_at_ns);
                        if latched && !was_latched {
                            tracing::warn!(
                                "safe stop latched by the daemon ({} failed): wheels stopped, commands ignored",
                                sample.cause.as_str()
                            );
                        } else if was_latched && !arbiter.latched() {
                            tracing::info!("safe stop cleared by the daemon");
                        }
                    });
                    if let Err(error) = drained {
                        failure = Some(error);
                        return CallbackProgression::Stop;
                    }
                }
                if id.has_event_from(&command_guard) {
                    if let Err(error) = commands.drain(|command| arbiter.on_command(command, now)) {
                        failure = Some(error);
                        return CallbackProgression::Stop;
                    }
                    // A new command is always sent, so the robot hears from us at the command
                    // rate.
                    last_sent = None;
                }
                if id.has_event_from(&tick) {
                    let state = match shared.link.load(Ordering::Relaxed) {
                        link_state::UP => heartbeat_state::RUNNING,
                        _ => heartbeat_state::DEGRADED,
                    };
                    heartbeat.beat_or_warn(state);
                }
                CallbackProgression::Continue
            },
            timeout,
        );
        if let Some(error) = failure.take() {
            return Err(error);
        }
        let now = reckon_kit::monotonic_ns();
        arbiter.on_wheel_drop(shared.wheel_dropped.load(Ordering::Relaxed));
        if arbiter.wheel_speeds(now).2 == DriveReason::DeadMan && !arbiter.latched() {
            arbiter.on_orphaned(now, commands.publisher_count(), latch.publisher_count() > 0);
            if arbiter.own_latch() {
                tracing::warn!(
                    "no wheel command for {} ms and no controller left: safe stop latched until the daemon starts one",
                    config.dead_man_ms
                );
            }
        }
        let (left, right, reason) = arbiter.wheel_speeds(now);
        shared.latched.store(arbiter.latched(), Ordering::Relaxed);
        shared
            .ignored_latched
            .store(arbiter.ignored_while_latched(), Ordering::Relaxed);
        if reason != last_reason {
            match reason {
                DriveReason::DeadMan => tracing::warn!(
                    "no wheel command for {} ms: stopping the wheels",
                    config.dead_man_ms
                ),
                DriveReason::Expired => {
                    tracing::info!("wheel command expired: stopping the wheels")
                }
                DriveReason::WheelDrop => tracing::warn!("wheel drop: wheels stopped"),
                DriveReason::Latched => {}
                _ => {}
            }
            last_reason = reason;
        }
        if last_sent != Some((left, right))
            && shared.write(oi::drive_direct(left, right).as_slice())
        {
            last_sent = Some((left, right));
        }
        match reckon_kit::node::keep_running(result) {
            Ok(true) => {}
            Ok(false) => break,
            Err(error) => return Err(error),
        }
    }

    // Clean stop: wheels stopped, stream paused, robot back to Passive.
    let _ = heartbeat.beat(heartbeat_state::STOPPING);
    shared.stop.store(true, Ordering::Relaxed);
    let stopped = shared.write(oi::drive_direct(0, 0).as_slice())
        && shared.write(oi::pause_resume(false).as_slice())
        && shared.write(oi::start().as_slice());
    if stopped {
        tracing::info!("wheels stopped, robot back in Passive mode");
    } else {
        tracing::warn!("could not reach the robot to stop it (port not open)");
    }
    let _ = reader.join();
    Ok(())
}

fn open_port(path: &Path) -> anyhow::Result<TTYPort> {
    // A regular file or a directory would fail later with ENOTTY ("Not a typewriter").
    if let Ok(meta) = std::fs::metadata(path) {
        use std::os::unix::fs::FileTypeExt;
        if !meta.file_type().is_char_device() {
            anyhow::bail!(
                "{} is not a serial device (it is a {}); give the Create 2's port, e.g. /dev/ttyUSB0",
                path.display(),
                if meta.is_dir() {
                    "directory"
                } else {
                    "regular file or socket"
                }
            );
        }
    }
    let port = serialport::new(path.to_string_lossy(), reckon_ipc_types::constants::OI_BAUD)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(100))
        .open_native()
        .with_context(|| format!("opening {}", path.display()))?;
    // serialport flushes on open only on macOS: stale bytes would otherwise look like frames.
    port.clear(ClearBuffer::Input).context("flushing input")?;
    Ok(port)
}

fn reader_thread(
    prefix: &reckon_kit::Prefix,
    config: &SerialConfig,
    shared: &Shared,
) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "serial-driver-reader")?;
    let mut sensors = TopicPublisher::<Create2Sensors>::new(&node, registry::CREATE2_SENSORS)?;
    let mut compass = match config.input {
        InputFormat::Ascii => Some(TopicPublisher::<Compass>::new(
            &node,
            registry::COMPASS_HEADING,
        )?),
        InputFormat::Oi => None,
    };
    shared.start.wait();
    shared.start.wait();
    let mut sample = Create2Sensors::default();
    let mut backoff_ms = config.reconnect_initial_ms;
    let mut buffer = [0u8; 1024];
    let mut decoder = StreamDecoder::expecting(DRIVER_STREAM_IDS);
    let mut lines = LineReader::new();
    let mut odometer = Odometer::new(config.ascii_counter_modulus);
    let full = config.mode == DriveMode::Full;
    let mut last_open_error = String::new();

    while !shared.stop.load(Ordering::Relaxed) {
        let mut port = match open_port(&config.port) {
            Ok(port) => port,
            Err(error) => {
                let text = format!("{error:#}");
                if text != last_open_error {
                    tracing::error!("{text}; retrying every ≤{} ms", config.reconnect_max_ms);
                    last_open_error = text;
                }
                shared.link.store(link_state::LOST, Ordering::Relaxed);
                sample.link_state = link_state::LOST;
                sensors.publish(sample, reckon_kit::monotonic_ns())?;
                std::thread::sleep(Duration::from_millis(backoff_ms));
                backoff_ms = (backoff_ms * 2).min(config.reconnect_max_ms);
                continue;
            }
        };
        last_open_error.clear();
        backoff_ms = config.reconnect_initial_ms;
        if config.input == InputFormat::Oi
            && let Err(error) = port.write_all(oi::startup(full).as_slice())
        {
            tracing::error!("writing the start-up commands: {error}");
            continue;
        }
        match port.try_clone_native() {
            Ok(clone) => {
                if let Ok(mut writer) = shared.writer.lock() {
                    *writer = Some(clone);
                }
            }
            Err(error) => tracing::error!("cannot clone the port for writing: {error}"),
        }
        tracing::info!(port = %config.port.display(), "port open, streaming requested");
        decoder.clear();
        lines.restart();
        shared.link.store(link_state::CONNECTING, Ordering::Relaxed);
        let mut link = LinkMonitor::opened(
            reckon_ipc_types::time::ms_to_ns(config.link_timeout_ms),
            reckon_kit::monotonic_ns(),
        );

        loop {
            if shared.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            match port.read(&mut buffer) {
                Ok(0) => {}
                Ok(count) => {
                    let acquired_ns = reckon_kit::monotonic_ns();
                    // Frames completed by this read, published in order after decoding.
                    let mut ready = [Create2Sensors::default(); READY_CAPACITY];
                    let mut ready_count = 0usize;
                    match config.input {
                        InputFormat::Oi => decoder.push(&buffer[..count], |values| {
                            oi::fill_sensors(values, &mut sample);
                            sample.link_state = link_state::UP;
                            let dropped = sample.wheel_dropped();
                            if dropped && !shared.wheel_dropped.swap(true, Ordering::Relaxed) {
                                // Stop at once, without waiting for the command thread.
                                shared.write(oi::drive_direct(0, 0).as_slice());
                            } else if !dropped {
                                shared.wheel_dropped.store(false, Ordering::Relaxed);
                            }
                            if ready_count < READY_CAPACITY {
                                ready[ready_count] = sample;
                                ready_count += 1;
                            }
                        }),
                        InputFormat::Ascii => lines.push(&buffer[..count], |line| {
                            (sample.left_encoder_counts, sample.right_encoder_counts) =
                                odometer.on_counts(line.left_counts, line.right_counts);
                            sample.link_state = link_state::UP;
                            if ready_count < READY_CAPACITY {
                                ready[ready_count] = sample;
                                ready_count += 1;
                            }
                            if let (Some(publisher), Some(heading)) =
                                (compass.as_mut(), line.heading_deg)
                            {
                                let _ =
                                    publisher.publish(compass_from_heading(heading), acquired_ns);
                            }
                        }),
                    }
                    let (good, bad) = match config.input {
                        InputFormat::Oi => {
                            (decoder.stats().good_frames, decoder.stats().bad_frames)
                        }
                        InputFormat::Ascii => (lines.good_lines, lines.bad_lines),
                    };
                    for frame in &mut ready[..ready_count] {
                        frame.good_frames = good;
                        frame.bad_frames = bad;
                        frame.safe_stop_latched = u8::from(shared.latched.load(Ordering::Relaxed));
                        frame.commands_ignored_latched =
                            shared.ignored_latched.load(Ordering::Relaxed);
                        sensors.publish(*frame, acquired_ns)?;
                    }
                    if ready_count > 0 && link.on_frames(acquired_ns) == Some(LinkChange::Up) {
                        shared.link.store(link_state::UP, Ordering::Relaxed);
                        tracing::info!("link up: frames arriving");
                    }
                }
                Err(error) if error.kind() == std::io::ErrorKind::TimedOut => {}
                Err(error) if error.kind() == std::io::ErrorKind::Interrupted => {}
                Err(error) => {
                    tracing::error!("serial port lost: {error}; reopening");
                    shared.link.store(link_state::LOST, Ordering::Relaxed);
                    if let Ok(mut writer) = shared.writer.lock() {
                        *writer = None;
                    }
                    sample.link_state = link_state::LOST;
                    sensors.publish(sample, reckon_kit::monotonic_ns())?;
                    break;
                }
            }
            let now = reckon_kit::monotonic_ns();
            if link.check(now) == Some(LinkChange::Silent) {
                tracing::warn!("no good frame for {} ms", config.link_timeout_ms);
                shared.link.store(link_state::SILENT, Ordering::Relaxed);
                sample.link_state = link_state::SILENT;
                sensors.publish(sample, now)?;
                // The robot may have been reset or switched off: ask again.
                if config.input == InputFormat::Oi {
                    shared.write(oi::startup(full).as_slice());
                }
            }
        }
    }
    Ok(())
}
