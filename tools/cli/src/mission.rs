//! Missions: `reckon drive`, `reckon turn`, `reckon mission table1`. They send heading
//! setpoints to the controller and follow the fused pose, printing progress.

use anyhow::{anyhow, bail};
use iceoryx2::prelude::*;
use reckon_ipc_types::{HeadingSetpoint, Pose, SimTruth, registry, setpoint_mode};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use std::time::Duration;

use reckon_ipc_types::constants::TABLE_1_RUNS as TABLE_1;

#[derive(Debug, clap::Args)]
pub struct DriveArgs {
    /// Heading to hold [deg]: ENU yaw, 0 = the direction the robot faced at start, CCW positive.
    #[arg(long, allow_hyphen_values = true, value_parser = f64_in(-360.0, 360.0))]
    heading: Option<f64>,
    /// Forward speed [mm/s].
    #[arg(long, default_value_t = 100.0, allow_hyphen_values = true, value_parser = f64_in(-500.0, 500.0))]
    speed: f64,
    /// How long to drive [s].
    #[arg(long, value_parser = f64_in(0.0, 86_400.0))]
    time: Option<f64>,
    /// Drive a UMBmark-style square with sides of this length [m] instead.
    #[arg(long, value_parser = f64_in(0.1, 100.0))]
    square: Option<f64>,
    /// With --square: counter-clockwise (default clockwise).
    #[arg(long)]
    ccw: bool,
}

#[derive(Debug, clap::Args)]
pub struct TurnArgs {
    /// Heading to turn to in place [deg] (ENU yaw, CCW positive).
    #[arg(long, allow_hyphen_values = true, value_parser = f64_in(-360.0, 360.0))]
    to: f64,
}

#[derive(Debug, clap::Subcommand)]
pub enum MissionCommand {
    /// The paper's seven Table I runs one after another, with a Table II-style report.
    ///
    /// Example: reckon mission table1 --test 1
    Table1 {
        /// Only run test N (1–7).
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=7))]
        test: Option<u8>,
    },
}

/// The next sample of `poses`, waking on its event: `None` on Ctrl-C, an error when none comes
/// for 1 s.
pub(crate) fn next_pose_of(
    waitset: &WaitSet<reckon_kit::Ipc>,
    poses: &TopicSubscriber<Pose>,
) -> anyhow::Result<Option<Pose>> {
    let guard = waitset
        .attach_deadline(poses.listener(), Duration::from_secs(1))
        .map_err(|e| anyhow!("{e:?}"))?;
    let mut pose = None;
    let mut stale = false;
    while pose.is_none() && !stale {
        let result = waitset.wait_and_process_once(|id| {
            if id.has_missed_deadline(&guard) {
                stale = true;
            }
            if let Ok(Some(latest)) = poses.latest() {
                pose = Some(latest);
            }
            CallbackProgression::Continue
        });
        if !reckon_kit::node::keep_running(result)? {
            return Ok(None);
        }
    }
    drop(guard);
    match pose {
        Some(pose) => Ok(Some(pose)),
        None => bail!("no pose for 1 s: is odometry running?"),
    }
}

struct Session {
    _node: IpcNode,
    setpoints: TopicPublisher<HeadingSetpoint>,
    poses: TopicSubscriber<Pose>,
    truth: Option<TopicSubscriber<SimTruth>>,
    waitset: WaitSet<reckon_kit::Ipc>,
    pose: Pose,
}

impl Session {
    fn new(prefix: &Prefix) -> anyhow::Result<Self> {
        let node = IpcNode::attach(prefix, &format!("reckon-mission-{}", std::process::id()))?;
        let poses = TopicSubscriber::<Pose>::open_existing(&node, registry::FUSED_POSE, SubscriberOptions::LATEST)
            .map_err(|_| anyhow!("no fused pose under prefix {:?}: is the stack (odometry, heading-controller) running?", prefix.as_str()))?;
        let truth = TopicSubscriber::<SimTruth>::open_existing(
            &node,
            registry::SIM_TRUTH,
            SubscriberOptions::LATEST,
        )
        .ok();
        let setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
        let waitset = reckon_kit::node::waitset()?;
        let mut session = Self {
            _node: node,
            setpoints,
            poses,
            truth,
            waitset,
            pose: Pose::default(),
        };
        session.pose = session.next_pose()?.ok_or_else(|| anyhow!("interrupted"))?;
        Ok(session)
    }

