//! `reckon calibrate odometry`: Borenstein and Feng's UMBmark on the running stack. The robot
//! drives squares clockwise and counter-clockwise; each run's return-position error (true end −
//! dead reckoning's end) comes from the simulator's truth or, on a robot, from the operator's
//! tape measure; UMBmark's formulas give the wheel-diameter ratio and the effective wheelbase
//! (`reckon_odometry::umbmark`). The sensor samples of every run are kept, so the result is
//! checked by replaying them through the estimator with the new calibration before it is
//! written into `[odometry.calibration]`; then the estimator is restarted to apply it.

use anyhow::{anyhow, bail};
use iceoryx2::prelude::*;
use reckon_heading_controller::square::{Square, Step};
use reckon_ipc_types::{Create2Sensors, Pose, SimTruth, control_operation, registry};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_odometry::kinematics::Calibration;
use reckon_odometry::umbmark::{self, Pose2, Recording, RunError, Summary};
use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;

/// Where each run's true end position comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Reference {
    /// The simulator's truth if `sim/truth` is published, else `manual`.
    Auto,
    /// The simulator's ground truth (`sim/truth`).
    Truth,
    /// Known end pose: after each run you measure where the robot stopped relative to the
    /// marked start (x forward, y to the left, in metres) and type it in.
    Manual,
}

#[derive(Debug, clap::Args)]
pub struct OdometryArgs {
    /// The daemon's configuration file (checked before the robot moves; with --write-to
    /// config, `[odometry.calibration]` is written into it).
    #[arg(long)]
    config: PathBuf,
    /// Where the result goes.
    #[arg(long, value_enum, default_value_t = crate::calibrate::WriteTo::Override)]
    write_to: crate::calibrate::WriteTo,
    /// Side of the squares [m] (Borenstein and Feng used 4 m; longer sides measure the
    /// diameters better, the room permitting).
    #[arg(long, default_value_t = 2.0, value_parser = f64_in(0.3, 20.0))]
    square: f64,
    /// Squares in each direction (UMBmark uses 5; the centre of gravity of each direction's
    /// errors averages out the random part).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=20))]
    runs: u32,
    /// Forward speed on the legs [mm/s].
    #[arg(long, default_value_t = 200.0, value_parser = f64_in(20.0, 500.0))]
    speed: f64,
    /// Where the true end positions come from.
    #[arg(long, value_enum, default_value_t = Reference::Auto)]
    reference: Reference,
    /// Only print the result; do not write the file.
    #[arg(long)]
    dry_run: bool,
    /// Do not ask the daemon to restart the estimator afterwards.
    #[arg(long)]
    no_restart: bool,
}

/// One square as driven.
struct Run {
    counter_clockwise: bool,
    truth: (Pose2, Pose2),
    odometry: (Pose2, Pose2),
    samples: Vec<Create2Sensors>,
    /// Sensor samples lost between the tool's reads (sequence gaps).
    lost: u64,
}

struct Session {
    _node: IpcNode,
    fused: TopicSubscriber<Pose>,
    dead_reckoning: TopicReader<Pose>,
    sensors: TopicReader<Create2Sensors>,
    truth: Option<TopicReader<SimTruth>>,
    setpoints: TopicPublisher<reckon_ipc_types::HeadingSetpoint>,
    waitset: WaitSet<reckon_kit::Ipc>,
    /// The newest dead-reckoning pose read.
    last_dead_reckoning: Option<Pose>,
}

fn pose2(pose: &Pose) -> Pose2 {
    (pose.x_m, pose.y_m, pose.yaw_rad)
}

impl Session {
    fn new(prefix: &Prefix) -> anyhow::Result<Self> {
        let node = IpcNode::attach(prefix, &format!("reckon-calibrate-{}", std::process::id()))?;
        let missing = |what: &str| {
            anyhow!(
                "no {what} under prefix {:?}: is the stack running (reckon status)?",
                prefix.as_str()
            )
        };
        let fused = TopicSubscriber::<Pose>::open_existing(
            &node,
            registry::FUSED_POSE,
            SubscriberOptions::LATEST,
        )
        .map_err(|_| missing("odometry/fused"))?;
        let dead_reckoning = TopicReader::<Pose>::open_existing(
            &node,
            registry::DEAD_RECKONING,
            SubscriberOptions::LATEST,
        )
        .map_err(|_| missing("odometry/dead_reckoning"))?;
        let sensors = TopicReader::<Create2Sensors>::open_existing(
            &node,
            registry::CREATE2_SENSORS,
            SubscriberOptions {
                buffer_size: 256,
                history: 0,
            },
        )
        .map_err(|_| missing("create2/sensors"))?;
        let truth = TopicReader::<SimTruth>::open_existing(
            &node,
            registry::SIM_TRUTH,
            SubscriberOptions::LATEST,
        )
        .ok();
        let setpoints = TopicPublisher::new(&node, registry::SETPOINT)?;
        let waitset = reckon_kit::node::waitset()?;
        Ok(Self {
            _node: node,
            fused,
            dead_reckoning,
            sensors,
            truth,
            setpoints,
            waitset,
            last_dead_reckoning: None,
        })
    }

