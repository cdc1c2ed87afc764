//! The control loop's latency, side by side with what a user would build instead.
//!
//! reckon: the real serial driver, estimator and controller processes; the benchmark plays the
//! robot on a pty, stamps the moment it writes a sensor frame's last byte and the moment the
//! Drive Direct command comes back (three hops: sensors → pose → wheel command), and, without
//! the serial ends, publishes `create2/sensors` itself and waits for `control/wheel_speeds`.
//!
//! The same three hops between three processes (this one as source and sink, two relays
//! spawned from this binary) over (a) Unix domain datagram sockets, (b) Zenoh pub/sub in peer
//! mode on loopback and (c) bare iceoryx2 events, the floor: a
//! wake-up with no payload. Each relay blocks on its input and forwards a message of the size
//! of the sample reckon sends on that hop.

use crate::hops::{self, Got, Position};
use crate::stats::{Summary, summarise};
use anyhow::Context;
use iceoryx2::prelude::*;
use reckon_ipc_types::{
    Create2Sensors, HeadingSetpoint, Pose, WheelSpeedCommand, link_state, registry, setpoint_mode,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use reckon_serial_driver::oi;
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Sizes of the three hops' messages: a sensor sample, a pose, a wheel command.
pub const HOP_BYTES: [usize; 3] = [
    std::mem::size_of::<Create2Sensors>(),
    std::mem::size_of::<Pose>(),
    std::mem::size_of::<WheelSpeedCommand>(),
];

/// Time between loop iterations: the Create 2's stream period.
const PERIOD: Duration = Duration::from_millis(15);

/// A load for `loop --load`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Load {
    /// A busy loop on every core, at normal priority.
    Cpu,
}

