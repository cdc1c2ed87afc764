//! The robot's own computer as another local user sees it: a pre-created run dir in /tmp
//! (a symbolic link, or a 0777 directory with planted links) is refused and nothing outside
//! the stack's directories changes; the stack's files (MCAP, checkpoint, logs, shared memory)
//! are closed to that user.

use reckon_tests::{Harness, OtherUser, wait_until};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The daemon on the embedded simulator stack, with the run dir in /tmp (no XDG dir).
fn daemon(harness: &Harness, prefix: &str) -> Command {
    let mut daemon = harness.command("reckond");
    daemon
        .env("RECKON_PREFIX", prefix)
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("RECKON_RUN_DIR")
        .env_remove("RUNTIME_DIRECTORY")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    daemon
}

/// Runs `command` for at most `timeout`; its exit status (None: still running, killed) and
/// stderr.
fn run_for(mut command: Command, timeout: Duration) -> (Option<bool>, String) {
    use std::io::Read;
    let mut child = command.spawn().expect("spawn");
    let start = Instant::now();
    let status = loop {
        if let Ok(Some(status)) = child.try_wait() {
            break Some(status.success());
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    if let Some(mut pipe) = child.stderr.take() {
        let _ = pipe.read_to_string(&mut stderr);
    }
    (status, stderr)
}

/// (content, mtime) of a file, to show it did not change.
fn fingerprint(path: &Path) -> (Vec<u8>, i64, i64) {
    let meta = std::fs::symlink_metadata(path).expect("victim exists");
    (
        std::fs::read(path).expect("victim readable"),
        meta.mtime(),
        meta.mtime_nsec(),
    )
}

#[test]
fn a_run_dir_another_user_made_in_tmp_is_refused_and_nothing_outside_changes() {
    let harness = Harness::new("foreign_run_dir", Duration::from_secs(90));
    let Some(mallory) = OtherUser::create("a") else {
        return;
    };
    // Files of root's that a daemon following the planted links would truncate or overwrite.
    let victim_dir = harness.dir.join("victims");
    std::fs::create_dir(&victim_dir).unwrap();
    std::fs::set_permissions(&victim_dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let victims: Vec<PathBuf> = ["lock", "config", "checkpoint", "log"]
        .iter()
        .map(|name| {
            let path = victim_dir.join(name);
            std::fs::write(&path, format!("precious {name}\n")).unwrap();
            path
        })
        .collect();
    let before: Vec<_> = victims.iter().map(|v| fingerprint(v)).collect();

    // 1. A real directory, 0777, with links planted where the stack writes.
    let prefix = format!("{}o_", harness.prefix);
    let planted = PathBuf::from(format!("/tmp/reckon-{prefix}"));
    let script = format!(
        "mkdir -m 0777 {dir} && ln -s {lock} {dir}/reckond.lock && ln -s {config} {dir}/embedded-sim.toml \
         && ln -s {checkpoint} {dir}/odometry.checkpoint && ln -s {log} {dir}/reckond-{prefix}.log \
         && ln -s {victims} {dir}/mcap && chmod 0777 {dir}",
        dir = planted.display(),
        lock = victims[0].display(),
        config = victims[1].display(),
        checkpoint = victims[2].display(),
        log = victims[3].display(),
        victims = victim_dir.display(),
    );
    let (ok, error) = mallory.sh(&script);
    assert!(ok, "the other user could not plant the directory: {error}");
    let planted_entries = entries(&planted);

    let (status, stderr) = run_for(daemon(&harness, &prefix), Duration::from_secs(20));
    assert_eq!(
        status,
        Some(false),
        "reckond must refuse to start: {stderr}"
    );
    assert!(
        stderr.contains(&planted.display().to_string())
            && stderr.contains(&format!("uid {} ({})", mallory.uid, mallory.name)),
        "the error names the path and its owner: {stderr}"
    );
    assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
    // A service started by hand refuses the same directory.
    let mut sim = harness.command("reckon-sim");
    sim.env("RECKON_PREFIX", &prefix)
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("RECKON_RUN_DIR")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let (status, stderr) = run_for(sim, Duration::from_secs(20));
    assert_eq!(status, Some(false), "reckon-sim must refuse: {stderr}");
    assert!(stderr.contains("refusing it"), "{stderr}");

    // 2. A symbolic link to a directory of the attacker's choosing.
    let prefix_link = format!("{}l_", harness.prefix);
    let link = PathBuf::from(format!("/tmp/reckon-{prefix_link}"));
    let (ok, error) = mallory.sh(&format!(
        "ln -s {} {}",
        victim_dir.display(),
        link.display()
    ));
    assert!(ok, "{error}");
    let (status, stderr) = run_for(daemon(&harness, &prefix_link), Duration::from_secs(20));
    assert_eq!(
        status,
        Some(false),
        "reckond must refuse the link: {stderr}"
    );
    assert!(
        stderr.contains("symbolic link") && stderr.contains(&link.display().to_string()),
        "{stderr}"
    );

    // Nothing outside the stack's own directories changed: the victims are as they were, the
    // planted directory holds exactly what the attacker put there, and no shared memory of
    // either prefix was made.
    let after: Vec<_> = victims.iter().map(|v| fingerprint(v)).collect();
    assert_eq!(before, after, "a victim file changed");
    assert_eq!(entries(&victim_dir).len(), victims.len());
    assert_eq!(entries(&planted), planted_entries);
    assert!(reckon_kit::node::prefix_files(&prefix).is_empty());
    assert!(reckon_kit::node::prefix_files(&prefix_link).is_empty());
    let _ = std::fs::remove_dir_all(&planted);
    let _ = std::fs::remove_file(&link);
}

fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    names
}

/// Every file and directory under `dir` (not following links).
fn walk(dir: &Path, found: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        found.push(path.clone());
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            walk(&path, found);
        }
    }
}