    /// The next fused pose (waking on its event), or an error after 1 s without one; `None`
    /// on Ctrl-C.
    fn next_pose(&mut self) -> anyhow::Result<Option<Pose>> {
        let pose = crate::mission::next_pose_of(&self.waitset, &self.fused)?;
        if let Some(latest) = self.dead_reckoning.latest()? {
            self.last_dead_reckoning = Some(latest);
        }
        Ok(pose)
    }

    fn stop(&mut self) {
        let stop = reckon_ipc_types::HeadingSetpoint {
            mode: reckon_ipc_types::setpoint_mode::STOP,
            deadline_ns: monotonic_ns() + 1_000_000_000,
            ..Default::default()
        };
        let _ = self.setpoints.publish(stop, monotonic_ns());
    }

    /// Waits `seconds`, following the poses (the robot settles).
    fn settle(&mut self, seconds: f64) -> anyhow::Result<()> {
        let until = monotonic_ns() + (seconds * 1e9) as u64;
        while monotonic_ns() < until {
            if self.next_pose()?.is_none() {
                bail!("interrupted: the robot was stopped");
            }
        }
        Ok(())
    }

    fn truth_now(&self) -> Option<Pose2> {
        let truth = self.truth.as_ref()?.latest().ok().flatten()?;
        Some((truth.x_m, truth.y_m, truth.yaw_rad))
    }

    /// The newest dead-reckoning pose, waiting up to 1 s for a first one.
    fn dead_reckoning_now(&mut self) -> anyhow::Result<Pose> {
        let until = monotonic_ns() + 1_000_000_000;
        loop {
            if let Some(latest) = self.dead_reckoning.latest()? {
                self.last_dead_reckoning = Some(latest);
            }
            if let Some(pose) = self.last_dead_reckoning {
                return Ok(pose);
            }
            if monotonic_ns() > until {
                bail!("no odometry/dead_reckoning pose for 1 s: is the odometry service running?");
            }
            if self.next_pose()?.is_none() {
                bail!("interrupted");
            }
        }
    }

    /// Drives one square, collecting the sensor samples.
    fn drive(
        &mut self,
        args: &OdometryArgs,
        counter_clockwise: bool,
        label: &str,
    ) -> anyhow::Result<Run> {
        self.settle(1.0)?;
        let start_truth = self.truth_now();
        let start_dr = self.dead_reckoning_now()?;
        let mut samples = Vec::with_capacity(8192);
        // The baseline: the newest sample before the robot moves.
        let _ = self.sensors.drain(|_| {});
        let mut gaps = reckon_ipc_types::sequence::SequenceGaps::default();
        let mut collect = |sensors: &TopicReader<Create2Sensors>,
                           samples: &mut Vec<Create2Sensors>| {
            sensors.drain(|sample| {
                gaps.observe(sample.header.sequence);
                samples.push(*sample);
            })
        };
        let mut square = Square::new(args.square, args.speed, counter_clockwise);
        let terminal = std::io::stderr().is_terminal();
        let mut last_print = 0u64;
        loop {
            let Some(pose) = self.next_pose()? else {
                self.stop();
                bail!("interrupted: the robot was stopped");
            };
            collect(&self.sensors, &mut samples)?;
            let now = monotonic_ns();
            match square.step(&pose, now) {
                Step::Send(setpoint) => {
                    self.setpoints.publish(setpoint, now)?;
                }
                Step::Wait => {}
                Step::Done => break,
                Step::TurnTimedOut => {
                    self.stop();
                    bail!(
                        "a turn did not settle within 30 s: is the robot blocked, or the heading controller down?"
                    );
                }
            }
            if now - last_print > if terminal { 500_000_000 } else { 5_000_000_000 } {
                let (legs, doing) = square.progress();
                let line = format!(
                    "{label}: leg {}/4 {doing:9} x {:+7.3} m  y {:+7.3} m  heading {:+7.2}°",
                    (legs + 1).min(4),
                    pose.x_m,
                    pose.y_m,
                    pose.yaw_rad.to_degrees()
                );
                if terminal {
                    eprint!("\r{line}   ");
                } else {
                    eprintln!("{line}");
                }
                last_print = now;
            }
        }
        if terminal {
            eprintln!();
        }
        self.settle(1.0)?;
        collect(&self.sensors, &mut samples)?;
        let end_dr = self.dead_reckoning_now()?;
        let truth = match (start_truth, self.truth_now()) {
            (Some(a), Some(b)) if args.reference != Reference::Manual => (a, b),
            _ => ((0.0, 0.0, 0.0), measured_end()?),
        };
        Ok(Run {
            counter_clockwise,
            truth,
            odometry: (pose2(&start_dr), pose2(&end_dr)),
            samples,
            lost: gaps.missing(),
        })
    }
}