    /// The next pose, or `None` on Ctrl-C; an error when none comes for 1 s.
    fn next_pose(&mut self) -> anyhow::Result<Option<Pose>> {
        let pose = next_pose_of(&self.waitset, &self.poses)?;
        if let Some(pose) = pose {
            self.pose = pose;
        }
        Ok(pose)
    }

    fn send(
        &mut self,
        mode: u8,
        yaw_rad: f64,
        speed_mm_s: f64,
        seconds: f64,
    ) -> anyhow::Result<()> {
        let setpoint = HeadingSetpoint {
            mode,
            yaw_rad,
            speed_mm_s,
            deadline_ns: monotonic_ns() + (seconds * 1e9) as u64,
            ..HeadingSetpoint::default()
        };
        self.setpoints.publish(setpoint, monotonic_ns())?;
        Ok(())
    }

    fn stop(&mut self) {
        let _ = self.send(setpoint_mode::STOP, 0.0, 0.0, 1.0);
    }

    fn progress(&self, label: &str, elapsed_s: f64, total_s: f64) {
        eprint!(
            "\r{label}: {elapsed_s:5.1}/{total_s:.1} s  x {:+7.3} m  y {:+7.3} m  heading {:+7.2}°  speed {:4.0} mm/s   ",
            self.pose.x_m,
            self.pose.y_m,
            self.pose.yaw_rad.to_degrees(),
            self.pose.linear_speed_m_s * 1000.0
        );
    }

    /// Holds `yaw_rad` at `speed_mm_s` for `seconds`; false on Ctrl-C.
    fn hold(
        &mut self,
        label: &str,
        yaw_rad: f64,
        speed_mm_s: f64,
        seconds: f64,
    ) -> anyhow::Result<bool> {
        let start = monotonic_ns();
        self.send(setpoint_mode::HOLD_HEADING, yaw_rad, speed_mm_s, seconds)?;
        let mut last_print = 0u64;
        loop {
            if self.next_pose()?.is_none() {
                self.stop();
                return Ok(false);
            }
            let elapsed = (monotonic_ns() - start) as f64 * 1e-9;
            if monotonic_ns() - last_print > 500_000_000 {
                self.progress(label, elapsed.min(seconds), seconds);
                last_print = monotonic_ns();
            }
            if elapsed >= seconds {
                self.stop();
                self.progress(label, seconds, seconds);
                eprintln!();
                return Ok(true);
            }
        }
    }

    /// Turns in place to `yaw_rad`; false on Ctrl-C.
    fn turn(&mut self, yaw_rad: f64) -> anyhow::Result<bool> {
        let start = monotonic_ns();
        self.send(setpoint_mode::TURN_IN_PLACE, yaw_rad, 0.0, 30.0)?;
        let mut settled_since = None;
        loop {
            let Some(pose) = self.next_pose()? else {
                self.stop();
                return Ok(false);
            };
            let error = reckon_ipc_types::constants::wrap_angle(yaw_rad - pose.yaw_rad);
            if error.abs() < 1f64.to_radians() && pose.yaw_rate_rad_s.abs() < 0.05 {
                let since = *settled_since.get_or_insert(monotonic_ns());
                if monotonic_ns() - since > 400_000_000 {
                    self.stop();
                    eprintln!(
                        "turned to {:+.1}° (error {:+.2}°)",
                        pose.yaw_rad.to_degrees(),
                        error.to_degrees()
                    );
                    return Ok(true);
                }
            } else {
                settled_since = None;
            }
            if monotonic_ns() - start > 30_000_000_000 {
                self.stop();
                bail!(
                    "the turn did not settle within 30 s (error {:+.1}°)",
                    error.to_degrees()
                );
            }
        }
    }

    fn truth(&self) -> Option<SimTruth> {
        self.truth.as_ref().and_then(|t| t.latest().ok().flatten())
    }
}