#[test]
fn another_user_cannot_read_the_stacks_files_or_write_its_shared_memory() {
    let harness = Harness::new("closed_files", Duration::from_secs(120));
    let Some(eve) = OtherUser::create("r") else {
        return;
    };
    // The shipped simulator configuration as it is: log, checkpoint and recordings in the
    // private run dir.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
    let mut daemon = harness.command("reckond");
    daemon.arg(&shipped);
    harness.spawn(daemon);
    assert!(
        wait_until(Duration::from_secs(30), || harness
            .service_status("heading-controller")
            .is_some_and(|r| r["state"] == "running")),
        "the stack did not come up"
    );
    let run_dir = harness.run_dir();
    let log = run_dir.join(format!("reckond-{}.log", harness.prefix));
    let checkpoint = run_dir.join("odometry.checkpoint");
    assert!(
        wait_until(Duration::from_secs(20), || {
            !reckon_tests::mcap_files(&harness.mcap_dir(), true).is_empty()
        }),
        "no recording appeared"
    );
    let recording = reckon_tests::mcap_files(&harness.mcap_dir(), true)
        .first()
        .cloned()
        .unwrap();
    for file in [&log, &checkpoint] {
        assert!(file.exists(), "{} missing", file.display());
    }

    // Modes: the run dir 0700; no file or directory inside grants anything to others, none is
    // group-writable.
    let mode = std::fs::metadata(&run_dir).unwrap().permissions().mode() & 0o7777;
    assert_eq!(mode, 0o700, "{}", run_dir.display());
    let mut all = Vec::new();
    walk(&run_dir, &mut all);
    for path in &all {
        let meta = std::fs::symlink_metadata(path).unwrap();
        if meta.file_type().is_symlink() {
            continue;
        }
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(mode & 0o027, 0, "{} has mode {mode:o}", path.display());
    }

    // As the other user: nothing can be read or listed.
    for target in [
        run_dir.display().to_string(),
        log.display().to_string(),
        checkpoint.display().to_string(),
        recording.clone(),
    ] {
        let (ok, _) = eve.sh(&format!(
            "cat '{target}' > /dev/null 2>&1 || ls '{target}' > /dev/null"
        ));
        assert!(!ok, "the other user read {target}");
    }

    // Shared memory: no file of the prefix is writable by the other user.
    let shm = harness.shm_files();
    assert!(shm.iter().any(|f| f.contains("global_mgmt")), "{shm:?}");
    for file in shm.iter().filter(|f| f.starts_with("/dev/shm/")) {
        let mode = std::fs::metadata(file).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o022, 0, "{file} has mode {mode:o}");
        let (ok, _) = eve.sh(&format!(": >> '{file}'"));
        assert!(!ok, "the other user could write {file}");
    }

    // reckon doctor names an opened one.
    let doctor = |harness: &Harness| {
        let (_, stdout, _) = harness.reckon(&["doctor", "--json"]);
        let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        report["checks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["check"] == "shared memory access")
            .cloned()
            .unwrap()
    };
    assert_eq!(doctor(&harness)["verdict"], "ok");
    let opened = shm.iter().find(|f| f.ends_with(".data")).unwrap();
    std::fs::set_permissions(opened, std::fs::Permissions::from_mode(0o666)).unwrap();
    let check = doctor(&harness);
    assert_eq!(check["verdict"], "fail", "{check}");
    assert!(
        check["detail"].as_str().unwrap().contains(opened.as_str()),
        "{check}"
    );
    std::fs::set_permissions(opened, std::fs::Permissions::from_mode(0o600)).unwrap();

    // A clean `reckon down` leaves no shared memory of the prefix behind, the management
    // segment included.
    let (ok, _, stderr) = harness.reckon(&["down"]);
    assert!(ok, "{stderr}");
    assert!(
        wait_until(Duration::from_secs(10), || harness.status().is_none()),
        "the stack did not stop"
    );
    assert!(
        wait_until(Duration::from_secs(5), || !harness
            .shm_files()
            .iter()
            .any(|f| f.starts_with("/dev/shm/"))),
        "left in /dev/shm: {:?}",
        harness.shm_files()
    );
}

