//! `reckon-compass-driver`: reads the HMC5883L at its output rate and publishes
//! `compass/heading`. A missing device, a wrong chip or a failing bus is reported clearly and
//! retried with backoff; the service keeps its heartbeat and never exits in a loop.

use clap::Parser;
use embedded_hal::i2c::I2c;
use reckon_compass_driver::config::{self, Settings};
use reckon_compass_driver::service;
use reckon_compass_driver::sim_bus::SimI2c;
use reckon_kit::CommonArgs;
use std::path::PathBuf;

/// HMC5883L compass driver: publishes compass/heading at the sensor's output rate.
///
/// Example: reckon-compass-driver --config config/sim.toml --bus sim:/tmp/reckon-reckon_/i2c-1
#[derive(Debug, Parser)]
#[command(name = "reckon-compass-driver", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Configuration file with a [compass] table (rate, gain, declination, calibration).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The bus: `sim:SOCKET` (the simulator) or an i2c-dev node such as /dev/i2c-1; overrides
    /// `compass.bus`.
    #[arg(long)]
    bus: Option<String>,
    /// Run the datasheet's self test once, print the result and exit (0 = passed).
    #[arg(long)]
    self_test: bool,
}

fn main() {
    reckon_kit::service::main(|args: Args| {
        let mut settings = config::load(args.config.as_deref())?;
        if let Some(bus) = &args.bus {
            settings.file.bus = bus.clone();
        }
        match settings.file.bus.strip_prefix("sim:") {
            Some(socket) => {
                let socket = PathBuf::from(socket);
                run(&args, &settings, || Ok(SimI2c::new(&socket)))
            }
            None => {
                let node = settings.file.bus.clone();
                run(&args, &settings, || {
                    linux_embedded_hal::I2cdev::new(&node)
                        .map_err(|e| format!("cannot open {node}: {e}"))
                })
            }
        }
    });
}

fn run<I, E>(
    args: &Args,
    settings: &Settings,
    open: impl FnMut() -> Result<I, String>,
) -> anyhow::Result<()>
where
    I: I2c<Error = E>,
    E: embedded_hal::i2c::Error + std::fmt::Display,
{
    if args.self_test {
        let (x, y, z) = service::self_test(settings, open)?;
        println!("self test passed: x {x}, y {y}, z {z} counts (limits 243..=575)");
        return Ok(());
    }
    service::run(&args.common.prefix()?, settings, open)
}
