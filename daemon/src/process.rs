//! The process layer: how a service is started (command lookup, placeholders, environment,
//! process group, death signal, output to the log) and the SIGCHLD source the supervisor waits
//! on.

use crate::config::ServiceConfig;
use crate::logsink::LogSink;
use iceoryx2::prelude::*;
use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};
use reckon_kit::Prefix;
use std::io::{BufRead, BufReader};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

/// What every service is started with.
pub struct Launcher {
    /// Where reckon binaries are looked up first.
    pub bin_dir: PathBuf,
    /// The iceoryx2 prefix.
    pub prefix: Prefix,
    /// `{run_dir}`.
    pub run_dir: PathBuf,
    /// `{state_dir}`.
    pub state_dir: PathBuf,
    /// `{logs_dir}`.
    pub logs_dir: PathBuf,
    /// `{config}`: the file the services read (the calibration override merged).
    pub config_source: crate::overlay::ConfigSource,
    /// `{robot_id}`.
    pub robot_id: String,
    /// Where the services' output goes.
    pub log: LogSink,
}

impl Launcher {
    fn resolve_command(&self, command: &str) -> PathBuf {
        if command.contains('/') {
            return PathBuf::from(command);
        }
        let local = self.bin_dir.join(command);
        if local.exists() {
            local
        } else {
            PathBuf::from(command)
        }
    }

    /// `text` with the placeholders of the configuration filled in.
    pub fn expand(&self, text: &str) -> String {
        text.replace("{prefix}", self.prefix.as_str())
            .replace("{run_dir}", &self.run_dir.display().to_string())
            .replace("{state_dir}", &self.state_dir.display().to_string())
            .replace("{logs_dir}", &self.logs_dir.display().to_string())
            .replace("{config}", &self.config_source.path().display().to_string())
            .replace("{robot_id}", &self.robot_id)
    }

    /// Starts service `name` with spawn `generation`; returns the child and the command line
    /// it ran, or the reason it could not start.
    pub fn spawn(
        &mut self,
        name: &str,
        service: &ServiceConfig,
        generation: u32,
        restarts: u32,
        standby: bool,
    ) -> Result<(Child, String), String> {
        if let Some(line) = self.config_source.refresh() {
            self.log.line("reckond", &line);
        }
        let program = self.resolve_command(&service.command);
        let args: Vec<String> = service.args.iter().map(|a| self.expand(a)).collect();
        let mut command = Command::new(&program);
        command
            .args(&args)
            .envs(&service.env)
            // systemd talks to the daemon alone.
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID")
            .env("RECKON_PREFIX", self.prefix.as_str())
            // The services' defaults and iceoryx2 root folder are then the daemon's own.
            .env(reckon_kit::paths::RUN_DIR_ENV, &self.run_dir)
            .env("STATE_DIRECTORY", &self.state_dir)
            .env("LOGS_DIRECTORY", &self.logs_dir)
            .env("RECKON_ROBOT_ID", &self.robot_id)
            .env("RECKON_SERVICE", name)
            .env("RECKON_RESTART", restarts.to_string())
            .env(
                reckon_kit::heartbeat::GENERATION_ENV,
                generation.to_string(),
            )
            .env(
                reckon_kit::realtime::LOCK_MEMORY_ENV,
                if service.lock_memory { "1" } else { "0" },
            )
            .env(
                reckon_kit::standby::STANDBY_ENV,
                if standby { "1" } else { "0" },
            )
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        prepare_child(&mut command, service.scheduling().prepare(), standby);
        let mut child = command
            .spawn()
            .map_err(|error| format!("cannot start {}: {error}", program.display()))?;
        let streams = [
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
        ];
        for stream in streams.into_iter().flatten() {
            let log = self.log.clone();
            let name = name.to_string();
            let _ = std::thread::Builder::new()
                .name(format!("log-{name}"))
                .spawn(move || {
                    for line in BufReader::new(stream).lines() {
                        let Ok(line) = line else { break };
                        log.line(&name, &line);
                    }
                });
        }
        Ok((child, format!("{} {}", program.display(), args.join(" "))))
    }
}

/// Puts a child in its own process group, makes it die with the daemon and gives it its
/// scheduling.
#[allow(unsafe_code)]
fn prepare_child(command: &mut Command, scheduling: crate::scheduling::Prepared, standby: bool) {
    use std::os::unix::process::CommandExt;
    command.process_group(0);
    let daemon_pid = std::process::id() as i32;
    // A standby starts with its promotion signal blocked (every thread inherits the mask), so
    // that none of its threads dies of it before it waits for it (`reckon_kit::standby`).
    let mask = if standby {
        reckon_kit::standby::promote_set()
    } else {
        SigSet::empty()
    };
    // SAFETY: the closure runs between fork and exec and calls only async-signal-safe
    // functions (prctl, getppid, sigprocmask, sched_setscheduler, setpriority,
    // sched_setaffinity, _exit); it allocates nothing.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(Some(Signal::SIGKILL)).map_err(std::io::Error::from)?;
            if nix::unistd::getppid().as_raw() != daemon_pid {
                // The daemon died between fork and prctl.
                libc::_exit(1);
            }
            // The daemon blocks SIGCHLD for its signalfd; children start with nothing blocked
            // but a standby's promotion signal.
            let _ = nix::sys::signal::sigprocmask(
                nix::sys::signal::SigmaskHow::SIG_SETMASK,
                Some(&mask),
                None,
            );
            scheduling.apply_to_self();
            Ok(())
        });
    }
}

/// SIGCHLD as a readable file descriptor, for the WaitSet.
#[derive(Debug)]
pub struct ChildSignals {
    signalfd: SignalFd,
    descriptor: FileDescriptor,
}

impl ChildSignals {
    /// Blocks SIGCHLD in this thread (call before any other thread starts) and opens a signalfd.
    pub fn new() -> anyhow::Result<Self> {
        let mut mask = SigSet::empty();
        mask.add(Signal::SIGCHLD);
        mask.thread_block()?;
        let signalfd = SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK | SfdFlags::SFD_CLOEXEC)?;
        let descriptor = non_owning_descriptor(signalfd.as_raw_fd())?;
        Ok(Self {
            signalfd,
            descriptor,
        })
    }

    /// Reads every pending SIGCHLD record.
    pub fn drain(&self) {
        // signalfd_siginfo records are 128 bytes; read until EAGAIN.
        let mut buffer = [0u8; 128 * 8];
        while matches!(nix::unistd::read(&self.signalfd, &mut buffer), Ok(n) if n > 0) {}
    }
}

/// A WaitSet descriptor for `fd`, which its owner keeps open for as long as the descriptor.
#[allow(unsafe_code)]
pub(crate) fn non_owning_descriptor(fd: i32) -> anyhow::Result<FileDescriptor> {
    anyhow::ensure!(fd >= 0, "invalid file descriptor");
    // SAFETY: every caller owns `fd` in the same struct as the descriptor, so the fd outlives
    // it; the non-owning descriptor never closes it.
    Ok(unsafe { FileDescriptor::non_owning_new_unchecked(fd) })
}

impl FileDescriptorBased for ChildSignals {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.descriptor
    }
}
impl SynchronousMultiplexing for ChildSignals {}

/// A name for a signal number.
pub fn signal_name(signal: i32) -> &'static str {
    Signal::try_from(signal)
        .map(|s| s.as_str())
        .unwrap_or("unknown")
}
