//! The reader thread (I/O): owns the serial port. It opens it, sends the start-up commands,
//! publishes `create2/sensors` per good frame (and `compass/heading` from ASCII lines), asks
//! again when the link goes silent, and reopens the port with backoff when it is lost.

use crate::core::{LinkChange, LinkMonitor};
use crate::frames::FrameReader;
use crate::oi;
use crate::port::{self, Shared};
use reckon_config::serial::{DriveMode, InputFormat, SerialConfig};
use reckon_ipc_types::{Compass, Create2Sensors, link_state, registry};
use reckon_kit::{IpcNode, Prefix, TopicPublisher};
use std::io::Write;
use std::time::Duration;

/// The longest wait for the robot's bytes before the link and the stop flag are checked [ms].
const READ_WAIT_MS: u16 = 100;

/// Runs until [`Shared::stop`]; an error is an IPC failure (the port's own are retried).
pub fn run(prefix: &Prefix, config: &SerialConfig, shared: &Shared) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "serial-driver-reader")?;
    let mut sensors = TopicPublisher::<Create2Sensors>::new(&node, registry::CREATE2_SENSORS)?;
    let mut compass = match config.input {
        InputFormat::Ascii => Some(TopicPublisher::<Compass>::new(
            &node,
            registry::COMPASS_HEADING,
        )?),
        InputFormat::Oi => None,
    };
    // Every port is open; then the process may use the serial port (see `Shared::start`).
    shared.start.wait();
    shared.start.wait();
    let mut frames = FrameReader::new(config.input, config.ascii_counter_modulus);
    let mut backoff_ms = config.reconnect_initial_ms;
    let mut buffer = [0u8; 1024];
    let startup = oi::startup(config.mode == DriveMode::Full);
    let speaks_oi = config.input == InputFormat::Oi;
    let mut last_open_error = String::new();

    while !shared.stopping() {
        let mut port = match port::open(&config.port) {
            Ok(port) => port,
            Err(error) => {
                let text = format!("{error:#}");
                if text != last_open_error {
                    tracing::error!("{text}; retrying every ≤{} ms", config.reconnect_max_ms);
                    last_open_error = text;
                }
                shared.set_link(link_state::LOST);
                sensors.publish(
                    frames.link_sample(link_state::LOST),
                    reckon_kit::monotonic_ns(),
                )?;
                std::thread::sleep(Duration::from_millis(backoff_ms));
                backoff_ms = (backoff_ms * 2).min(config.reconnect_max_ms);
                continue;
            }
        };
        last_open_error.clear();
        backoff_ms = config.reconnect_initial_ms;
        if speaks_oi && let Err(error) = port.write_all(startup.as_slice()) {
            tracing::error!("writing the start-up commands: {error}");
            continue;
        }
        match port.try_clone_native() {
            Ok(clone) => shared.set_writer(Some(clone)),
            Err(error) => tracing::error!("cannot clone the port for writing: {error}"),
        }
        tracing::info!(port = %config.port.display(), "port open, streaming requested");
        frames.restart();
        shared.set_link(link_state::CONNECTING);
        let mut link = LinkMonitor::opened(
            reckon_ipc_types::time::ms_to_ns(config.link_timeout_ms),
            reckon_kit::monotonic_ns(),
        );

        let wait = match port::PortWait::new(&port) {
            Ok(wait) => wait,
            Err(error) => {
                tracing::error!("cannot wait on the serial port: {error}; reopening");
                shared.set_writer(None);
                std::thread::sleep(Duration::from_millis(backoff_ms));
                continue;
            }
        };

        while !shared.stopping() {
            let lost = match wait.wait(READ_WAIT_MS) {
                Ok(port::PortEvent::Timeout) => None,
                Ok(port::PortEvent::Gone) => Some("the line hung up".to_string()),
                Ok(port::PortEvent::Input) => loop {
                    let count = match port::read_ready(&port, &mut buffer) {
                        Ok(0) => break Some("the line hung up".to_string()),
                        Ok(count) => count,
                        Err(error) if error.kind() == std::io::ErrorKind::Interrupted => {
                            break None;
                        }
                        Err(error) => break Some(error.to_string()),
                    };
                    let acquired_ns = reckon_kit::monotonic_ns();
                    let batch = frames.push(&buffer[..count], shared.latch_stamp());
                    if batch.drop_began {
                        // Stop at once, without waiting for the command thread.
                        shared.write(oi::drive_direct(0, 0).as_slice());
                    }
                    if let Some(publisher) = compass.as_mut() {
                        for sample in batch.compass {
                            let _ = publisher.publish(*sample, acquired_ns);
                        }
                    }
                    for frame in batch.frames {
                        sensors.publish(*frame, acquired_ns)?;
                    }
                    let got_frames = !batch.frames.is_empty();
                    shared.set_wheel_dropped(frames.wheel_dropped());
                    if got_frames && link.on_frames(acquired_ns) == Some(LinkChange::Up) {
                        shared.set_link(link_state::UP);
                        tracing::info!("link up: frames arriving");
                    }
                    // Edge-triggered: a full buffer may have left bytes behind, and no new
                    // event would come for them.
                    if count < buffer.len() || !port::more_ready(&port) {
                        break None;
                    }
                },
                Err(error) => Some(error.to_string()),
            };
            if let Some(error) = lost {
                tracing::error!("serial port lost: {error}; reopening");
                shared.set_link(link_state::LOST);
                shared.set_writer(None);
                sensors.publish(
                    frames.link_sample(link_state::LOST),
                    reckon_kit::monotonic_ns(),
                )?;
                break;
            }
            let now = reckon_kit::monotonic_ns();
            if link.check(now) == Some(LinkChange::Silent) {
                tracing::warn!("no good frame for {} ms", config.link_timeout_ms);
                shared.set_link(link_state::SILENT);
                sensors.publish(frames.link_sample(link_state::SILENT), now)?;
                // The robot may have been reset or switched off: ask again.
                if speaks_oi {
                    shared.write(startup.as_slice());
                }
            }
        }
    }
    Ok(())
}