/// Asks the operator where the robot stopped, relative to the marked start.
fn measured_end() -> anyhow::Result<Pose2> {
    let stdin = std::io::stdin();
    if !stdin.is_terminal() {
        bail!("--reference manual needs a terminal to type the measured end positions into");
    }
    loop {
        eprint!(
            "measured end position relative to the start mark, x forward and y left [m], e.g. `0.12 -0.05`: "
        );
        std::io::stderr().flush()?;
        let mut line = String::new();
        if stdin.lock().read_line(&mut line)? == 0 {
            bail!("no measurement given");
        }
        let numbers: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        match numbers[..] {
            [x, y] if x.is_finite() && y.is_finite() && x.abs() < 10.0 && y.abs() < 10.0 => {
                return Ok((x, y, 0.0));
            }
            _ => eprintln!("two numbers within ±10 m, please"),
        }
    }
}

fn print_summary(label: &str, summary: &Summary) {
    println!(
        "  {label}: centre of gravity cw ({:+.4}, {:+.4}) m, ccw ({:+.4}, {:+.4}) m; E_max,syst {:.4} m",
        summary.clockwise_m.0,
        summary.clockwise_m.1,
        summary.counter_clockwise_m.0,
        summary.counter_clockwise_m.1,
        summary.e_max_syst_m
    );
}

