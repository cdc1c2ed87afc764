//! `reckon-bench`: reckon's benchmarks. Each prints a Markdown section; `all` writes
//! BENCHMARKS.md with the machine, the method and every figure.

mod accuracy;
mod bridge;
mod calibration;
mod control;
mod cost;
mod daemon;
mod foxglove;
mod hops;
mod logging;
mod pipeline;
mod rig;
mod serial;
mod stats;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// Run reckon's benchmarks (build with --release first: they start the real binaries).
///
/// Example: cargo run --release -p reckon-bench -- all --write BENCHMARKS.md
#[derive(Debug, Parser)]
#[command(name = "reckon-bench")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Estimator accuracy on the paper's Table I runs (offline, deterministic).
    Accuracy,
    /// Heading controller: Test 1 open vs closed loop, 90° step turn (offline).
    Controller,
    /// Odometry calibration: UMBmark before/after, Table I on dead reckoning alone, a 360°
    /// spin, the EKF's online estimation of E_d and E_b (offline, deterministic).
    Calibration,
    /// Logger throughput, CPU at the stack's rate, file size per hour.
    Logger,
    /// OI stream decoder throughput.
    Decoder,
    /// Serial driver latency: frame's last byte on the pty → published sample.
    SerialLatency {
        /// Frames to time.
        #[arg(long, default_value_t = 2000)]
        frames: u32,
    },
    /// reckond restart latency (SIGKILL → replacement ready) and idle CPU.
    Restart {
        /// Kills to time.
        #[arg(long, default_value_t = 100)]
        kills: usize,
        /// Seconds of idle stack to measure CPU over.
        #[arg(long, default_value_t = 10.0)]
        idle_s: f64,
    },
    /// Control-loop latency: reckon's three hops against Unix sockets, Zenoh and bare
    /// iceoryx2 events.
    ///
    /// With `--load cpu`, every pipeline also runs with a CPU hog on every core (normal
    /// priority), once at normal priority and once at the realtime priorities the shipped
    /// configuration gives reckon's services (the comparison relays get the same).
    Loop {
        /// Loops to time per pipeline.
        #[arg(long, default_value_t = 2000)]
        samples: usize,
        /// `cpu`: also run loaded (see above).
        #[arg(long, value_enum)]
        load: Option<pipeline::Load>,
        /// With `--load`: only the idle/loaded table (its idle rows are the comparison
        /// without load), not the side-by-side table with the serial ends first.
        #[arg(long, requires = "load")]
        loaded_only: bool,
    },
    /// CPU and memory of the whole stack, growth with watching tools, the logger at 10×.
    Cost {
        /// Seconds of the whole-stack measurement (the others take half).
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        /// Loops to time per watcher count (half this).
        #[arg(long, default_value_t = 2000)]
        samples: usize,
        /// Only the whole stack's table (`--seconds` long), not the watchers and the logger.
        #[arg(long)]
        stack_only: bool,
    },
    /// The Zenoh bridge: publish → ground-station latency and the robot-side CPU of bridging.
    Bridge {
        /// Seconds of each of the three runs.
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
    },
    /// The Foxglove live view: its CPU and memory with 0, 1 and 4 viewers (needs Node.js
    /// and tests/node's packages).
    Foxglove {
        /// Seconds of each of the four runs.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
    },
    /// (internal) A relay of the loop comparison.
    #[command(hide = true)]
    Relay(pipeline::RelayArgs),
    /// The loop with 16 watching tools drained on timers (the default) and woken per sample.
    Watchers {
        /// Loops to time per row.
        #[arg(long, default_value_t = 2000)]
        samples: usize,
    },
    /// (internal) A tool that subscribes to every topic and drains it.
    #[command(hide = true)]
    Watch {
        /// Wake on every sample instead of a 20 ms timer.
        #[arg(long)]
        wake: bool,
    },
    /// (internal) Spins one core until killed (the CPU hog of `loop --load cpu`).
    #[command(hide = true)]
    Hog,
    /// Every benchmark but the soak; writes one Markdown report of this run (about 20 minutes).
    ///
    /// BENCHMARKS.md is the curated record (before/after tables, the soak, figures with their
    /// dates): copy from this report into it rather than write over it.
    All {
        /// Where to write the report.
        #[arg(long, default_value = "target/benchmarks.md")]
        write: PathBuf,
    },
}

fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("target/release"))
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    format!("{cpu}, {cores} cores, Linux {}", kernel.trim())
}

/// The benchmarks' stacks keep their runtime dirs on tmpfs, as the robot does (`/run/reckon`):
/// in a disk-backed /tmp, iceoryx2's fsyncs add about 10 ms to every restart. Without an
/// `XDG_RUNTIME_DIR` (root, CI), the bench runs itself again with a private one in /dev/shm
/// (tmpfs everywhere; /run is a disk directory on some machines, this VM among them). The
/// name is short: iceoryx2 puts the prefix into socket paths under it.
fn run_on_tmpfs() -> anyhow::Result<()> {
    use std::os::unix::process::CommandExt;
    let set = |name: &str| std::env::var_os(name).is_some_and(|v| !v.is_empty());
    if set("XDG_RUNTIME_DIR")
        || set(reckon_kit::paths::RUN_DIR_ENV)
        || !nix::unistd::geteuid().is_root()
    {
        return Ok(());
    }
    let dir = std::path::Path::new("/dev/shm/rkb");
    reckon_kit::paths::ensure_private_dir(dir, false)?;
    let error = std::process::Command::new(std::env::current_exe()?)
        .args(std::env::args_os().skip(1))
        .env("XDG_RUNTIME_DIR", dir)
        .exec();
    Err(anyhow::anyhow!(
        "re-running with XDG_RUNTIME_DIR={}: {error}",
        dir.display()
    ))
}