/// Whether the pipelines' processes run at realtime priorities (see [`realtime`]).
static REALTIME: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Gives `command`'s process SCHED_FIFO `priority` when the run is a realtime one: reckon's
/// shipped priorities (driver 40, estimator 39, controller 38), the comparison relays the same
/// by hop, so that both sides compete with the load alike.
fn realtime(command: &mut Command, priority: i32) -> &mut Command {
    if REALTIME.load(std::sync::atomic::Ordering::Relaxed) {
        use std::os::unix::process::CommandExt;
        #[allow(unsafe_code)]
        // SAFETY: the closure only makes one system call between fork and exec.
        unsafe {
            command.pre_exec(move || {
                let param = libc::sched_param {
                    sched_priority: priority,
                };
                if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    command
}

/// This thread at SCHED_FIFO `priority` for a realtime run (it plays the serial driver's
/// ends); back to normal on drop.
struct ThisThreadRealtime(bool);

impl ThisThreadRealtime {
    fn raise(priority: i32) -> anyhow::Result<Self> {
        if !REALTIME.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(Self(false));
        }
        set_this_thread(libc::SCHED_FIFO, priority)?;
        Ok(Self(true))
    }
}

impl Drop for ThisThreadRealtime {
    fn drop(&mut self) {
        if self.0 {
            let _ = set_this_thread(libc::SCHED_OTHER, 0);
        }
    }
}

#[allow(unsafe_code)]
fn set_this_thread(policy: libc::c_int, priority: i32) -> anyhow::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: a system call on the calling thread with a pointer to a local.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
        anyhow::bail!(
            "SCHED_FIFO {priority}: {} (needs root or RLIMIT_RTPRIO)",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// The body of `reckon-bench hog`: spin until killed.
pub fn hog() {
    let mut x = 0u64;
    loop {
        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
    }
}

/// A CPU hog on every core, at normal priority, for as long as the result lives.
fn start_hogs() -> anyhow::Result<Children> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let exe = std::env::current_exe()?;
    let mut hogs = Children(Vec::new());
    for _ in 0..cores {
        hogs.0.push(Command::new(&exe).arg("hog").spawn()?);
    }
    std::thread::sleep(Duration::from_millis(300));
    Ok(hogs)
}

/// Loops run and not counted before a pipeline's first measured loop.
const WARMUP: usize = 100;
/// Loops run and not counted before each block of an interleaved run.
const BLOCK_WARMUP: usize = 10;

/// When a pipeline measures its loops.
pub enum Turns {
    /// All of them at once, after the warm-up.
    All(usize),
    /// In blocks: after the warm-up it says so (an empty answer), then runs a block of the
    /// size asked for whenever asked and answers with its latencies, until nobody asks.
    Blocks {
        /// Block sizes, from the coordinator.
        ask: mpsc::Receiver<usize>,
        /// Each block's latencies [µs], to the coordinator.
        answer: mpsc::Sender<Vec<f64>>,
    },
}

impl Turns {
    /// Runs `one_loop` (one loop's latency [µs], `None` when it never came back) as the turns
    /// say: the latencies of [`Turns::All`], nothing for [`Turns::Blocks`] (sent as they come).
    fn run(
        self,
        mut one_loop: impl FnMut() -> anyhow::Result<Option<f64>>,
    ) -> anyhow::Result<Vec<f64>> {
        for _ in 0..WARMUP {
            one_loop()?;
        }
        let mut block = |loops: usize| -> anyhow::Result<Vec<f64>> {
            let mut latencies = Vec::with_capacity(loops);
            for _ in 0..loops {
                latencies.extend(one_loop()?);
            }
            Ok(latencies)
        };
        match self {
            Turns::All(loops) => block(loops),
            Turns::Blocks { ask, answer } => {
                let _ = answer.send(Vec::new());
                while let Ok(loops) = ask.recv() {
                    block(BLOCK_WARMUP)?;
                    if answer.send(block(loops)?).is_err() {
                        break;
                    }
                }
                Ok(Vec::new())
            }
        }
    }
}

/// The summary of `samples` loops' `latencies`, refused when fewer than half came back.
fn loop_summary(mut latencies: Vec<f64>, samples: usize) -> anyhow::Result<Summary> {
    anyhow::ensure!(
        latencies.len() > samples / 2,
        "only {} of {samples} loops came back",
        latencies.len()
    );
    let missed = missed(&latencies, samples);
    Ok(Summary {
        missed,
        ..summarise(&mut latencies)
    })
}

/// Missed periods of a loop run: answers later than one period, and loops never answered.
fn missed(latencies_us: &[f64], loops: usize) -> usize {
    let late = latencies_us
        .iter()
        .filter(|&&us| us > PERIOD.as_secs_f64() * 1e6)
        .count();
    late + loops.saturating_sub(latencies_us.len())
}

/// A transport for the comparison relays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// Unix domain datagram sockets.
    Uds,
    /// Zenoh pub/sub, peer mode on loopback.
    Zenoh,
    /// Bare iceoryx2 events (no payload).
    Event,
}

/// Processes killed on drop.
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Watching tools of a measurement: how many, and how they learn of samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchers {
    /// How many.
    pub count: usize,
    /// Woken per sample (a listener each, as `reckon echo --wake`); else readers drained on a
    /// 20 ms timer, as the tools by default.
    pub wake: bool,
}

impl Watchers {
    /// None.
    pub const NONE: Watchers = Watchers {
        count: 0,
        wake: false,
    };

    /// `count` tools as they watch by default (drained on a timer).
    pub fn polled(count: usize) -> Self {
        Watchers { count, wake: false }
    }

    /// `count` tools woken per sample.
    pub fn woken(count: usize) -> Self {
        Watchers { count, wake: true }
    }

    /// For tables.
    pub fn label(self) -> String {
        match (self.count, self.wake) {
            (0, _) => "none".into(),
            (n, false) => format!("{n} drained every 20 ms (the tools' default)"),
            (n, true) => format!("{n} woken per sample (`--wake`)"),
        }
    }
}

/// Spawned tools that subscribe to every topic and drain it (like `reckon echo`, without
/// printing): the "extra subscribers" of the cost-growth figures.
pub fn spawn_watchers(bin: &Path, prefix: &str, watchers: Watchers) -> anyhow::Result<Vec<Child>> {
    (0..watchers.count)
        .map(|_| {
            let mut command = Command::new(bin);
            command.arg("watch");
            if watchers.wake {
                command.arg("--wake");
            }
            command
                .env("RECKON_PREFIX", prefix)
                .env("RUST_LOG", "warn")
                .spawn()
                .context("spawning a watcher")
        })
        .collect()
}

/// `topic` as a watching tool opens it: waiting (up to 10 s) for the stack to create it.
fn open_watched<T: reckon_ipc_types::Sample>(
    node: &IpcNode,
    topic: &'static reckon_ipc_types::Topic,
    wake: bool,
) -> anyhow::Result<reckon_kit::topic::Watcher<T>> {
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        match reckon_kit::topic::Watcher::open_existing(
            node,
            topic,
            SubscriberOptions::LATEST,
            wake,
        ) {
            Ok(watcher) => return Ok(watcher),
            Err(_) if Instant::now() < end => std::thread::sleep(Duration::from_millis(50)),
            Err(error) => return Err(error),
        }
    }
}

/// The body of `reckon-bench watch`: every sensor, pose and command topic, drained on a 20 ms
/// timer (readers, no listener), or with `wake` on every sample (a listener per topic).
pub fn watch(wake: bool) -> anyhow::Result<()> {
    let prefix = Prefix::new(
        &std::env::var("RECKON_PREFIX").unwrap_or_else(|_| reckon_kit::node::DEFAULT_PREFIX.into()),
    )?;
    let node = IpcNode::new(&prefix, "bench-watcher")?;
    let sensors = open_watched::<Create2Sensors>(&node, registry::CREATE2_SENSORS, wake)?;
    let dead_reckoning = open_watched::<Pose>(&node, registry::DEAD_RECKONING, wake)?;
    let fused = open_watched::<Pose>(&node, registry::FUSED_POSE, wake)?;
    let wheels = open_watched::<WheelSpeedCommand>(&node, registry::WHEEL_SPEEDS, wake)?;
    let compass =
        open_watched::<reckon_ipc_types::Compass>(&node, registry::COMPASS_HEADING, wake)?;
    let waitset = reckon_kit::node::waitset()?;
    let mut guards = Vec::new();
    for listener in [
        sensors.listener(),
        dead_reckoning.listener(),
        fused.listener(),
        wheels.listener(),
        compass.listener(),
    ]
    .into_iter()
    .flatten()
    {
        guards.push(
            waitset
                .attach_notification(listener)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?,
        );
    }
    // Readers (no listeners): drained on a timer.
    let _timer = if wake {
        None
    } else {
        Some(
            waitset
                .attach_interval(reckon_kit::topic::WATCH_PERIOD)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?,
        )
    };
    let result = waitset.wait_and_process(|_| {
        let _ = sensors.drain(|s| {
            std::hint::black_box(s);
        });
        let _ = dead_reckoning.drain(|s| {
            std::hint::black_box(s);
        });
        let _ = fused.drain(|s| {
            std::hint::black_box(s);
        });
        let _ = wheels.drain(|s| {
            std::hint::black_box(s);
        });
        let _ = compass.drain(|s| {
            std::hint::black_box(s);
        });
        CallbackProgression::Continue
    });
    drop(guards);
    result.map(|_| ()).map_err(|e| anyhow::anyhow!("{e:?}"))
}

/// The real processes of one loop measurement under a prefix of their own: the serial driver
/// on `port` (if given), the estimator, the controller and `watchers` watching tools. Dropped
/// (declare it before the nodes that use its prefix), it stops them and removes the prefix's
/// files and its run dir.
struct LoopRun {
    prefix: String,
    run_dir: PathBuf,
    children: Children,
}

impl LoopRun {
    fn start(
        bin_dir: &Path,
        tag: &str,
        watchers: Watchers,
        port: Option<&Path>,
    ) -> anyhow::Result<Self> {
        // Short: iceoryx2 puts the prefix into socket paths under the run dir.
        let prefix = format!(
            "b{tag}{}_{}{}_",
            std::process::id(),
            watchers.count,
            if watchers.wake { "w" } else { "" }
        );
        let run_dir = Prefix::new(&prefix)?.ensure_runtime_dir()?;
        let mut run = Self {
            prefix,
            run_dir,
            children: Children(Vec::new()),
        };
        let checkpoint = run.run_dir.join("odometry.checkpoint");
        let checkpoint = checkpoint.to_string_lossy();
        let mut services: Vec<(&str, Vec<&str>)> = Vec::new();
        let port_text = port.map(|p| p.to_string_lossy().to_string());
        if let Some(port) = &port_text {
            services.push(("reckon-serial-driver", vec!["--port", port]));
        }
        services.push(("reckon-odometry", vec!["--checkpoint", &checkpoint]));
        services.push(("reckon-heading-controller", vec!["--stale-pose-ms", "100"]));
        for (name, args) in services {
            let priority = match name {
                "reckon-serial-driver" => 40,
                "reckon-odometry" => 39,
                _ => 38,
            };
            run.children.0.push(
                realtime(&mut Command::new(bin_dir.join(name)), priority)
                    .args(args)
                    .env("RECKON_PREFIX", &run.prefix)
                    .env("RUST_LOG", "warn")
                    .spawn()
                    .with_context(|| format!("starting {name} (build the workspace first)"))?,
            );
        }
        let tools = spawn_watchers(&std::env::current_exe()?, &run.prefix, watchers)?;
        run.children.0.extend(tools);
        Ok(run)
    }

    /// The pids of the robot's processes (not the watchers).
    fn service_pids(&self, services: usize) -> Vec<u32> {
        self.children
            .0
            .iter()
            .take(services)
            .map(Child::id)
            .collect()
    }
}

impl Drop for LoopRun {
    fn drop(&mut self) {
        self.children.0.iter_mut().for_each(|c| {
            let _ = c.kill();
            let _ = c.wait();
        });
        reckon_kit::node::remove_prefix_files(&self.prefix);
        let _ = std::fs::remove_dir_all(&self.run_dir);
    }
}

fn hold_setpoint(setpoints: &mut TopicPublisher<HeadingSetpoint>) -> anyhow::Result<()> {
    let now = monotonic_ns();
    setpoints.publish(
        HeadingSetpoint {
            yaw_rad: 0.3,
            speed_mm_s: 100.0,
            deadline_ns: now + 1_000_000_000,
            mode: setpoint_mode::HOLD_HEADING,
            ..HeadingSetpoint::default()
        },
        now,
    )?;
    Ok(())
}

/// reckon's loop from the last byte of a sensor frame on the pty to the Drive Direct command
/// written back, through the real driver, estimator and controller. `watchers` extra tools
/// subscribe to every topic meanwhile. Returns the latencies [µs] and the CPU [% of one core]
/// of the three services.
pub fn reckon_serial_loop(
    bin_dir: &Path,
    samples: usize,
    watchers: Watchers,
) -> anyhow::Result<(Summary, f64)> {
    let (pair, slave_path) = crate::serial::robot_pty()?;
    let run = LoopRun::start(bin_dir, "loop", watchers, Some(&slave_path))?;
    let node = IpcNode::new(&Prefix::new(&run.prefix)?, "bench")?;
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    std::thread::sleep(Duration::from_millis(800));
    let mut buffer = [0u8; 4096];
    let poll_read = |buffer: &mut [u8], timeout_ms: u16| -> anyhow::Result<usize> {
        let mut fds = [nix::poll::PollFd::new(
            pair.master.as_fd(),
            nix::poll::PollFlags::POLLIN,
        )];
        if nix::poll::poll(&mut fds, timeout_ms)? == 0 {
            return Ok(0);
        }
        Ok(nix::unistd::read(&pair.master, buffer)?)
    };
    // Drain what the driver wrote at start (Start, Safe, Stream).
    while poll_read(&mut buffer, 50)? > 0 {}
    let pids = run.service_pids(3);
    let cpu_before: Vec<f64> = pids
        .iter()
        .filter_map(|p| reckon_kit::procfs::cpu_seconds(*p))
        .collect();
    let started = Instant::now();
    let mut latencies = Vec::with_capacity(samples);
    let warmup = 100;
    let mut next_setpoint = Instant::now();
    for index in 0..(samples + warmup) as u32 {
        if Instant::now() >= next_setpoint {
            hold_setpoint(&mut setpoints)?;
            next_setpoint = Instant::now() + Duration::from_millis(100);
        }
        // The wheels turn a little every frame, as when driving slowly.
        let counts = ((index + 1).wrapping_mul(3) & 0xFFFF) as u16;
        let bytes = crate::serial::stream_frame(counts, counts);
        let (head, last) = bytes.split_at(bytes.len() - 1);
        nix::unistd::write(&pair.master, head)?;
        std::thread::sleep(Duration::from_micros(300));
        let sent = monotonic_ns();
        nix::unistd::write(&pair.master, last)?;
        // Wait for the Drive Direct (opcode 145) the controller's command makes.
        let deadline = Instant::now() + Duration::from_millis(50);
        let mut seen = false;
        while !seen && Instant::now() < deadline {
            let n = poll_read(&mut buffer, 50)?;
            if buffer[..n].contains(&oi::opcode::DRIVE_DIRECT) {
                seen = true;
                if index as usize >= warmup {
                    latencies.push((monotonic_ns() - sent) as f64 / 1e3);
                }
            }
        }
        std::thread::sleep(PERIOD.saturating_sub(Duration::from_micros(300)));
    }
    let elapsed = started.elapsed().as_secs_f64();
    let cpu_after: Vec<f64> = pids
        .iter()
        .filter_map(|p| reckon_kit::procfs::cpu_seconds(*p))
        .collect();
    let cpu = (cpu_after.iter().sum::<f64>() - cpu_before.iter().sum::<f64>()) / elapsed * 100.0;
    drop(setpoints);
    drop(node);
    drop(run);
    anyhow::ensure!(
        latencies.len() > samples / 2,
        "only {} of {samples} loops came back",
        latencies.len()
    );
    Ok((summarise(&mut latencies), cpu))
}

/// reckon's three hops without the serial ends: this process publishes `create2/sensors`
/// (as the driver would), the real estimator and controller run, and this process's WaitSet
/// wakes on `control/wheel_speeds`.
pub fn reckon_three_hops(
    bin_dir: &Path,
    samples: usize,
    watchers: Watchers,
) -> anyhow::Result<Summary> {
    loop_summary(
        reckon_three_hops_turns(bin_dir, Turns::All(samples), watchers)?,
        samples,
    )
}

/// [`reckon_three_hops`]' loops as `turns` say.
fn reckon_three_hops_turns(
    bin_dir: &Path,
    turns: Turns,
    watchers: Watchers,
) -> anyhow::Result<Vec<f64>> {
    let run = LoopRun::start(bin_dir, "hops", watchers, None)?;
    let _driver = ThisThreadRealtime::raise(40)?;
    let node = IpcNode::new(&Prefix::new(&run.prefix)?, "bench")?;
    let mut sensors = TopicPublisher::<Create2Sensors>::new(&node, registry::CREATE2_SENSORS)?;
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    let wheels = TopicSubscriber::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions {
            buffer_size: 16,
            history: 0,
        },
    )?;
    // The compass driver's topic, as the stack has it (its publisher makes the event service
    // that a watcher woken per sample listens on); nothing is sent on it, the estimator runs
    // on the encoders.
    let _compass =
        TopicPublisher::<reckon_ipc_types::Compass>::new(&node, registry::COMPASS_HEADING)?;
    std::thread::sleep(Duration::from_millis(800));
    // The driver's command thread waits this way too.
    let mut waiter = reckon_kit::Waiter::new()?;
    let commands = waiter.attach_deadline(wheels.listener(), Duration::from_millis(50))?;
    let mut next_setpoint = Instant::now();
    let mut sample = Create2Sensors {
        link_state: link_state::UP,
        battery_voltage_mv: 16000,
        oi_mode: 2,
        ..Create2Sensors::default()
    };
    let mut index = 0u64;
    let latencies = turns.run(|| {
        if Instant::now() >= next_setpoint {
            hold_setpoint(&mut setpoints)?;
            next_setpoint = Instant::now() + Duration::from_millis(100);
        }
        let _ = wheels.drain(|_| {});
        index += 1;
        sample.left_encoder_counts = (index * 3) as u16;
        sample.right_encoder_counts = (index * 3) as u16;
        let sent = monotonic_ns();
        sample.header.acquired_ns = sent;
        sensors.publish(sample, sent)?;
        let mut latency = None;
        let mut timed_out = false;
        while latency.is_none() && !timed_out {
            let woken = match waiter.wait(Duration::from_secs(1))? {
                reckon_kit::Wait::Woken(woken) => woken,
                reckon_kit::Wait::Stop => anyhow::bail!("interrupted"),
            };
            timed_out = woken.missed(commands);
            if woken.by(commands) {
                let received = monotonic_ns();
                let mut got = false;
                let _ = wheels.drain(|_| got = true);
                if got {
                    latency = Some((received - sent) as f64 / 1e3);
                }
            }
        }
        std::thread::sleep(PERIOD);
        Ok(latency)
    });
    drop(waiter);
    drop((sensors, setpoints, wheels));
    drop(node);
    drop(run);
    latencies
}

