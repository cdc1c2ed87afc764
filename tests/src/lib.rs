//! The harness of reckon's end-to-end tests.
//!
//! Every test gets its own iceoryx2 prefix and temp dir, runs the real binaries of
//! `target/<profile>/` as child processes, ends itself on a watchdog if something hangs,
//! and on drop kills what it started and removes `/dev/shm/<prefix>*`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub mod scenario;

/// The directory holding the project's binaries: `RECKON_BIN_DIR`, else the running binary's
/// own dir when the daemon is next to it (e.g. `reckon-soak`), else the test's profile dir.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("RECKON_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().expect("test executable path");
    if let Some(dir) = exe.parent()
        && dir.join("reckond").exists()
    {
        return dir.to_path_buf();
    }
    // target/<profile>/deps/<test>-<hash>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    dir.to_path_buf()
}

/// Path of the project binary `name`; fails the test with a hint when it was not built.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (`cargo build --release --workspace`, which ./scripts/test.sh does)",
        path.display()
    );
    path
}

/// One test's isolated world: prefix, temp dir, children, watchdog.
pub struct Harness {
    /// The iceoryx2 prefix of this test.
    pub prefix: String,
    /// A directory of this test's own.
    pub dir: PathBuf,
    children: Arc<Mutex<Vec<Child>>>,
    done: Arc<AtomicBool>,
}

impl Harness {
    /// A harness named after the test; the watchdog ends the whole test process after
    /// `watchdog` so a hang fails instead of blocking CI.
    pub fn new(test_name: &str, watchdog: Duration) -> Self {
        // The test process's pid (hex) and a number per harness: no prefix is the start of
        // another's (the first '_' ends both numbers), so a cleanup of `<prefix>*` never
        // removes another test's memory. Short, because iceoryx2 puts the prefix into socket
        // paths under the run dir, which holds it too (`reckon_kit::paths::iceoryx2_root`);
        // robots of `reckon up --robots` add their names to it.
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(1);
        let number = NEXT.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("r{:x}n{number}_", std::process::id());
        let dir = std::env::temp_dir().join(format!("reckon-test-{prefix}{}", sanitize(test_name)));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let children: Arc<Mutex<Vec<Child>>> = Arc::default();
        let done = Arc::new(AtomicBool::new(false));
        {
            let children = Arc::clone(&children);
            let done = Arc::clone(&done);
            let prefix = prefix.clone();
            let name = test_name.to_string();
            std::thread::spawn(move || {
                let start = Instant::now();
                while start.elapsed() < watchdog {
                    if done.load(Ordering::Relaxed) {
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                eprintln!("WATCHDOG: test {name} still running after {watchdog:?}; killing it");
                if let Ok(mut children) = children.lock() {
                    for child in children.iter_mut() {
                        kill_group(child);
                    }
                }
                remove_shm(&prefix);
                std::process::exit(101);
            });
        }
        Self {
            prefix,
            dir,
            children,
            done,
        }
    }

    /// A command for project binary `name`, with this test's prefix in its environment.
    pub fn command(&self, name: &str) -> Command {
        let mut command = Command::new(bin(name));
        command.env("RECKON_PREFIX", &self.prefix);
        command.env(
            "RUST_LOG",
            std::env::var("RECKON_TEST_LOG").unwrap_or_else(|_| "warn".into()),
        );
        command.current_dir(&self.dir);
        command
    }

    /// Starts `command` as a child in its own process group, owned by the harness.
    pub fn spawn(&self, mut command: Command) -> u32 {
        use std::os::unix::process::CommandExt;
        command.process_group(0);
        let child = command.spawn().expect("spawn child");
        let pid = child.id();
        self.children.lock().expect("children").push(child);
        pid
    }

    /// Starts `command` with stdout piped; returns the pid and a line reader.
    pub fn spawn_with_stdout(&self, mut command: Command) -> (u32, Lines) {
        use std::os::unix::process::CommandExt;
        command.process_group(0).stdout(Stdio::piped());
        let mut child = command.spawn().expect("spawn child");
        let stdout = child.stdout.take().expect("stdout");
        let pid = child.id();
        self.children.lock().expect("children").push(child);
        (pid, Lines::new(stdout))
    }

    /// Runs `command` to its end and returns its output.
    pub fn run(&self, mut command: Command) -> Output {
        command.output().expect("run command")
    }

    /// Sends `signal` to the child `pid`.
    pub fn signal(&self, pid: u32, signal: nix::sys::signal::Signal) {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), signal);
    }