fn main() -> anyhow::Result<()> {
    reckon_kit::paths::restrict_umask();
    let args = Args::parse();
    run_on_tmpfs()?;
    match args.command {
        Command::Accuracy => {
            let (table, met) = accuracy::report();
            println!(
                "{table}\n\nTargets (EKF ≤ 1 % of distance, heading RMS ≤ 3°) met on every run: {met}"
            );
            let (step_ns, compass_ns) = accuracy::step_time_ns();
            println!("estimator step {step_ns:.0} ns, compass update {compass_ns:.0} ns (medians)");
        }
        Command::Controller => println!("{}", control::report()),
        Command::Calibration => {
            let (section, met) = calibration::report();
            println!("{section}\ntargets met: {met}");
        }
        Command::Logger => println!("{}", logging::report(&bin_dir())?),
        Command::Decoder => println!("{}", serial::decoder_throughput()),
        Command::SerialLatency { frames } => {
            println!("{}", serial::driver_latency(&bin_dir(), frames)?)
        }
        Command::Restart { kills, idle_s } => {
            println!("{}", daemon::restart_latency(&bin_dir(), kills, idle_s)?)
        }
        Command::Loop {
            samples,
            load,
            loaded_only,
        } => {
            if !loaded_only {
                println!("{}", pipeline::loop_report(&bin_dir(), samples)?);
            }
            if load.is_some() {
                println!("\n{}", pipeline::loaded_report(&bin_dir(), samples)?);
            }
        }
        Command::Cost {
            seconds,
            samples,
            stack_only,
        } => {
            let report = if stack_only {
                cost::stack_report(&bin_dir(), seconds)?
            } else {
                cost::report(&bin_dir(), seconds, samples)?
            };
            println!("{report}")
        }
        Command::Bridge { seconds } => println!("{}", bridge::report(&bin_dir(), seconds)?),
        Command::Foxglove { seconds } => println!("{}", foxglove::report(&bin_dir(), seconds)?),
        Command::Relay(args) => pipeline::relay(&args)?,
        Command::Watch { wake } => pipeline::watch(wake)?,
        Command::Watchers { samples } => {
            println!("{}", pipeline::watchers_report(&bin_dir(), samples)?)
        }
        Command::Hog => pipeline::hog(),
        Command::All { write } => {
            let mut done = 0;
            let mut step = |what: &str| {
                done += 1;
                eprintln!("[{done}/10] {what}");
            };
            step("estimator accuracy, step time, heading controller, calibration");
            let (accuracy_table, accuracy_met) = accuracy::report();
            let (step_ns, compass_ns) = accuracy::step_time_ns();
            let controller = control::report();
            let (calibration, calibration_met) = calibration::report();
            step("decoder throughput");
            let decoder = serial::decoder_throughput();
            step("serial driver latency");
            let latency = serial::driver_latency(&bin_dir(), 2000)?;
            step("restart latency (100 kills) and idle CPU");
            let restart = daemon::restart_latency(&bin_dir(), 100, 10.0)?;
            step("logger throughput and CPU at the stack's rate (20 s)");
            let logger = logging::report(&bin_dir())?;
            step("control-loop latency: reckon, Unix sockets, Zenoh, iceoryx2 events");
            let pipeline = pipeline::loop_report(&bin_dir(), 2000)?;
            step(
                "the control loop idle and with a CPU hog on every core, at normal and FIFO priority",
            );
            let loaded = pipeline::loaded_report(&bin_dir(), 2000)?;
            step("the whole stack's CPU and memory, growth with watchers, logger at 10×");
            let cost = cost::report(&bin_dir(), 30.0, 2000)?;
            step("the Zenoh bridge: latency to a ground station, CPU of bridging");
            let bridge = bridge::report(&bin_dir(), 30.0)?;
            step("the Foxglove live view with 0, 1 and 4 viewers");
            let foxglove = foxglove::report(&bin_dir(), 20.0)?;
            let stamp = format!(
                "{} UTC",
                reckon_logger::files::utc_stamp(reckon_kit::clock::realtime_ns())
            );
            let report = format!(
                "# reckon benchmarks\n\nWritten by `cargo run --release -p reckon-bench -- all` on {}. \
Machine: {}. These machines are shared and noisy: figures vary between runs; tests never assert them.\n\n\
## Estimator accuracy: the paper's Table I runs\n\n\
`reckon-bench accuracy`: the simulator's physics and noise and the estimator core in one process, offline \
and deterministic (seeded; the seven runs take ~25 ms). Open-loop straight runs at the Table I speeds and \
times; conditions: wheel diameters ×1.003 / ×0.997 (the paper's drift), an effective wheelbase 3 % wide and a carpet \
pushing 1 mm per metre sideways (the EKF learns the first two online), 2 % wheel speed noise, 0.3 % slip, \
speed quantised in 28.5 mm/s steps (why actual > theoretical, as in the paper's Table II), Table III-like \
encoder glitches on 2 % of readings per wheel (40–600 counts, 30 % persistent), a 75 Hz compass with 2° \
noise and two EMI disturbances: 6 s of +30° with |B| +25 % (the field check) and 2.5 s of −20° with |B| +5 % \
(only the innovation gate). *paper* = Eqs. 5–8 as printed (per-step angle as heading, 0.5 s steps, \
300-count threshold holding the previous increment); *DR* = corrected dead reckoning with the glitch gates; \
*EKF* = the fused estimate. Errors are final position errors against the simulator's truth, in m and % of \
the actual distance. Targets: EKF ≤ 1 % and heading RMS ≤ 3° on every run — met: **{accuracy_met}**.\n\n\
{accuracy_table}\n\n\
## Estimator step\n\nOne sensor sample through the gates, dead reckoning and the EKF prediction: **{step_ns:.0} ns** \
(median of 200 batches of 10 000); one compass update: **{compass_ns:.0} ns** (target ≤ 5 µs). \
Criterion measures the same step with `cargo bench -p reckon-odometry` (not run by `all`).\n\n\
## Heading controller\n\n`reckon-bench controller`: the simulator's physics, the estimator (fed a 75 Hz compass \
with 2° noise) and the controller core in one loop, offline.\n\n{controller}\n\n\
## Odometry calibration: UMBmark and online estimation\n\n`reckon-bench calibration`. Targets met: **{calibration_met}**.\n\n{calibration}\n\n\
## OI stream decoder throughput\n\nThe driver's 22-packet stream frame (59 bytes), decoded in 64-byte reads by \
`StreamDecoder::expecting`, for 2 s per input.\n\n{decoder}\n\n\
## Serial driver latency\n\nThe benchmark plays the robot on a pty: it writes a stream frame, waits 0.3 ms, \
stamps CLOCK_MONOTONIC and writes the frame's last byte; `reckon-serial-driver` decodes it and publishes \
`create2/sensors`; the benchmark's WaitSet wakes on the sample. Frames every 5 ms.\n\n{latency}\n\n\
## Supervision: restart latency and idle CPU\n\n{restart}\n\n\
## MCAP logger\n\n`reckon-bench logger`.\n\n{logger}\n\n\
## Control-loop latency, side by side\n\n`reckon-bench loop`. reckon: the real \
serial driver, estimator and controller processes; the benchmark plays the robot on a pty, a frame every 15 ms. \
The comparison pipelines carry the same three hops between three processes (the benchmark as source and sink, \
two relays), each hop a message of the size of reckon's sample on it ({} / {} / {} bytes), a message every 15 ms; \
the first 100 of each are warm-up and not counted.\n\n{pipeline}\n\n\
## Control loop under load\n\n`reckon-bench loop --load cpu --loaded-only`.\n\n{loaded}\n\n\
## The whole stack's cost\n\n`reckon-bench cost`.\n\n{cost}\n\n\
## Zenoh bridge\n\n`reckon-bench bridge`.\n\n{bridge}\n\n\
## Foxglove live view\n\n`reckon-bench foxglove`.\n\n{foxglove}\n",
                stamp,
                machine(),
                pipeline::HOP_BYTES[0],
                pipeline::HOP_BYTES[1],
                pipeline::HOP_BYTES[2],
            );
            // The soak runs for half an hour or more: its last report is kept in docs/soak.md.
            let soak_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/soak.md");
            let soak = std::fs::read_to_string(soak_path).unwrap_or_else(|_| {
                "No soak report in docs/soak.md: run `reckon-soak --minutes 30 --report docs/soak.md`.\n".into()
            });
            let report = format!(
                "{report}\n## Soak\n\n`reckon-soak --minutes 32 --seed 7 --report docs/soak.md` (not re-run by `all`; \
the last report, copied from docs/soak.md). It ran while the machine was also building and benchmarking, so \
its latencies are pessimistic.\n\n{soak}"
            );
            // The staged release (tools/dist/dist.sh --report docs/release-size.md).
            let release_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/release-size.md");
            let release = std::fs::read_to_string(release_path).unwrap_or_else(|_| {
                "No report in docs/release-size.md: run `tools/dist/dist.sh --report docs/release-size.md`.\n".into()
            });
            let report = format!(
                "{report}\n## Release size\n\n`tools/dist/dist.sh --report docs/release-size.md` (not re-run by `all`).\n\n{release}"
            );
            if let Some(parent) = write.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent)
                    .map_err(|e| anyhow::anyhow!("creating {}: {e}", parent.display()))?;
            }
            std::fs::write(&write, report)
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", write.display()))?;
            eprintln!("wrote {}", write.display());
        }
    }
    Ok(())
}
