//! `reckon calibrate compass`: spin the robot slowly in place, collect the compass's raw
//! horizontal field, fit hard and soft iron, and write `[compass.calibration]` into the
//! configuration file (the rest of the file stays as it was).

use anyhow::{Context, anyhow, bail};
use iceoryx2::prelude::*;
use reckon_compass_driver::fit::{Fit, fit_calibration};
use reckon_ipc_types::constants::{WHEEL_BASE_MM, wrap_angle};
use reckon_ipc_types::{
    Compass, HeadingSetpoint, Pose, compass_flags, control_operation, registry, setpoint_mode,
};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Subcommand)]
pub enum CalibrateCommand {
    /// Hard- and soft-iron calibration of the compass: spins the robot in place.
    ///
    /// Keep the robot away from steel and magnets, on a clear floor with room to turn.
    ///
    /// Example: reckon calibrate compass --config config/sim.toml --turns 2
    Compass(CompassArgs),
    /// UMBmark calibration of the odometry's systematic errors (wheel-diameter ratio,
    /// effective wheelbase): drives squares clockwise and counter-clockwise.
    ///
    /// In simulation the simulator's truth measures each run; on a robot, mark the start on
    /// the floor and type in where the robot stopped (--reference manual). Writes
    /// `[odometry.calibration]` and restarts the estimator.
    ///
    /// Example: reckon calibrate odometry --config config/sim.toml --square 2 --runs 3
    Odometry(crate::calibrate_odometry::OdometryArgs),
}

/// Where `reckon calibrate` writes its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WriteTo {
    /// The stack's calibration override (`calibration.toml` in its state directory, e.g.
    /// /var/lib/reckon): the daemon merges it over its configuration file, which stays as it
    /// is (on the robot /etc/reckon is root's).
    Override,
    /// The configuration file itself (a development checkout's config/sim.toml).
    Config,
}

/// The TOML document a calibration edits, and where it is written.
pub(crate) struct Destination {
    pub path: PathBuf,
    pub document: toml_edit::DocumentMut,
}

/// Checks the daemon's configuration `config` before the robot moves, and opens what
/// `write_to` names.
pub(crate) fn destination(
    prefix: &Prefix,
    config: &Path,
    write_to: WriteTo,
) -> anyhow::Result<Destination> {
    let parse = |path: &Path, text: &str| -> anyhow::Result<toml_edit::DocumentMut> {
        text.parse()
            .map_err(|e| anyhow!("{}: not valid TOML: {e}", path.display()))
    };
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("{}: cannot read", config.display()))?;
    let document = parse(config, &text)?;
    if write_to == WriteTo::Config {
        return Ok(Destination {
            path: config.to_path_buf(),
            document,
        });
    }
    let path = reckon_kit::paths::state_dir(prefix).join(reckond::overlay::OVERRIDE_FILE);
    // An existing override must be one the daemon accepts; its other table is kept.
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => {
            reckond::overlay::parse_override(&path, &text).map_err(anyhow::Error::msg)?;
            text
        }
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(error) => bail!("{}: cannot read: {error}", path.display()),
    };
    Ok(Destination {
        document: parse(&path, &text)?,
        path,
    })
}