/// Where relay `hop` (1 or 2) of a run reads and writes.
#[derive(Debug, Clone, clap::Args)]
pub struct RelayArgs {
    /// The transport.
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// Which relay: 1 (sensors → pose) or 2 (pose → wheel command).
    #[arg(long)]
    pub hop: usize,
    /// A directory (sockets) or a name (iceoryx2 prefix, Zenoh key root) of the run.
    #[arg(long)]
    pub run: String,
    /// Zenoh: the first TCP port of the run (source, relay 1, relay 2 listen on it, +1, +2).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
}

/// The body of `reckon-bench relay`: forward every message of hop `hop` to hop `hop + 1`.
pub fn relay(args: &RelayArgs) -> anyhow::Result<()> {
    let mut ends = hops::open(
        args.transport,
        &args.run,
        args.port,
        Position::Relay(args.hop),
        HOP_BYTES[args.hop],
    )?;
    loop {
        match ends.inbox.recv(Duration::from_secs(3600))? {
            Got::Index(index) => ends.outbox.send(index)?,
            Got::Wake => ends.outbox.send(0)?,
            Got::Nothing => {}
        }
    }
}

/// The three hops over `transport`, as `turns` say: this process sends hop 0 and receives
/// hop 3 [µs].
fn three_hops_turns(transport: Transport, turns: Turns) -> anyhow::Result<Vec<f64>> {
    let run_name = format!("brelay{}_{:?}_", std::process::id(), transport).to_lowercase();
    let run_dir = std::env::temp_dir().join(&run_name);
    std::fs::create_dir_all(&run_dir)?;
    let run = match transport {
        Transport::Uds => run_dir.display().to_string(),
        _ => run_name.clone(),
    };
    // Zenoh ports: a block of three from the pid, away from the well-known 7447.
    let port = 20_000 + (std::process::id() % 10_000) as u16 * 3;
    let exe = std::env::current_exe()?;
    let _source = ThisThreadRealtime::raise(40)?;
    let spawn = |hop: usize| {
        realtime(&mut Command::new(&exe), 40 - hop as i32)
            .args(["relay", "--transport"])
            .arg(format!("{transport:?}").to_lowercase())
            .args(["--hop", &hop.to_string(), "--run", &run])
            .args(["--port", &port.to_string()])
            .env("RUST_LOG", "warn")
            .spawn()
            .context("spawning a relay")
    };
    let result = (|| -> anyhow::Result<Vec<f64>> {
        let mut ends = hops::open(transport, &run, port, Position::Source, HOP_BYTES[0])?;
        let _children = Children(vec![spawn(1)?, spawn(2)?]);
        ends.wait_until_connected(Duration::from_secs(20))?;
        let mut index = 0u64;
        turns.run(|| {
            index += 1;
            let sent = monotonic_ns();
            ends.outbox.send(index)?;
            // This loop's answer (or an event's wake-up); a late one of an earlier loop is
            // skipped.
            let mut latency = None;
            loop {
                match ends.inbox.recv(Duration::from_millis(100))? {
                    Got::Index(answer) if answer != index => continue,
                    Got::Index(_) | Got::Wake => {
                        latency = Some((monotonic_ns() - sent) as f64 / 1e3);
                    }
                    Got::Nothing => {}
                }
                break;
            }
            std::thread::sleep(PERIOD);
            Ok(latency)
        })
    })();
    if transport == Transport::Event {
        reckon_kit::node::remove_stack_files(&run);
    }
    let _ = std::fs::remove_dir_all(&run_dir);
    result
}

