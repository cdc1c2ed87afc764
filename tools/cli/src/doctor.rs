//! `reckon doctor`: are the binaries built alike (sample layout, iceoryx2), is there stale
//! shared memory of dead processes under the prefix, and is the configuration valid?

use anyhow::anyhow;
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use reckon_kit::Prefix;
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct DoctorArgs {
    /// The daemon configuration to validate; default: the embedded simulator configuration.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Remove stale shared memory of dead processes without asking.
    #[arg(long)]
    clean: bool,
    /// One JSON object instead of the report.
    #[arg(long)]
    json: bool,
}

/// The binaries of a stack (next to `reckon`).
const BINARIES: &[&str] = &[
    "reckond",
    "reckon-bridge",
    "reckon-foxglove",
    "reckon-sim",
    "reckon-serial-driver",
    "reckon-compass-driver",
    "reckon-odometry",
    "reckon-heading-controller",
    "reckon-logger",
];

#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
enum Verdict {
    Ok,
    Warn,
    Fail,
}

#[derive(Debug, serde::Serialize)]
struct Check {
    check: String,
    verdict: Verdict,
    detail: String,
}

pub fn doctor(prefix: &Prefix, args: &DoctorArgs) -> anyhow::Result<()> {
    let mut checks = Vec::new();
    check_binaries(&mut checks)?;
    check_directories(prefix, &mut checks);
    check_shared_memory(prefix, args, &mut checks)?;
    check_config(args.config.as_deref(), &mut checks);
    let failed = checks.iter().filter(|c| c.verdict == Verdict::Fail).count();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"prefix": prefix.as_str(), "checks": checks, "failed": failed})
        );
    } else {
        for check in &checks {
            let mark = match check.verdict {
                Verdict::Ok => "ok  ",
                Verdict::Warn => "warn",
                Verdict::Fail => "FAIL",
            };
            println!("{mark}  {:<32} {}", check.check, check.detail);
        }
    }
    if failed > 0 {
        anyhow::bail!("{failed} check(s) failed");
    }
    Ok(())
}

/// Runs `binary --reckon-build-info` (a hidden flag every reckon binary answers first).
fn build_info(binary: &Path) -> Result<String, String> {
    let mut child = std::process::Command::new(binary)
        .arg(reckon_kit::build_info::FLAG)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot run: {e}"))?;
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if std::time::Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(10))
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return Err("did not answer within 5 s".into());
            }
        }
    }
    let mut line = String::new();
    if let Some(stdout) = child.stdout.take() {
        let _ = std::io::BufReader::new(stdout).read_line(&mut line);
    }
    let line = line.trim().to_string();
    if line.starts_with("version=") {
        Ok(line)
    } else {
        Err("does not report its build (an old or foreign binary?)".into())
    }
}

fn check_binaries(checks: &mut Vec<Check>) -> anyhow::Result<()> {
    let own = reckon_kit::build_info::line();
    let dir = std::env::current_exe()?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    for name in BINARIES {
        let path = dir.join(name);
        let (verdict, detail) = if !path.exists() {
            (Verdict::Fail, format!("missing from {}", dir.display()))
        } else {
            match build_info(&path) {
                Ok(line) if line == own => (Verdict::Ok, line),
                Ok(line) => (
                    Verdict::Fail,
                    format!(
                        "{line}, but reckon has {own}: rebuild everything with `cargo build --release`"
                    ),
                ),
                Err(error) => (Verdict::Fail, error),
            }
        };
        checks.push(Check {
            check: format!("binary {name}"),
            verdict,
            detail,
        });
    }
    Ok(())
}

/// The stack's directories (private, or absent) and every shared-memory file of the prefix
/// that another user owns or can write.
fn check_directories(prefix: &Prefix, checks: &mut Vec<Check>) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let run_dir = reckon_kit::paths::runtime_dir(prefix);
    let (verdict, detail) = match std::fs::symlink_metadata(&run_dir) {
        Err(_) => (Verdict::Ok, format!("{} (not made yet)", run_dir.display())),
        Ok(meta) => match reckon_kit::paths::private_dir_problem(&run_dir, &meta) {
            None => (Verdict::Ok, format!("{} (private)", run_dir.display())),
            Some(problem) => (Verdict::Fail, problem),
        },
    };
    checks.push(Check {
        check: "run directory".into(),
        verdict,
        detail,
    });
    let euid = nix::unistd::geteuid().as_raw();
    let mut open = Vec::new();
    for path in reckon_kit::node::prefix_files(prefix.as_str()) {
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if !path.starts_with("/dev/shm") {
            continue;
        }
        let mode = meta.permissions().mode() & 0o777;
        if meta.uid() != euid {
            open.push(format!(
                "{} belongs to {}",
                path.display(),
                reckon_kit::paths::owner_text(meta.uid())
            ));
        } else if mode & 0o022 != 0 {
            open.push(format!(
                "{} is writable by others (mode {mode:04o})",
                path.display()
            ));
        }
    }
    checks.push(Check {
        check: "shared memory access".into(),
        verdict: if open.is_empty() {
            Verdict::Ok
        } else {
            Verdict::Fail
        },
        detail: if open.is_empty() {
            "no file of the prefix is another user's or writable by others".into()
        } else {
            open.join("; ")
        },
    });
}

