//! `reckon`: the command-line tool of the reckon robot runtime.

mod calibrate;
mod calibrate_odometry;
mod doctor;
mod fleet;
mod inspect;
mod log;
mod mission;
mod remote;
mod replay;
mod report;
mod send;
mod stack;
mod svg;
mod swarm;
mod top;
mod watch;

use clap::{Parser, Subcommand};
use reckon_kit::CommonArgs;

/// reckon: inspect and command a running reckon stack.
///
/// Every command attaches to the stack's iceoryx2 shared memory as a separate process.
/// `--prefix` (or RECKON_PREFIX) picks the stack; it may stand before or after the command.
#[derive(Debug, Parser)]
#[command(name = "reckon", version, propagate_version = true)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List every registered topic with its publishers and subscribers.
    ///
    /// Example: reckon list --json
    List(inspect::ListArgs),
    /// Print the samples of a topic as they arrive.
    ///
    /// Example: reckon echo odometry/fused --count 5 --json
    Echo(inspect::EchoArgs),
    /// Measure a topic's rate, period spread, jitter and sequence gaps.
    ///
    /// Example: reckon hz create2/sensors --window-s 10
    Hz(inspect::HzArgs),
    /// Publish samples on a topic from JSON (fields left out are zero).
    ///
    /// Example: reckon pub control/setpoint '{"mode":1,"yaw_rad":0.5,"speed_mm_s":100}' --rate 10
    Pub(inspect::PubArgs),
    /// Run the stack under the daemon in the foreground (the simulator stack by default);
    /// with --robots N, N simulated robots, each its own stack and bridge.
    ///
    /// Example: reckon up            (Ctrl-C stops everything)     |     reckon up --robots 3
    Up(stack::UpArgs),
    /// A live view: services (state, uptime, restarts, restart latency, CPU, RSS), topics
    /// (rate, age, gaps) and the robot (pose, heading, speed, battery, link). Read-only.
    ///
    /// Example: reckon top            (q quits; --once prints one frame as text)
    Top(top::TopArgs),
    /// A live table of every robot on the network (through their bridges): pose, heading,
    /// speed, battery, services up/failed, last seen; robots lost and recovered.
    ///
    /// Example: reckon swarm            (reckon swarm --json: JSON lines; --once: one table)
    Swarm(swarm::SwarmArgs),
    /// Show every supervised service: state, pid, uptime, restarts, restart latency.
    ///
    /// Example: reckon status --json
    Status(stack::StatusArgs),
    /// Start a stopped or failed service (also ends a safe stop it caused).
    ///
    /// Example: reckon start heading-controller
    Start(stack::ServiceArgs),
    /// Stop a service; it stays stopped until `reckon start`.
    ///
    /// Example: reckon stop logger
    Stop(stack::ServiceArgs),
    /// Stop and start a service.
    ///
    /// Example: reckon restart odometry
    Restart(stack::ServiceArgs),
    /// Inject a fault into the running stack (processes through the daemon, links and
    /// sensors through the simulator); every injection is written to daemon/events.
    #[command(subcommand)]
    Fault(stack::FaultCommand),
    /// Drive: hold a heading at a speed for a time (a Table I run), or a UMBmark square.
    ///
    /// Example: reckon drive --heading 0 --speed 75 --time 65     |     reckon drive --square 1 --ccw
    Drive(mission::DriveArgs),
    /// Turn in place to a heading.
    ///
    /// Example: reckon turn --to 90
    Turn(mission::TurnArgs),
    /// Run a scripted mission.
    #[command(subcommand)]
    Mission(mission::MissionCommand),
    /// Calibrate a sensor on the running stack.
    #[command(subcommand)]
    Calibrate(calibrate::CalibrateCommand),
    /// Check the installation: binaries built alike (sample layout, iceoryx2 version), stale
    /// shared memory of dead processes under the prefix (offers to remove it), the configuration.
    ///
    /// Example: reckon doctor --config config/robot.toml
    Doctor(doctor::DoctorArgs),
    /// Replay a recording: through the estimator in lock-step, checking its outputs bit for
    /// bit, or republished on the topics at its recorded pace.
    ///
    /// Example: reckon replay run.mcap --through odometry --check     |     reckon replay run.mcap --publish --rate 2 --prefix replay_
    Replay(replay::ReplayArgs),
    /// The paper's analysis of a recorded run: Table II (actual, theoretical, measured
    /// distance), the trajectory (Fig. 3), the regression with R² (Fig. 4), the rejected
    /// glitches (Table III), the heading error; SVG and PNG plots and a Markdown summary.
    ///
    /// Example: reckon report /tmp/reckon-reckon_/mcap/*.mcap --out report
    Report(report::ReportArgs),
    /// Look into MCAP recordings.
    #[command(subcommand)]
    Log(log::LogCommand),
    /// The fleet's identities: a certificate authority, a key and certificate per robot and
    /// station (mutual TLS between them), and the access rules made from them.
    ///
    /// Example: reckon fleet init ./fleet; reckon fleet issue robot robot1 --fleet ./fleet
    #[command(subcommand)]
    Fleet(fleet::FleetCommand),
    /// Stop every service and the daemon (or, without a daemon under the prefix, every robot
    /// of a `reckon up --robots N`).
    ///
    /// Example: reckon down
    Down(stack::DownArgs),
}