/// reckon's three hops and the three comparison pipelines, idle, interleaved: all four set up
/// at once (each waits, blocked, while not measuring), then `blocks` rounds in which each runs
/// `samples / blocks` loops in turn (after [`BLOCK_WARMUP`] uncounted ones), so that the
/// machine's drift over the minutes of the run falls on all of them alike. In the order
/// reckon, UDS, Zenoh, bare events.
pub fn interleaved(bin_dir: &Path, samples: usize, blocks: usize) -> anyhow::Result<[Summary; 4]> {
    let blocks = blocks.clamp(1, samples.max(1));
    std::thread::scope(|scope| {
        let mut pipelines = Vec::new();
        for which in 0..4 {
            let (ask, asked) = mpsc::channel::<usize>();
            let (answer, answers) = mpsc::channel::<Vec<f64>>();
            let turns = Turns::Blocks { ask: asked, answer };
            let thread = scope.spawn(move || match which {
                0 => reckon_three_hops_turns(bin_dir, turns, Watchers::NONE),
                1 => three_hops_turns(Transport::Uds, turns),
                2 => three_hops_turns(Transport::Zenoh, turns),
                _ => three_hops_turns(Transport::Event, turns),
            });
            pipelines.push((ask, answers, thread, Vec::with_capacity(samples)));
        }
        let mut failure = None;
        // Every pipeline set up and warmed up, then the rounds.
        for (_, answers, _, _) in &pipelines {
            if answers.recv().is_err() {
                failure = Some(anyhow::anyhow!("a pipeline failed to start"));
            }
        }
        for round in 0..blocks {
            if failure.is_some() {
                break;
            }
            let loops = samples / blocks + usize::from(round < samples % blocks);
            for (ask, answers, _, latencies) in &mut pipelines {
                match ask.send(loops).ok().and_then(|_| answers.recv().ok()) {
                    Some(block) => latencies.extend(block),
                    None => failure = Some(anyhow::anyhow!("a pipeline stopped mid-run")),
                }
            }
        }
        let mut summaries = Vec::new();
        for (ask, _, thread, latencies) in pipelines {
            drop(ask);
            let ended = thread
                .join()
                .map_err(|_| anyhow::anyhow!("a pipeline's thread panicked"))?;
            // The pipeline's own error says more than "stopped".
            ended?;
            summaries.push(loop_summary(latencies, samples)?);
        }
        if let Some(error) = failure {
            return Err(error);
        }
        summaries
            .try_into()
            .map_err(|_| anyhow::anyhow!("four pipelines"))
    })
}