/// Writes `destination` and says where the result went.
pub(crate) fn write_destination(
    destination: &Destination,
    table: &str,
    config: &Path,
) -> anyhow::Result<()> {
    if let Some(dir) = destination.path.parent() {
        reckon_kit::paths::check_private_dir(dir).or_else(|_| {
            if destination.path.as_path() == config {
                Ok(())
            } else {
                reckon_kit::paths::ensure_private_dir(dir, false)
            }
        })?;
    }
    write_atomically(&destination.path, &destination.document.to_string())?;
    if destination.path.as_path() == config {
        println!("wrote [{table}] into {}", destination.path.display());
    } else {
        println!(
            "wrote [{table}] into {} (the daemon merges it over {} when it starts a service; \
             --write-to config edits that file instead)",
            destination.path.display(),
            config.display()
        );
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct CompassArgs {
    /// The daemon's configuration file (checked before the robot moves; with --write-to
    /// config, `[compass.calibration]` is written into it).
    #[arg(long)]
    config: PathBuf,
    /// Where the result goes.
    #[arg(long, value_enum, default_value_t = WriteTo::Override)]
    write_to: WriteTo,
    /// Turns to spin (at least one full turn is needed; two average out more).
    #[arg(long, default_value_t = 2.0, value_parser = f64_in(0.5, 20.0))]
    turns: f64,
    /// Wheel speed of the spin [mm/s]; slow keeps the motors' disturbance low.
    #[arg(long, default_value_t = 50.0, value_parser = f64_in(10.0, 500.0))]
    speed: f64,
    /// Only print the result; do not write the file.
    #[arg(long)]
    dry_run: bool,
    /// Do not ask the daemon to restart the compass driver afterwards.
    #[arg(long)]
    no_restart: bool,
}

pub fn calibrate(prefix: &Prefix, command: &CalibrateCommand) -> anyhow::Result<()> {
    let args = match command {
        CalibrateCommand::Compass(args) => args,
        CalibrateCommand::Odometry(args) => {
            return crate::calibrate_odometry::calibrate(prefix, args);
        }
    };
    if !(args.turns >= 1.0 && args.turns <= 10.0) {
        bail!("--turns {}: must be within 1..=10", args.turns);
    }
    if !(args.speed >= 10.0 && args.speed <= 200.0) {
        bail!("--speed {}: must be within 10..=200 mm/s", args.speed);
    }
    // Check the files before moving the robot.
    let mut destination = destination(prefix, &args.config, args.write_to)?;

    let points = spin(prefix, args)?;
    let fit = fit_calibration(&points).map_err(|e| anyhow!("calibration failed: {e}"))?;
    report(&fit);
    if args.dry_run {
        println!("dry run: {} not written", destination.path.display());
        return Ok(());
    }
    set_calibration(&mut destination.document, &fit);
    write_destination(&destination, "compass.calibration", &args.config)?;
    if !args.no_restart {
        match crate::stack::call(prefix, control_operation::RESTART, "compass-driver", 0, 0) {
            Ok(()) => {}
            Err(error) => eprintln!(
                "note: the compass driver was not restarted ({error:#}); it reads the calibration when it starts"
            ),
        }
    }
    Ok(())
}

/// Spins the robot, collecting raw horizontal field samples [gauss].
fn spin(prefix: &Prefix, args: &CompassArgs) -> anyhow::Result<Vec<[f64; 2]>> {
    let node = IpcNode::attach(prefix, &format!("reckon-calibrate-{}", std::process::id()))?;
    let compass = TopicSubscriber::<Compass>::open_existing(
        &node,
        registry::COMPASS_HEADING,
        SubscriberOptions {
            buffer_size: 128,
            history: 0,
        },
    )
    .map_err(|_| {
        anyhow!(
            "no compass/heading under prefix {:?}: is reckon-compass-driver running?",
            prefix.as_str()
        )
    })?;
    let poses = TopicSubscriber::<Pose>::open_existing(
        &node,
        registry::DEAD_RECKONING,
        SubscriberOptions {
            buffer_size: 128,
            history: 0,
        },
    )
    .map_err(|_| anyhow!("no odometry/dead_reckoning pose: is the odometry service running?"))?;
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    let waitset = reckon_kit::node::waitset()?;
    let compass_guard = waitset
        .attach_notification(compass.listener())
        .map_err(|e| anyhow!("{e:?}"))?;
    let pose_guard = waitset
        .attach_notification(poses.listener())
        .map_err(|e| anyhow!("{e:?}"))?;
    let tick = waitset
        .attach_interval(Duration::from_millis(100))
        .map_err(|e| anyhow!("{e:?}"))?;

    let yaw_rate_rad_s = 2.0 * args.speed / WHEEL_BASE_MM;
    let expected_s = args.turns * std::f64::consts::TAU / yaw_rate_rad_s;
    eprintln!(
        "spinning {:.1} turns in place at {:.0} mm/s per wheel (about {:.0} s); Ctrl-C stops the robot",
        args.turns, args.speed, expected_s
    );
    let start_ns = monotonic_ns();
    let mut points = Vec::with_capacity(4096);
    let mut skipped = 0usize;
    let mut turned_rad = 0.0f64;
    let mut last_yaw: Option<f64> = None;
    let mut compass_seen = false;
    let mut failure: Option<anyhow::Error> = None;
    let goal_rad = args.turns * std::f64::consts::TAU;
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut ticks = 0u64;
    let mut send = |mode: u8, speed: f64| {
        setpoints.publish(
            HeadingSetpoint {
                mode,
                speed_mm_s: speed,
                deadline_ns: monotonic_ns() + 400_000_000,
                ..HeadingSetpoint::default()
            },
            monotonic_ns(),
        )
    };
    send(setpoint_mode::SPIN, args.speed)?;

    let outcome = loop {
        let mut done = false;
        let result = waitset.wait_and_process_once(|id| {
            if id.has_event_from(&compass_guard)
                && let Err(error) = compass.drain(|sample| {
                    compass_seen = true;
                    let unusable = compass_flags::OVERFLOW | compass_flags::BUS_ERROR;
                    if sample.flags & unusable != 0 || sample.gain_lsb_per_gauss == 0 {
                        skipped += 1;
                        return;
                    }
                    let gain = f64::from(sample.gain_lsb_per_gauss);
                    points.push([
                        f64::from(sample.raw_x_counts) / gain,
                        f64::from(sample.raw_y_counts) / gain,
                    ]);
                })
            {
                failure = Some(error);
            }
            if id.has_event_from(&pose_guard)
                && let Err(error) = poses.drain(|pose| {
                    if let Some(last) = last_yaw {
                        turned_rad += wrap_angle(pose.yaw_rad - last).abs();
                    }
                    last_yaw = Some(pose.yaw_rad);
                })
            {
                failure = Some(error);
            }
            if id.has_event_from(&tick) {
                done = true;
            }
            CallbackProgression::Continue
        });
        if let Some(error) = failure.take() {
            break Err(error);
        }
        match reckon_kit::node::keep_running(result) {
            Ok(true) => {}
            Ok(false) => break Err(anyhow!("interrupted: the robot was stopped")),
            Err(error) => break Err(error),
        }
        if !done {
            continue;
        }
        let elapsed_s = (monotonic_ns() - start_ns) as f64 * 1e-9;
        ticks += 1;
        let progress = format!(
            "  turned {:5.2} of {:.2} turns, {} field samples",
            turned_rad / std::f64::consts::TAU,
            args.turns,
            points.len()
        );
        if terminal && ticks.is_multiple_of(5) {
            eprint!("\r{progress}   ");
        } else if !terminal && ticks.is_multiple_of(50) {
            eprintln!("{progress}");
        }
        if turned_rad >= goal_rad {
            break Ok(());
        }
        if elapsed_s > 2.0 && !compass_seen {
            break Err(anyhow!(
                "no compass samples for 2 s: is the compass driver working (see `reckon status`)?"
            ));
        }
        if elapsed_s > 2.5 * expected_s + 5.0 {
            break Err(anyhow!(
                "the robot turned only {:.2} turns in {elapsed_s:.0} s: is it blocked, or is the heading controller down?",
                turned_rad / std::f64::consts::TAU
            ));
        }
        if let Err(error) = send(setpoint_mode::SPIN, args.speed) {
            break Err(error);
        }
    };
    if terminal {
        eprintln!();
    }
    // Stop whatever happened.
    let stop = send(setpoint_mode::STOP, 0.0);
    outcome?;
    stop?;
    if skipped > 0 {
        eprintln!("  {skipped} samples skipped (overflow or bus error)");
    }
    Ok(points)
}

fn report(fit: &Fit) {
    let c = &fit.calibration;
    let (before_deg, after_deg) = fit.residual_deg();
    println!("compass calibration from {} samples", fit.samples);
    println!(
        "  hard iron: x {:+.4} G, y {:+.4} G",
        c.hard_iron_gauss[0], c.hard_iron_gauss[1]
    );
    println!(
        "  soft iron: [[{:.4}, {:.4}], [{:.4}, {:.4}]]",
        c.soft_iron[0][0], c.soft_iron[0][1], c.soft_iron[1][0], c.soft_iron[1][1]
    );
    println!("  horizontal field: {:.4} G", c.reference_field_gauss);
    println!(
        "  residual of the field strength: before {:.1} mG (up to {:.1}° of heading), after {:.1} mG ({:.2}°)",
        fit.residual_before_gauss * 1000.0,
        before_deg,
        fit.residual_after_gauss * 1000.0,
        after_deg
    );
}

/// Rounded for a readable file (0.1 µG is far below the sensor's resolution).
fn rounded(value: f64) -> f64 {
    (value * 1e7).round() / 1e7
}

fn number_array(values: &[f64]) -> toml_edit::Array {
    let mut array = toml_edit::Array::new();
    for value in values {
        array.push(rounded(*value));
    }
    array
}

fn set_calibration(document: &mut toml_edit::DocumentMut, fit: &Fit) {
    let c = &fit.calibration;
    let mut table = toml_edit::Table::new();
    table.decor_mut().set_prefix(format!(
        "\n# Written by `reckon calibrate compass` on {}: {} samples, field residual {:.1} → {:.1} mG.\n",
        reckon_logger::files::utc_stamp(reckon_kit::clock::realtime_ns()),
        fit.samples,
        fit.residual_before_gauss * 1000.0,
        fit.residual_after_gauss * 1000.0
    ));
    table["hard_iron_gauss"] = toml_edit::value(number_array(&c.hard_iron_gauss));
    let mut rows = toml_edit::Array::new();
    for row in &c.soft_iron {
        rows.push(number_array(row));
    }
    table["soft_iron"] = toml_edit::value(rows);
    table["reference_field_gauss"] = toml_edit::value(rounded(c.reference_field_gauss));
    if !document.contains_key("compass") {
        let mut compass = toml_edit::Table::new();
        compass.set_implicit(true);
        document["compass"] = toml_edit::Item::Table(compass);
    }
    document["compass"]["calibration"] = toml_edit::Item::Table(table);
}

/// Replaces `path` with `text` through a temporary file and a rename (keeping its mode).
pub(crate) fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    reckon_kit::paths::write_atomic(path, text.as_bytes())
}