fn main() {
    reckon_kit::build_info::answer_query();
    reckon_kit::paths::restrict_umask();
    reckon_kit::logging::init();
    reckon_kit::cli::quiet_broken_pipe();
    let cli: Cli = reckon_kit::cli::parse_or_exit();
    let result = cli.common.prefix().and_then(|prefix| match cli.command {
        Command::List(args) => inspect::list(&prefix, &args),
        Command::Echo(args) => inspect::echo(&prefix, &args),
        Command::Pub(args) => inspect::publish(&prefix, &args),
        Command::Hz(args) => inspect::hz(&prefix, &args),
        Command::Up(args) => stack::up(&prefix, &args),
        Command::Top(args) => top::top(&prefix, &args),
        Command::Swarm(args) => swarm::swarm(&args),
        Command::Status(args) => stack::status(&prefix, &args),
        Command::Start(args) => stack::start(&prefix, &args),
        Command::Stop(args) => stack::stop(&prefix, &args),
        Command::Restart(args) => stack::restart(&prefix, &args),
        Command::Fault(command) => stack::fault(&prefix, &command),
        Command::Down(args) => stack::down(&prefix, &args),
        Command::Log(command) => log::log(&command),
        Command::Fleet(command) => fleet::fleet(&command),
        Command::Report(args) => report::report(&args),
        Command::Replay(args) => replay::replay_command(&prefix, &args),
        Command::Doctor(args) => doctor::doctor(&prefix, &args),
        Command::Calibrate(command) => calibrate::calibrate(&prefix, &command),
        Command::Drive(args) => mission::drive(&prefix, &args),
        Command::Turn(args) => mission::turn(&prefix, &args),
        Command::Mission(command) => mission::mission(&prefix, &command),
    });
    // This tool's nodes are gone: if it was the last process of a stack that ended meanwhile,
    // the stack's management segment goes too.
    if let Ok(prefix) = cli.common.prefix() {
        reckon_kit::node::remove_unused_management_segments(&prefix);
    }
    if let Err(error) = result {
        eprintln!("reckon: {error:#}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod hostile_numbers {
    //! Every numeric option of every subcommand, found by walking clap's command tree (new
    //! options are covered without a change here), set to values a careless or hostile caller
    //! might pass: each is refused with a one-line error and exit 2, never a panic.

    use super::Cli;
    use clap::{CommandFactory, Parser};
    use std::any::TypeId;

    const HOSTILE: [&str; 6] = ["nan", "inf", "-inf", "-1", "1e309", "99999999999999999999"];

    fn numeric(arg: &clap::Arg) -> bool {
        let id = arg.get_value_parser().type_id();
        [
            TypeId::of::<f64>(),
            TypeId::of::<f32>(),
            TypeId::of::<u64>(),
            TypeId::of::<u32>(),
            TypeId::of::<u16>(),
            TypeId::of::<u8>(),
            TypeId::of::<usize>(),
            TypeId::of::<i64>(),
            TypeId::of::<i32>(),
            TypeId::of::<i16>(),
            TypeId::of::<i8>(),
        ]
        .iter()
        .any(|t| id == *t)
    }

    /// Placeholders for a command's required positionals (a permitted value where the
    /// positional has a fixed set).
    fn positionals(command: &clap::Command) -> Vec<String> {
        command
            .get_positionals()
            .filter(|arg| arg.is_required_set())
            .map(|arg| {
                arg.get_possible_values()
                    .first()
                    .map_or_else(|| "odometry".to_string(), |v| v.get_name().to_string())
            })
            .collect()
    }

    /// The words after `command` that complete it: its positionals, then a first leaf below
    /// it if it needs a subcommand.
    fn completion(command: &clap::Command) -> Vec<String> {
        let mut words = positionals(command);
        if let Some(sub) = command.get_subcommands().find(|s| s.get_name() != "help") {
            words.push(sub.get_name().to_string());
            words.extend(completion(sub));
        }
        words
    }

    /// (argv without the value, option name) for every numeric option of the tree.
    fn cases(command: &clap::Command, path: &[String], out: &mut Vec<(Vec<String>, String)>) {
        for arg in command.get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            if arg.is_positional() || !numeric(arg) {
                continue;
            }
            let mut argv = path.to_vec();
            argv.extend(positionals(command));
            argv.push(format!("--{long}"));
            out.push((argv, long.to_string()));
        }
        for sub in command.get_subcommands() {
            if sub.get_name() == "help" {
                continue;
            }
            let mut next = path.to_vec();
            next.push(sub.get_name().to_string());
            cases(sub, &next, out);
        }
    }

    fn reckon_binary() -> Option<std::path::PathBuf> {
        let exe = std::env::current_exe().ok()?;
        let path = exe.parent()?.parent()?.join("reckon");
        path.exists().then_some(path)
    }

    #[test]
    fn every_numeric_option_refuses_hostile_values() {
        let root = Cli::command();
        let mut found = Vec::new();
        cases(&root, &["reckon".to_string()], &mut found);
        assert!(
            found.len() >= 20,
            "only {} numeric options found",
            found.len()
        );
        let binary = reckon_binary();
        if binary.is_none() {
            eprintln!("target/<profile>/reckon is not built: checking the parser only");
        }
        let mut refused = 0;
        for (argv, option) in &found {
            // The option's command, completed after the value (a subcommand it needs).
            let command_path = &argv[1..argv.len() - 1];
            let mut command = &root;
            for word in command_path {
                if let Some(sub) = command.find_subcommand(word) {
                    command = sub;
                }
            }
            let tail = command
                .get_subcommands()
                .find(|s| s.get_name() != "help")
                .map(|sub| {
                    let mut words = vec![sub.get_name().to_string()];
                    words.extend(completion(sub));
                    words
                })
                .unwrap_or_default();
            for value in HOSTILE {
                // `--option=value`: a value that starts with `-` stays a value.
                let mut full = argv.clone();
                if let Some(last) = full.last_mut() {
                    last.push('=');
                    last.push_str(value);
                }
                full.extend(tail.iter().cloned());
                match Cli::try_parse_from(&full) {
                    Ok(_) => assert_eq!(value, "-1", "{} accepted {value}", full.join(" ")),
                    Err(error) => {
                        use clap::error::ErrorKind;
                        assert!(
                            matches!(
                                error.kind(),
                                ErrorKind::ValueValidation | ErrorKind::InvalidValue
                            ),
                            "{}: not a value error but {:?}: {error}",
                            full.join(" "),
                            error.kind()
                        );
                        refused += 1;
                        if let Some(binary) = &binary {
                            let output = std::process::Command::new(binary)
                                .args(&full[1..])
                                .env("RECKON_PREFIX", "rtcli_hostile_")
                                .output()
                                .expect("run reckon");
                            let stderr = String::from_utf8_lossy(&output.stderr);
                            let lines: Vec<&str> =
                                stderr.lines().filter(|l| !l.trim().is_empty()).collect();
                            assert_eq!(
                                output.status.code(),
                                Some(2),
                                "{}: {stderr}",
                                full.join(" ")
                            );
                            assert_eq!(lines.len(), 1, "{}: {stderr}", full.join(" "));
                            assert!(
                                lines[0].contains(&format!("--{option}"))
                                    && !stderr.contains("panicked"),
                                "{}: {stderr}",
                                full.join(" ")
                            );
                        }
                    }
                }
            }
        }
        eprintln!(
            "{} numeric options, {refused} hostile values refused",
            found.len()
        );
    }
}