fn ratio(a: f64, b: f64) -> String {
    format!("{:.2}×", a / b)
}

/// Rounds of the interleaved comparison of [`loop_report`].
const LOOP_BLOCKS: usize = 10;

/// The Markdown section of the loop-latency comparison.
pub fn loop_report(bin_dir: &Path, samples: usize) -> anyhow::Result<String> {
    eprintln!("  reckon: serial to serial through the driver, estimator and controller");
    let (serial_loop, services_cpu) = reckon_serial_loop(bin_dir, samples, Watchers::NONE)?;
    eprintln!(
        "  reckon's three hops, Unix domain sockets, Zenoh and bare iceoryx2 events, interleaved in {LOOP_BLOCKS} rounds"
    );
    let [reckon, uds, zenoh, floor] = interleaved(bin_dir, samples, LOOP_BLOCKS)?;
    let header = "| pipeline (three hops: sensors → pose → wheel command) | n | median | p99 | p99.9 | max |\n|---|---|---|---|---|---|";
    let zenoh_row = zenoh.row("(b) Zenoh pub/sub, peer mode, TCP on loopback", "µs");
    let vs = |other: &Summary, name: &str| {
        format!(
            "| reckon ÷ {name} | {} | {} | {} |",
            ratio(reckon.median, other.median),
            ratio(reckon.p99, other.p99),
            ratio(reckon.p999, other.p999)
        )
    };
    let zenoh_ratio = vs(&zenoh, "(b) Zenoh");
    Ok(format!(
        "{header}\n{}\n{}\n{}\n{zenoh_row}\n{}\n\n\
| ratio (below 1 = reckon faster) | median | p99 | p99.9 |\n|---|---|---|---|\n{}\n{zenoh_ratio}\n{}\n\n\
Per hop: reckon {:.1} µs median, the iceoryx2 event floor {:.1} µs (target: within 1.5×; \
reckon's hop also carries the sample through shared memory and runs the estimator or the controller). \
The driver, estimator and controller used {services_cpu:.2} % of one core together during the serial loop \
(a frame every 15 ms). The four three-hop pipelines ran interleaved, all set up at once: {LOOP_BLOCKS} rounds \
in which each ran a block of {} loops in turn (after {BLOCK_WARMUP} uncounted ones), so that the machine's \
drift during the run falls on all of them alike; the serial loop ran before them.",
        serial_loop.row(
            "reckon, serial to serial: frame's last byte on the pty → Drive Direct back on the pty (real driver, estimator, controller)",
            "µs"
        ),
        reckon.row(
            "reckon, three hops: `create2/sensors` published → `control/wheel_speeds` received (real estimator and controller)",
            "µs"
        ),
        uds.row("(a) Unix domain datagram sockets, blocking relays", "µs"),
        floor.row("(c) bare iceoryx2 events, blocking listeners (floor, no payload)", "µs"),
        vs(&uds, "(a) UDS"),
        vs(&floor, "(c) iceoryx2 events"),
        reckon.median / 3.0,
        floor.median / 3.0,
        samples / LOOP_BLOCKS,
    ))
}