fn check_shared_memory(
    prefix: &Prefix,
    args: &DoctorArgs,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    if !reckon_kit::node::stack_exists(prefix) {
        checks.push(Check {
            check: "processes attached".into(),
            verdict: Verdict::Ok,
            detail: format!(
                "none under prefix {:?} (no stack ran here)",
                prefix.as_str()
            ),
        });
        return Ok(());
    }
    let config = prefix.iceoryx2_config()?;
    let mut alive = Vec::new();
    let mut dead = Vec::new();
    let mut unclear = 0usize;
    Node::<reckon_kit::Ipc>::list(&config, |state| {
        match state {
            NodeState::Alive(view) => alive.push(describe(view.details())),
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => unclear += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| {
        anyhow!(
            "listing the iceoryx2 nodes of prefix {:?}: {e:?}",
            prefix.as_str()
        )
    })?;
    checks.push(Check {
        check: "processes attached".into(),
        verdict: Verdict::Ok,
        detail: if alive.is_empty() {
            format!("none under prefix {:?}", prefix.as_str())
        } else {
            format!("{}: {}", alive.len(), alive.join(", "))
        },
    });
    if unclear > 0 {
        checks.push(Check {
            check: "unreadable nodes".into(),
            verdict: Verdict::Warn,
            detail: format!(
                "{unclear} node(s) whose state cannot be read (another user's, or damaged)"
            ),
        });
    }
    if dead.is_empty() {
        checks.push(Check {
            check: "stale shared memory".into(),
            verdict: Verdict::Ok,
            detail: "no dead process left resources behind".into(),
        });
        return Ok(());
    }
    let names: Vec<String> = dead.iter().map(|d| describe(d.details())).collect();
    let clean = args.clean
        || (!args.json
            && ask(&format!(
                "{} dead process(es) left shared memory under prefix {:?}: {}. Remove it? [y/N] ",
                dead.len(),
                prefix.as_str(),
                names.join(", ")
            )));
    if !clean {
        checks.push(Check {
            check: "stale shared memory".into(),
            verdict: Verdict::Warn,
            detail: format!(
                "{} dead process(es): {}; `reckon doctor --clean` removes their resources",
                dead.len(),
                names.join(", ")
            ),
        });
        return Ok(());
    }
    let mut removed = 0usize;
    let mut failures = Vec::new();
    for view in dead {
        let name = describe(view.details());
        match view.try_remove_stale_resources() {
            Ok(()) => removed += 1,
            Err(error) => failures.push(format!("{name}: {error:?}")),
        }
    }
    checks.push(Check {
        check: "stale shared memory".into(),
        verdict: if failures.is_empty() {
            Verdict::Ok
        } else {
            Verdict::Fail
        },
        detail: if failures.is_empty() {
            format!(
                "removed the resources of {removed} dead process(es): {}",
                names.join(", ")
            )
        } else {
            format!("removed {removed}; failed: {}", failures.join("; "))
        },
    });
    Ok(())
}

fn describe(details: &Option<iceoryx2::node::NodeDetails>) -> String {
    match details {
        Some(details) => format!(
            "{} (pid {})",
            details.name().as_str(),
            details.process_id().value()
        ),
        None => "unnamed node".into(),
    }
}

/// Asks on the terminal; `false` when stdin is not one.
fn ask(question: &str) -> bool {
    if !std::io::stdin().is_terminal() {
        return false;
    }
    eprint!("{question}");
    let _ = std::io::stderr().flush();
    let mut answer = String::new();
    std::io::stdin().lock().read_line(&mut answer).is_ok()
        && matches!(answer.trim(), "y" | "Y" | "yes")
}

fn check_config(path: Option<&Path>, checks: &mut Vec<Check>) {
    let shown = path.map_or("the embedded config/sim.toml".to_string(), |p| {
        p.display().to_string()
    });
    let daemon = reckond::config::load(path);
    let (verdict, detail) = match &daemon {
        Ok(validated) => (
            Verdict::Ok,
            format!(
                "{shown}: {} services ({})",
                validated.start_order.len(),
                validated.start_order.join(", ")
            ),
        ),
        Err(error) => (Verdict::Fail, error.to_string()),
    };
    checks.push(Check {
        check: "daemon configuration".into(),
        verdict,
        detail,
    });
    // The tables the services read from the same file.
    let compass = match path {
        Some(path) => reckon_compass_driver::config::load(Some(path)).map(|_| ()),
        None => reckon_compass_driver::config::parse(
            Path::new("<embedded config/sim.toml>"),
            reckond::config::EMBEDDED_SIM_CONFIG,
        )
        .map(|_| ()),
    };
    checks.push(Check {
        check: "[compass] table".into(),
        verdict: if compass.is_ok() {
            Verdict::Ok
        } else {
            Verdict::Fail
        },
        detail: match compass {
            Ok(()) => format!("{shown}: valid"),
            Err(error) => error.to_string(),
        },
    });
}