pub fn drive(prefix: &Prefix, args: &DriveArgs) -> anyhow::Result<()> {
    let mut session = Session::new(prefix)?;
    if let Some(side_m) = args.square {
        if !(side_m > 0.0 && args.speed > 0.0) {
            bail!("--square and --speed must be positive");
        }
        let turn = if args.ccw {
            90f64.to_radians()
        } else {
            -90f64.to_radians()
        };
        let mut heading = session.pose.yaw_rad;
        let start = (session.pose.x_m, session.pose.y_m);
        for side in 1..=4 {
            if !session.hold(
                &format!("side {side}/4"),
                heading,
                args.speed,
                side_m * 1000.0 / args.speed,
            )? {
                bail!("interrupted");
            }
            heading = reckon_ipc_types::constants::wrap_angle(heading + turn);
            if !session.turn(heading)? {
                bail!("interrupted");
            }
        }
        let end = (session.pose.x_m, session.pose.y_m);
        println!(
            "square {} of {side_m} m: returned to within {:.3} m of the start (estimate)",
            if args.ccw {
                "counter-clockwise"
            } else {
                "clockwise"
            },
            ((end.0 - start.0).powi(2) + (end.1 - start.1).powi(2)).sqrt()
        );
        if let Some(truth) = session.truth() {
            println!(
                "simulator truth: x {:+.3} m, y {:+.3} m",
                truth.x_m, truth.y_m
            );
        }
        return Ok(());
    }
    let (Some(heading), Some(time)) = (args.heading, args.time) else {
        bail!("give --heading DEG and --time S (or --square M)");
    };
    if time.is_nan() || time <= 0.0 || args.speed.abs() > 500.0 {
        bail!("--time must be positive and |--speed| at most 500 mm/s");
    }
    let before = session.truth();
    let odometer = session.pose.odometer_m;
    if !session.hold("drive", heading.to_radians(), args.speed, time)? {
        bail!("interrupted");
    }
    std::thread::sleep(Duration::from_millis(500));
    let _ = session.next_pose()?;
    println!(
        "measured by the encoders: {:.3} m; theoretical: {:.3} m",
        session.pose.odometer_m - odometer,
        args.speed * time / 1000.0
    );
    if let (Some(a), Some(b)) = (before, session.truth()) {
        println!(
            "actual (simulator truth): {:.3} m",
            ((b.x_m - a.x_m).powi(2) + (b.y_m - a.y_m).powi(2)).sqrt()
        );
    }
    Ok(())
}

pub fn turn(prefix: &Prefix, args: &TurnArgs) -> anyhow::Result<()> {
    let mut session = Session::new(prefix)?;
    if !session.turn(args.to.to_radians())? {
        bail!("interrupted");
    }
    Ok(())
}

pub fn mission(prefix: &Prefix, command: &MissionCommand) -> anyhow::Result<()> {
    let MissionCommand::Table1 { test } = command;
    let mut session = Session::new(prefix)?;
    let runs: Vec<usize> = match test {
        Some(n) => vec![usize::from(*n) - 1],
        None => (0..7).collect(),
    };
    let mut rows = Vec::new();
    for (done, index) in runs.iter().enumerate() {
        let (speed, seconds) = TABLE_1[*index];
        let _ = session.next_pose()?;
        let heading = session.pose.yaw_rad;
        let odometer = session.pose.odometer_m;
        let before = session.truth();
        let label = format!(
            "Test {} ({}/{}), {speed} mm/s",
            index + 1,
            done + 1,
            runs.len()
        );
        if !session.hold(&label, heading, speed, seconds)? {
            bail!("interrupted");
        }
        std::thread::sleep(Duration::from_millis(700));
        let _ = session.next_pose()?;
        let measured = session.pose.odometer_m - odometer;
        let actual = match (before, session.truth()) {
            (Some(a), Some(b)) => format!(
                "{:.3}",
                ((b.x_m - a.x_m).powi(2) + (b.y_m - a.y_m).powi(2)).sqrt()
            ),
            _ => "-".into(),
        };
        rows.push(format!(
            "| Test {} | {speed} | {seconds} | {actual} | {:.3} | {measured:.3} |",
            index + 1,
            speed * seconds / 1000.0
        ));
    }
    println!(
        "| run | speed mm/s | time s | actual m | theoretical m | measured m |\n|---|---|---|---|---|---|"
    );
    for row in rows {
        println!("{row}");
    }
    Ok(())
}