/// The Markdown section of `loop --load cpu`: every pipeline idle, with a CPU hog on every core
/// at normal priority, and with the hog while the pipeline runs at realtime priorities.
pub fn loaded_report(bin_dir: &Path, samples: usize) -> anyhow::Result<String> {
    let mut rows = Vec::new();
    for (condition, hog, rt) in [
        ("idle", false, false),
        ("CPU hog on every core", true, false),
        ("CPU hog on every core, pipeline at SCHED_FIFO", true, true),
    ] {
        REALTIME.store(rt, std::sync::atomic::Ordering::Relaxed);
        let _hogs = if hog { Some(start_hogs()?) } else { None };
        eprintln!("  {condition}: the four pipelines, interleaved in {LOOP_BLOCKS} rounds");
        let [reckon, uds, zenoh, events] = interleaved(bin_dir, samples, LOOP_BLOCKS)?;
        let results = [
            ("reckon, three hops (real estimator and controller)", reckon),
            ("(a) Unix domain datagram sockets", uds),
            ("(b) Zenoh, peer mode, TCP loopback", zenoh),
            ("(c) bare iceoryx2 events", events),
        ];
        for (name, s) in results {
            rows.push(format!(
                "| {name} | {condition} | {} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {} |",
                s.count, s.median, s.p99, s.p999, s.max, s.missed
            ));
        }
    }
    REALTIME.store(false, std::sync::atomic::Ordering::Relaxed);
    Ok(format!(
        "| pipeline, three hops | condition | n | p50 | p99 | p99.9 | max | missed periods |\n\
|---|---|---|---|---|---|---|---|\n{}\n\n\
The hog is one busy process per core at normal priority. A missed period is a loop whose answer \
came after the next sensor frame was due (15 ms), or never. At SCHED_FIFO the services run at the \
shipped priorities (driver 40, estimator 39, controller 38; this process plays the driver's ends \
at 40) and the comparison relays at the same priorities by hop. In each condition the four \
pipelines ran interleaved: {LOOP_BLOCKS} rounds of a block of {} loops each, in turn.",
        rows.join("\n"),
        samples / LOOP_BLOCKS
    ))
}

