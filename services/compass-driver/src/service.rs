//! The driver's loop (I/O): connects with backoff, reads at the output rate on the
//! [`Acquisition`] schedule, publishes `compass/heading` (the last sample again, not valid and
//! flagged, when the bus fails), beats its heartbeat, and sleeps until the next due time.

use crate::acquisition::{Acquisition, Dropped, Due, RETRY_MAX_MS};
use crate::config::Settings;
use crate::heading::compass_sample;
use crate::hmc5883l::{DriverError, Hmc5883l};
use embedded_hal::i2c::I2c;
use reckon_ipc_types::{Compass, compass_flags, heartbeat_state, registry};
use reckon_kit::logging::Limiter;
use reckon_kit::{HeartbeatPublisher, IpcNode, Prefix, TopicPublisher};
use std::time::Duration;

/// Runs the datasheet's self test once on a bus from `open`: the three axes' counts.
pub fn self_test<I, E>(
    settings: &Settings,
    open: impl FnOnce() -> Result<I, String>,
) -> anyhow::Result<(i16, i16, i16)>
where
    I: I2c<Error = E>,
    E: embedded_hal::i2c::Error + std::fmt::Display,
{
    let bus = open().map_err(anyhow::Error::msg)?;
    let mut driver = Hmc5883l::new(bus);
    driver
        .self_test(&settings.device, |ms| {
            std::thread::sleep(Duration::from_millis(u64::from(ms)))
        })
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// Publishes headings until SIGTERM/SIGINT; `open` gives a new bus at each (re)connection.
pub fn run<I, E>(
    prefix: &Prefix,
    settings: &Settings,
    mut open: impl FnMut() -> Result<I, String>,
) -> anyhow::Result<()>
where
    I: I2c<Error = E>,
    E: embedded_hal::i2c::Error + std::fmt::Display,
{
    let stop = reckon_kit::signals::StopFlag::install()?;
    let node = IpcNode::new(prefix, "compass-driver")?;
    let mut publisher = TopicPublisher::<Compass>::new(&node, registry::COMPASS_HEADING)?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "compass-driver")?;
    if settings.heading.calibration.is_none() {
        tracing::warn!(
            "no [compass.calibration]: headings are published but marked not valid; run `reckon calibrate compass`"
        );
    }

    let mut acquisition = Acquisition::new(settings.device.rate.hz());
    let mut driver: Option<Hmc5883l<I>> = None;
    let mut overflow_count = 0u32;
    let mut last_error = Limiter::default();
    let mut last_sample = Compass::default();

    while !stop.is_set() {
        let now = reckon_kit::monotonic_ns();
        // The beat rides on the polls (75 Hz by default).
        let state = if acquisition.connected() {
            heartbeat_state::RUNNING
        } else {
            heartbeat_state::DEGRADED
        };
        heartbeat.beat_if_due(state, now);

        let dropped = match (acquisition.due(now), driver.as_mut()) {
            (Due::Connect, _) => {
                match connect(&mut open, settings) {
                    Ok(ready) => {
                        tracing::info!(
                            rate_hz = settings.device.rate.hz(),
                            gain_lsb_per_gauss = settings.device.gain.lsb_per_gauss(),
                            bus = %settings.file.bus,
                            "HMC5883L configured, continuous mode"
                        );
                        driver = Some(ready);
                        acquisition.on_connected(now);
                        last_error.reset();
                    }
                    Err(message) => {
                        log_error(
                            &mut last_error,
                            format!("{message}; retrying every {RETRY_MAX_MS} ms at most"),
                            now,
                        );
                        publish_bus_error(&mut publisher, &last_sample, overflow_count, now);
                        acquisition.on_connect_failed(now);
                    }
                }
                None
            }
            (Due::Poll, Some(device)) => match device.read_if_ready() {
                Ok(Some(reading)) => {
                    acquisition.on_data(now);
                    overflow_count = device.overflow_count;
                    let mut sample = compass_sample(&reading, &settings.heading);
                    sample.overflow_count = overflow_count;
                    if reading.overflow {
                        tracing::warn!(
                            overflow_count,
                            "HMC5883L overflow (−4096): field beyond ±{} Ga",
                            reading.gain.range_gauss()
                        );
                    }
                    publisher.publish(sample, now)?;
                    last_sample = sample;
                    None
                }
                Ok(None) => acquisition.on_not_ready(now),
                Err(error) => {
                    log_error(
                        &mut last_error,
                        format!("HMC5883L read failed: {error}"),
                        now,
                    );
                    publish_bus_error(&mut publisher, &last_sample, overflow_count, now);
                    acquisition.on_read_failed(now)
                }
            },
            _ => None,
        };
        if let Some(why) = dropped {
            driver = None;
            if let Dropped::Stuck { silent_ms } = why {
                log_error(
                    &mut last_error,
                    format!("HMC5883L: no new data for {silent_ms} ms; configuring it again"),
                    now,
                );
            }
        }

        let now = reckon_kit::monotonic_ns();
        let wake_ns = acquisition
            .wake_ns()
            .min(now.saturating_add(heartbeat.wait_ns(now)));
        if wake_ns > now {
            std::thread::sleep(Duration::from_nanos(wake_ns - now));
        }
    }
    heartbeat.beat_or_warn(heartbeat_state::STOPPING);
    tracing::info!("compass driver stopping");
    Ok(())
}

/// Opens the bus, identifies and configures the device (and self-tests it when asked).
fn connect<I, E>(
    open: &mut impl FnMut() -> Result<I, String>,
    settings: &Settings,
) -> Result<Hmc5883l<I>, String>
where
    I: I2c<Error = E>,
    E: embedded_hal::i2c::Error + std::fmt::Display,
{
    let bus = open()?;
    let mut driver = Hmc5883l::new(bus);
    let describe = |error: DriverError<E>| format!("HMC5883L on {}: {error}", settings.file.bus);
    if settings.file.self_test {
        let (x, y, z) = driver
            .self_test(&settings.device, |ms| {
                std::thread::sleep(Duration::from_millis(u64::from(ms)))
            })
            .map_err(describe)?;
        tracing::info!(x, y, z, "HMC5883L self test passed");
    }
    driver.configure(&settings.device).map_err(describe)?;
    Ok(driver)
}

/// Logs `message` unless it repeats the last one within 10 s.
fn log_error(limiter: &mut Limiter, message: String, now_ns: u64) {
    if limiter.allow(&message, now_ns) {
        tracing::error!("{message}");
    }
}

/// Publishes the last sample again, not valid and flagged: the bus failed.
fn publish_bus_error(
    publisher: &mut TopicPublisher<Compass>,
    last: &Compass,
    overflow_count: u32,
    now_ns: u64,
) {
    let sample = Compass {
        valid: 0,
        flags: last.flags | compass_flags::BUS_ERROR,
        overflow_count,
        ..*last
    };
    if let Err(error) = publisher.publish(sample, now_ns) {
        tracing::warn!("cannot publish: {error:#}");
    }
}