    /// Waits up to `timeout` for child `pid` to end; its exit status if it did.
    pub fn wait_exit(&self, pid: u32, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        loop {
            {
                let mut children = self.children.lock().expect("children");
                if let Some(child) = children.iter_mut().find(|c| c.id() == pid) {
                    if let Ok(Some(status)) = child.try_wait() {
                        return Some(status);
                    }
                } else {
                    return None;
                }
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// An iceoryx2 node of this test's prefix, for publishing and subscribing from the test.
    pub fn node(&self, name: &str) -> reckon_kit::IpcNode {
        let prefix = reckon_kit::Prefix::new(&self.prefix).expect("prefix");
        reckon_kit::IpcNode::new(&prefix, name).expect("node")
    }

    /// Starts the simulator on a pty in this test's dir and waits for its banner; returns its
    /// pid, its stdout lines and the port path.
    pub fn start_sim(&self, extra: &[&str]) -> (u32, Lines, String) {
        let link = self.dir.join("create2").display().to_string();
        let mut sim = self.command("reckon-sim");
        sim.args(["--link", &link]).args(extra);
        let (pid, lines) = self.spawn_with_stdout(sim);
        let banner = lines
            .next_line(Duration::from_secs(10))
            .expect("simulator banner");
        assert!(banner.contains(&link), "{banner}");
        (pid, lines, link)
    }

    /// Starts the simulator with its I2C bus at `dir/i2c-1` and waits until both the serial
    /// port and the bus are up; returns its pid, its stdout lines and the socket path.
    pub fn start_sim_with_compass(&self, extra: &[&str]) -> (u32, Lines, PathBuf) {
        let socket = self.dir.join("i2c-1");
        let socket_text = socket.display().to_string();
        let mut args = vec!["--i2c-socket", socket_text.as_str()];
        args.extend_from_slice(extra);
        let (pid, lines, _) = self.start_sim(&args);
        let banner = lines
            .next_line(Duration::from_secs(10))
            .expect("simulator I2C banner");
        assert!(banner.contains("I2C bus"), "{banner}");
        (pid, lines, socket)
    }

    /// The shipped `config/sim.toml` with this test's log dir, written into the test's dir;
    /// without its compass calibration when `calibrated` is false.
    pub fn shipped_config(&self, calibrated: bool) -> PathBuf {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
        let mut text = std::fs::read_to_string(shipped).expect("config/sim.toml");
        text = format!("log_dir = \"{}/log\"\n{text}", self.dir.display());
        if !calibrated {
            let cut = text
                .find("# Written by `reckon calibrate compass`")
                .expect("the shipped config has a calibration");
            text.truncate(cut);
        }
        self.write_file("sim.toml", &text)
    }

    /// Starts `reckond` on the shipped `config/sim.toml` (see [`Harness::shipped_config`]) and
    /// waits until the heading controller runs; returns the daemon's pid and the config path.
    pub fn start_shipped_stack(&self, calibrated: bool) -> (u32, PathBuf) {
        let config = self.shipped_config(calibrated);
        (self.start_stack(&config), config)
    }

    /// Starts `reckond` on `config` and waits until the heading controller runs; returns the
    /// daemon's pid.
    pub fn start_stack(&self, config: &Path) -> u32 {
        let mut daemon = self.command("reckond");
        daemon.arg(config);
        let pid = self.spawn(daemon);
        assert!(
            wait_until(Duration::from_secs(20), || self
                .service_status("heading-controller")
                .is_some_and(|r| r["state"] == "running")),
            "the stack did not come up"
        );
        pid
    }

    /// The stack's private runtime dir (`reckon_kit::paths`): lock, pty link, iceoryx2's root,
    /// and (as no systemd gives other ones) the state and the recordings.
    pub fn run_dir(&self) -> PathBuf {
        reckon_kit::paths::runtime_dir(&reckon_kit::Prefix::new(&self.prefix).expect("prefix"))
    }

    /// Where the shipped stack's logger writes (`{logs_dir}/mcap`).
    pub fn mcap_dir(&self) -> PathBuf {
        self.run_dir().join("mcap")
    }

    /// The MCAP files the shipped stack's logger wrote (see [`Harness::mcap_dir`]), sorted.
    pub fn recordings(&self) -> Vec<String> {
        mcap_files(&self.mcap_dir(), false)
    }

    /// `reckon log check --json FILES…`: what the union of `files` misses.
    pub fn log_check(&self, files: &[String]) -> Result<LogCheck, String> {
        let mut args = vec!["log", "check", "--json"];
        args.extend(files.iter().map(String::as_str));
        let (_, stdout, stderr) = self.reckon(&args);
        let report: serde_json::Value = serde_json::from_str(stdout.trim())
            .map_err(|_| format!("reckon log check: {}", stderr.trim()))?;
        let gaps = report["gaps"].as_array().cloned().unwrap_or_default();
        let size = |g: &serde_json::Value| {
            g["last_missing"].as_u64().unwrap_or(0) - g["first_missing"].as_u64().unwrap_or(0) + 1
        };
        let recorded = |g: &&serde_json::Value| g["recorded"] == true;
        Ok(LogCheck {
            samples: report["samples"].as_u64().unwrap_or(0),
            missing: gaps.iter().map(size).sum(),
            recorded: gaps.iter().filter(recorded).map(size).sum(),
            unexplained: gaps
                .iter()
                .filter(|g| !recorded(g))
                .map(|g| {
                    format!(
                        "{} {}..{}",
                        g["topic"], g["first_missing"], g["last_missing"]
                    )
                })
                .collect(),
        })
    }

    /// Writes a file into this test's dir and returns its path.
    pub fn write_file(&self, name: &str, text: &str) -> PathBuf {
        let path = self.dir.join(name);
        std::fs::write(&path, text).expect("write test file");
        path
    }

    /// Runs `reckon ARGS…` under this prefix; returns (success, stdout, stderr).
    pub fn reckon(&self, args: &[&str]) -> (bool, String, String) {
        let mut command = self.command("reckon");
        command.args(args);
        let output = self.run(command);
        (
            output.status.success(),
            String::from_utf8_lossy(&output.stdout).to_string(),
            String::from_utf8_lossy(&output.stderr).to_string(),
        )
    }

    /// `reckon status --json` as JSON, or `None` while no daemon answers.
    pub fn status(&self) -> Option<serde_json::Value> {
        let (ok, stdout, _) = self.reckon(&["status", "--json"]);
        if !ok {
            return None;
        }
        serde_json::from_str(stdout.trim()).ok()
    }

    /// The status row of `service`, if the daemon answers.
    pub fn service_status(&self, service: &str) -> Option<serde_json::Value> {
        self.status()?["services"]
            .as_array()?
            .iter()
            .find(|row| row["name"] == service)
            .cloned()
    }

    /// Names of this prefix's files in `/dev/shm`.
    pub fn shm_files(&self) -> Vec<String> {
        shm_files(&self.prefix)
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        if let Ok(mut children) = self.children.lock() {
            for child in children.iter_mut() {
                kill_group(child);
            }
        }
        remove_shm(&self.prefix);
        let _ = std::fs::remove_dir_all(&self.dir);
        // The daemons' run dirs (one per robot of `reckon up --robots`): everything named
        // after this prefix where run dirs are made.
        let mine = format!("reckon-{}", self.prefix);
        let run_dir = self.run_dir();
        let mut parents = vec![PathBuf::from("/tmp")];
        parents.extend(run_dir.parent().map(Path::to_path_buf));
        for parent in parents {
            for entry in std::fs::read_dir(parent).into_iter().flatten().flatten() {
                if entry.file_name().to_string_lossy().starts_with(&mine) {
                    let path = entry.path();
                    let _ = std::fs::remove_dir_all(&path).or_else(|_| std::fs::remove_file(&path));
                }
            }
        }
        let _ = std::fs::remove_dir_all(&run_dir);
        self.done.store(true, Ordering::Relaxed);
    }
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .take(24)
        .collect()
}

fn kill_group(child: &mut Child) {
    let pid = child.id() as i32;
    let _ = nix::sys::signal::killpg(
        nix::unistd::Pid::from_raw(pid),
        nix::sys::signal::Signal::SIGKILL,
    );
    let _ = child.kill();
    let _ = child.wait();
}

fn shm_files(prefix: &str) -> Vec<String> {
    reckon_kit::node::prefix_files(prefix)
        .iter()
        .map(|p| p.display().to_string())
        .collect()
}

/// The MCAP files of `dir`, sorted: finished ones, and with `with_active` the `.mcap.active`
/// ones too (a logger that crashed or could not finish them).
pub fn mcap_files(dir: &Path, with_active: bool) -> Vec<String> {
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path().display().to_string())
                .filter(|p| p.ends_with(".mcap") || (with_active && p.ends_with(".mcap.active")))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// What `reckon log check` found in a set of recordings.
#[derive(Debug, Clone, Default)]
pub struct LogCheck {
    /// Samples in the union.
    pub samples: u64,
    /// Samples missing in all.
    pub missing: u64,
    /// Of them, recorded by the logger as lost.
    pub recorded: u64,
    /// The gaps the logger did not record: "topic first..last".
    pub unexplained: Vec<String>,
}

/// Removes every file of `prefix` from `/dev/shm` and iceoryx2's root folder.
pub fn remove_shm(prefix: &str) {
    reckon_kit::node::remove_prefix_files(prefix);
}

/// The Python of the test venv (`RECKON_PYTHON`, else `.venv/bin/python`), with the clients the
/// tests run; fails the test with a hint when it is missing.
pub fn python() -> Command {
    let python = std::env::var("RECKON_PYTHON")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python").into());
    assert!(
        Path::new(&python).exists(),
        "{python} is missing: run ./tests/run-all.sh, which installs the Python test clients"
    );
    Command::new(python)
}

/// Path of a script in `tests/python/`.
pub fn python_script(name: &str) -> String {
    format!("{}/python/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// Node.js with the test's npm packages (`tests/node/node_modules`, installed by
/// ./tests/run-all.sh), running `tests/node/<script>`; fails the test with a hint when the
/// packages are missing.
pub fn node_script(script: &str) -> Command {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("node");
    assert!(
        dir.join("node_modules").is_dir(),
        "{}/node_modules is missing: run ./tests/run-all.sh, which installs the Node test clients",
        dir.display()
    );
    let mut command = Command::new(std::env::var("RECKON_NODE").unwrap_or_else(|_| "node".into()));
    command.arg(dir.join(script)).current_dir(&dir);
    command
}

/// A free TCP port on loopback (for a server the test starts).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|address| address.port())
        .expect("a free loopback port")
}

/// Lines of a child's output, read on a thread so a wait can time out.
pub struct Lines {
    receiver: std::sync::mpsc::Receiver<String>,
}

impl Lines {
    fn new(stream: impl std::io::Read + Send + 'static) -> Self {
        let (sender, receiver) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines() {
                let Ok(line) = line else { break };
                if sender.send(line).is_err() {
                    break;
                }
            }
        });
        Self { receiver }
    }

    /// The next line, or `None` after `timeout` or at the end of the stream.
    pub fn next_line(&self, timeout: Duration) -> Option<String> {
        self.receiver.recv_timeout(timeout).ok()
    }
}

/// Whether a `reckon status --json` row is of a service the stack started: an optional
/// service never started (`enabled = false`, like the bridge) is "stopped" with no pid and no
/// restarts.
pub fn started(row: &serde_json::Value) -> bool {
    !(row["state"] == "stopped" && row["pid"] == 0 && row["restarts"] == 0)
}

/// Every service the stack started is running.
pub fn all_running(status: &serde_json::Value) -> bool {
    status["services"].as_array().is_some_and(|rows| {
        rows.iter()
            .filter(|r| started(r))
            .all(|r| r["state"] == "running")
    })
}

/// Polls `condition` every 20 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if condition() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    condition()
}

/// An unprivileged local user made for one test (CI runs as root) and removed on drop: the
/// attacker of the trust-boundary tests.
#[derive(Debug)]
pub struct OtherUser {
    /// Its name.
    pub name: String,
    /// Its uid.
    pub uid: u32,
    /// Its primary group.
    pub gid: u32,
}

impl OtherUser {
    /// Creates a system user without a home or a login shell; `None` (with a message on
    /// stderr) when not root or `useradd` is missing, so the caller can skip.
    pub fn create(tag: &str) -> Option<Self> {
        if !nix::unistd::geteuid().is_root() {
            eprintln!("SKIP: creating a second user needs root");
            return None;
        }
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(1);
        let number = NEXT.fetch_add(1, Ordering::Relaxed);
        let name = format!("rk{:x}{tag}{number}", std::process::id());
        // useradd takes a lock on /etc/passwd: parallel tests retry.
        for _ in 0..50 {
            let status = Command::new("useradd")
                .args(["--system", "--no-create-home", "--user-group"])
                .args(["--shell", "/usr/sbin/nologin", &name])
                .stderr(Stdio::null())
                .status();
            match status {
                Ok(s) if s.success() => break,
                Ok(_) => std::thread::sleep(Duration::from_millis(100)),
                Err(error) => {
                    eprintln!("SKIP: useradd: {error}");
                    return None;
                }
            }
        }
        let user = nix::unistd::User::from_name(&name).ok().flatten()?;
        Some(Self {
            name,
            uid: user.uid.as_raw(),
            gid: user.gid.as_raw(),
        })
    }

    /// `program ARGS…` to run as this user (no supplementary groups, no runtime dir of
    /// root's).
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        use std::os::unix::process::CommandExt;
        let mut command = Command::new(program);
        command
            .uid(self.uid)
            .gid(self.gid)
            .env_remove("XDG_RUNTIME_DIR")
            .env_remove("RECKON_RUN_DIR")
            .current_dir("/");
        command
    }

    /// Runs `sh -c SCRIPT` as this user; whether it succeeded, and its stderr.
    pub fn sh(&self, script: &str) -> (bool, String) {
        let output = self
            .command("sh")
            .args(["-c", script])
            .output()
            .expect("run sh as the other user");
        (
            output.status.success(),
            String::from_utf8_lossy(&output.stderr).to_string(),
        )
    }
}

impl Drop for OtherUser {
    fn drop(&mut self) {
        // Its processes first (userdel refuses a user that still runs something).
        let _ = Command::new("pkill")
            .args(["-KILL", "-u", &self.name])
            .status();
        for _ in 0..50 {
            let removed = Command::new("userdel")
                .arg(&self.name)
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if removed
                || nix::unistd::User::from_name(&self.name)
                    .ok()
                    .flatten()
                    .is_none()
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}