/// `reckon-bench watchers`: the three-hop loop with no watching tool, with 16 drained on their
/// timers (the tools' default) and with 16 woken per sample (`--wake`), in one invocation.
pub fn watchers_report(bin_dir: &Path, samples: usize) -> anyhow::Result<String> {
    let mut rows = vec![
        "| watching tools | loop p50 | p99 | p99.9 | p50 vs none |".to_string(),
        "|---|---|---|---|---|".to_string(),
    ];
    let mut none_median = f64::NAN;
    for watchers in [Watchers::NONE, Watchers::polled(16), Watchers::woken(16)] {
        eprintln!("  watchers: {}", watchers.label());
        let summary = reckon_three_hops(bin_dir, samples, watchers)?;
        if watchers.count == 0 {
            none_median = summary.median;
        }
        rows.push(format!(
            "| {} | {:.1} µs | {:.1} µs | {:.1} µs | {:.2}× |",
            watchers.label(),
            summary.median,
            summary.p99,
            summary.p999,
            summary.median / none_median
        ));
    }
    Ok(format!(
        "The three-hop loop (sensors published → wheel command received, the real estimator and \
controller at their shipped FIFO priorities), {samples} loops per row, with `reckon-bench watch` \
processes each on every sensor, pose and command topic. By default a watching tool (`reckon \
echo`, `hz`, `top`, the logger, the live view, the bridge's downsampled topics) registers no \
listener and drains on its own timer, so the publishers wake only the services that act on a \
sample; `--wake` is the old way, a listener per topic per tool.\n\n{}",
        rows.join("\n")
    ))
}
