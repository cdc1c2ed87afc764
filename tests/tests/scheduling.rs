//! Scheduling from the configuration: the shipped stack runs its control path at the FIFO
//! priorities of its tables and the rest as configured, `reckon status` shows what each process
//! was granted, a daemon without the privilege warns once per service and falls back to
//! `other`, and bad scheduling keys are refused before anything starts.

use reckon_tests::{Harness, wait_until};
use std::time::Duration;

/// (policy, realtime priority) of task `pid` as the kernel reports them in /proc/PID/stat:
/// field 41 is the policy (0 other, 1 fifo, 2 rr, 3 batch, 5 idle), field 40 the priority.
fn policy_of(pid: u32) -> (i32, i32) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name, which may hold spaces, start at field 3.
    let after = stat.rsplit_once(") ").map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let field = |n: usize| fields.get(n - 3).and_then(|f| f.parse().ok()).unwrap_or(-1);
    (field(41), field(40))
}

fn wait_all_running(harness: &Harness) -> serde_json::Value {
    let mut status = None;
    let up = wait_until(Duration::from_secs(30), || {
        status = harness.status();
        status.as_ref().is_some_and(reckon_tests::all_running)
    });
    assert!(up, "the stack did not come up: {status:?}");
    status.unwrap()
}

fn row<'a>(status: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    status["services"]
        .as_array()
        .and_then(|rows| rows.iter().find(|r| r["name"] == name))
        .unwrap_or_else(|| panic!("{name} in {status}"))
}

#[test]
fn the_shipped_stack_runs_its_control_path_at_fifo_and_status_shows_it() {
    if !nix::unistd::geteuid().is_root() {
        eprintln!("SKIP: granting realtime priorities needs root (or RLIMIT_RTPRIO)");
        return;
    }
    let harness = Harness::new("sched_shipped", Duration::from_secs(90));
    let (daemon, _config) = harness.start_shipped_stack(true);
    let status = wait_all_running(&harness);
    for (name, policy, priority) in [
        ("serial-driver", "fifo", 40),
        ("odometry", "fifo", 39),
        ("heading-controller", "fifo", 38),
        ("compass-driver", "fifo", 35),
        ("logger", "batch", 0),
        ("simulator", "other", 0),
    ] {
        let row = row(&status, name);
        assert_eq!(row["sched_policy"], policy, "{name}: {row}");
        assert_eq!(row["sched_priority"], priority, "{name}: {row}");
        // What the kernel says, every thread of the process included.
        let pid = row["pid"].as_u64().unwrap() as u32;
        let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).unwrap();
        for task in tasks.flatten() {
            let tid: u32 = task.file_name().to_string_lossy().parse().unwrap();
            let (kernel_policy, rt) = policy_of(tid);
            let expected = match policy {
                "fifo" => 1,
                "batch" => 3,
                _ => 0,
            };
            assert_eq!(
                (kernel_policy, rt),
                (expected, priority),
                "{name} thread {tid}"
            );
        }
    }
    // The daemon's own loop: FIFO 20 (its children do not inherit it: the simulator is other).
    assert_eq!(policy_of(daemon), (1, 20));
    let (ok, stdout, _) = harness.reckon(&["status"]);
    assert!(ok && stdout.contains("fifo 40"), "{stdout}");
}

#[test]
fn without_the_privilege_the_daemon_warns_once_and_runs_them_at_other() {
    if !nix::unistd::geteuid().is_root() || !std::path::Path::new("/usr/bin/setpriv").exists() {
        eprintln!("SKIP: needs root and setpriv to drop CAP_SYS_NICE");
        return;
    }
    let harness = Harness::new("sched_refused", Duration::from_secs(90));
    let config = harness.shipped_config(true);
    // Root without CAP_SYS_NICE (and RLIMIT_RTPRIO 0): realtime is refused.
    let reckond = harness.command("reckond");
    let mut daemon = std::process::Command::new("/usr/bin/setpriv");
    daemon
        .args(["--bounding-set=-sys_nice", "--inh-caps=-sys_nice", "--"])
        .arg(reckond.get_program())
        .arg(&config)
        .current_dir(&harness.dir);
    for (key, value) in reckond.get_envs() {
        if let Some(value) = value {
            daemon.env(key, value);
        }
    }
    let pid = harness.spawn(daemon);
    let status = wait_all_running(&harness);
    let serial = row(&status, "serial-driver");
    assert_eq!(serial["sched_policy"], "other", "{serial}");
    assert_eq!(policy_of(pid).0, 0, "the daemon itself");
    let log_path = harness
        .dir
        .join(format!("log/reckond-{}.log", harness.prefix));
    let mut log = String::new();
    assert!(wait_until(Duration::from_secs(5), || {
        log = std::fs::read_to_string(&log_path).unwrap_or_default();
        log.contains("asked for fifo 40, runs at other")
    }));
    // Once per service, not per restart.
    let (ok, _, stderr) = harness.reckon(&["restart", "serial-driver"]);
    assert!(ok, "{stderr}");
    std::thread::sleep(Duration::from_secs(1));
    wait_all_running(&harness);
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    assert_eq!(
        log.matches("asked for fifo 40, runs at other").count(),
        1,
        "{log}"
    );
}

#[test]
fn bad_scheduling_keys_are_refused_naming_file_line_and_key() {
    let harness = Harness::new("sched_check", Duration::from_secs(30));
    for (lines, key) in [
        ("sched_policy = \"fifo\"", "services.x.sched_priority"),
        (
            "sched_policy = \"fifo\"\nsched_priority = 100",
            "services.x.sched_priority",
        ),
        ("sched_priority = 10", "services.x.sched_priority"),
        ("sched_policy = \"idle\"\nnice = 3", "services.x.nice"),
        ("nice = -30", "services.x.nice"),
        ("cpus = [1, 1]", "services.x.cpus"),
        ("sched_policy = \"deadline\"", "services.x.sched_policy"),
    ] {
        let text = format!("[services.x]\ncommand = \"true\"\n{lines}\n");
        let path = harness.write_file("bad.toml", &text);
        let mut check = harness.command("reckond");
        check.arg(&path).arg("--check");
        let output = harness.run(check);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{lines}: {stderr}");
        assert!(
            stderr.contains(key) && stderr.contains("bad.toml:"),
            "{lines}: {stderr}"
        );
    }
}