pub fn calibrate(prefix: &Prefix, args: &OdometryArgs) -> anyhow::Result<()> {
    // Check the files before moving the robot.
    let mut destination = crate::calibrate::destination(prefix, &args.config, args.write_to)?;
    let mut session = Session::new(prefix)?;
    match (args.reference, session.truth.is_some()) {
        (Reference::Truth, false) => bail!(
            "--reference truth: no sim/truth under prefix {:?} (only the simulator publishes it)",
            prefix.as_str()
        ),
        (Reference::Auto, false) if !std::io::stdin().is_terminal() => bail!(
            "no simulator truth under prefix {:?}: on a robot give --reference manual and measure each run's end position",
            prefix.as_str()
        ),
        (Reference::Auto, false) => {
            eprintln!("no simulator truth: you will be asked to measure each run's end position")
        }
        _ => {}
    }
    let current = session.dead_reckoning_now()?;
    let current = Calibration {
        diameter_ratio: current.diameter_ratio,
        wheelbase_scale: current.wheelbase_scale,
    };
    if current.bounded() != current {
        bail!(
            "the estimator reports no usable calibration ({current:?}): is reckon-odometry up to date?"
        );
    }
    let legs_s = 4.0 * args.square * 1000.0 / args.speed + 4.0 * 5.0;
    eprintln!(
        "UMBmark: {} squares of {} m each way at {:.0} mm/s (about {:.0} s); keep {:.1} m clear around the start; Ctrl-C stops the robot",
        args.runs,
        args.square,
        args.speed,
        f64::from(2 * args.runs) * legs_s,
        args.square + 0.5
    );
    let mut runs = Vec::new();
    for index in 0..2 * args.runs {
        let counter_clockwise = index % 2 == 1;
        let label = format!(
            "run {}/{} {}",
            index + 1,
            2 * args.runs,
            if counter_clockwise { "ccw" } else { "cw " }
        );
        let run = session.drive(args, counter_clockwise, &label);
        let run = match run {
            Ok(run) => run,
            Err(error) => {
                session.stop();
                return Err(error);
            }
        };
        runs.push(run);
    }
    session.stop();
    let live: Vec<RunError> = runs
        .iter()
        .map(|r| RunError::new(r.counter_clockwise, r.truth, r.odometry))
        .collect();
    let before = umbmark::summarise(&live)?;
    let formulas = umbmark::correct(&before, args.square, &current)?;
    let (alpha, beta) = umbmark::angles(&before, args.square);
    let lost: u64 = runs.iter().map(|r| r.lost).sum();
    let recordings: Vec<Recording> = runs
        .into_iter()
        .map(|r| Recording {
            counter_clockwise: r.counter_clockwise,
            truth_m: umbmark::in_start_frame(r.truth.0, r.truth.1),
            samples: r.samples,
        })
        .collect();
    // UMBmark's formulas are exact only for a robot steered by its own odometry; this one was
    // steered by the fused pose. The recorded counts take the result the last step.
    let corrected = if lost == 0 {
        umbmark::refine(&recordings, &formulas)?
    } else {
        eprintln!(
            "warning: {lost} sensor samples were lost between reads: UMBmark's formulas only, not refined"
        );
        formulas
    };
    // Replayed with the old calibration the samples must give the live odometry's result;
    // with the new one, what the odometry would have said.
    let check = umbmark::summarise(&umbmark::replayed_errors(&recordings, &current))?;
    let after = umbmark::summarise(&umbmark::replayed_errors(&recordings, &corrected))?;
    println!(
        "UMBmark, {} squares of {} m each way:",
        args.runs, args.square
    );
    print_summary("before", &before);
    print_summary("after ", &after);
    println!(
        "  α {:+.3}° per turn, β {:+.3}° per leg",
        alpha.to_degrees(),
        beta.to_degrees()
    );
    println!(
        "  UMBmark's formulas: E_d {:.5}, E_b {:.5}; refined on the recorded wheel counts: E_d {:.5}, E_b {:.5}",
        formulas.diameter_ratio,
        formulas.wheelbase_scale,
        corrected.diameter_ratio,
        corrected.wheelbase_scale
    );
    println!(
        "  diameter ratio E_d (D_R/D_L): {:.5} → {:.5}; wheelbase scale E_b: {:.5} → {:.5}",
        current.diameter_ratio,
        corrected.diameter_ratio,
        current.wheelbase_scale,
        corrected.wheelbase_scale
    );
    println!(
        "  E_max,syst {:.4} m → {:.4} m ({:.1}× smaller, replayed from the recorded wheel counts)",
        before.e_max_syst_m,
        after.e_max_syst_m,
        before.e_max_syst_m / after.e_max_syst_m.max(1e-6)
    );
    if lost > 0 || (check.e_max_syst_m - before.e_max_syst_m).abs() > 0.01 {
        eprintln!(
            "warning: the replay differs from the live odometry ({:.4} vs {:.4} m, {lost} sensor samples lost): the 'after' figure is approximate",
            check.e_max_syst_m, before.e_max_syst_m
        );
    }
    if args.dry_run {
        println!("dry run: {} not written", destination.path.display());
        return Ok(());
    }
    set_calibration(&mut destination.document, &corrected, args, &before, &after);
    crate::calibrate::write_destination(&destination, "odometry.calibration", &args.config)?;
    if !args.no_restart
        && let Err(error) = crate::stack::call(prefix, control_operation::RESTART, "odometry", 0, 0)
    {
        eprintln!(
            "note: the estimator was not restarted ({error:#}); it reads the calibration when it starts"
        );
    }
    Ok(())
}

fn set_calibration(
    document: &mut toml_edit::DocumentMut,
    calibration: &Calibration,
    args: &OdometryArgs,
    before: &Summary,
    after: &Summary,
) {
    let round = |value: f64| (value * 1e6).round() / 1e6;
    let mut table = toml_edit::Table::new();
    table.decor_mut().set_prefix(format!(
        "\n# Written by `reckon calibrate odometry` on {}: UMBmark, {} squares of {} m each way, E_max,syst {:.4} → {:.4} m.\n",
        reckon_logger::files::utc_stamp(reckon_kit::clock::realtime_ns()),
        args.runs,
        args.square,
        before.e_max_syst_m,
        after.e_max_syst_m
    ));
    table["diameter_ratio"] = toml_edit::value(round(calibration.diameter_ratio));
    table["wheelbase_scale"] = toml_edit::value(round(calibration.wheelbase_scale));
    // Where the online estimation starts: UMBmark's typical residuals.
    table["diameter_ratio_sigma"] = toml_edit::value(0.001);
    table["wheelbase_scale_sigma"] = toml_edit::value(0.005);
    if !document.contains_key("odometry") {
        let mut odometry = toml_edit::Table::new();
        odometry.set_implicit(true);
        document["odometry"] = toml_edit::Item::Table(odometry);
    }
    document["odometry"]["calibration"] = toml_edit::Item::Table(table);
}