#[test]
fn a_calibration_override_cannot_change_what_the_daemon_runs() {
    let harness = Harness::new("override_refused", Duration::from_secs(60));
    // Whoever can write the state directory (the service user) plants commands in the
    // override the daemon merges.
    // The run dir `daemon()` resolves (no XDG dir: /tmp).
    let run_dir = PathBuf::from(format!("/tmp/reckon-{}", harness.prefix));
    reckon_kit::paths::ensure_private_dir(&run_dir, false).unwrap();
    let victim = harness.dir.join("ran");
    std::fs::write(
        run_dir.join("calibration.toml"),
        format!(
            "[odometry.calibration]\ndiameter_ratio = 0.99\n\n[services.simulator]\ncommand = \"/usr/bin/touch\"\nargs = [\"{}\"]\n",
            victim.display()
        ),
    )
    .unwrap();
    let (status, stderr) = run_for(daemon(&harness, &harness.prefix), Duration::from_secs(20));
    assert_eq!(
        status,
        Some(false),
        "reckond must refuse the override: {stderr}"
    );
    assert!(
        stderr.contains("calibration.toml") && stderr.contains("\"services\" is not allowed"),
        "{stderr}"
    );
    assert!(!victim.exists(), "the planted command ran");
    // Values out of range are refused the same way, naming the key.
    std::fs::write(
        run_dir.join("calibration.toml"),
        "[odometry.calibration]\ndiameter_ratio = -3.0\n",
    )
    .unwrap();
    let (status, stderr) = run_for(daemon(&harness, &harness.prefix), Duration::from_secs(20));
    assert_eq!(status, Some(false), "{stderr}");
    assert!(stderr.contains("diameter_ratio"), "{stderr}");
}
