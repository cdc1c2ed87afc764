//! The scenario file format (`tests/scenarios/*.toml`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One scenario file.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The fault, for a person.
    pub fault: String,
    /// What must hold, for a person.
    pub expect: String,
    /// Merged over the shipped `config/sim.toml`.
    #[serde(default)]
    pub config: toml::Table,
    /// The mission while the faults happen.
    #[serde(default)]
    pub drive: Drive,
    /// The faults.
    #[serde(default)]
    pub inject: Vec<Inject>,
    /// What must hold.
    #[serde(default)]
    pub check: Check,
    /// Files written into the scenario's dir before it starts (name → text), for bad input.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
    /// Commands given bad input while the stack runs; each must fail cleanly.
    #[serde(default)]
    pub bad_input: Vec<BadInput>,
    /// A small filesystem (tmpfs, mounted by the runner, which needs root) at
    /// `{scenario_dir}/small-fs`, e.g. for the logger's disk to fill.
    pub small_fs_kib: Option<u64>,
}

/// A command given bad input: it must say what is wrong (and fail, unless it is a service
/// that keeps retrying), and never panic.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BadInput {
    /// Program (a reckon binary) and arguments; `{dir}` is the scenario's dir.
    pub run: Vec<String>,
    /// Text the output (stdout + stderr) must contain.
    pub says: Vec<String>,
    /// A service that keeps retrying: stopped (SIGTERM) after this long, then checked [ms].
    pub keeps_running_ms: Option<u64>,
    /// At most this many lines of output (a clear error, not a flood).
    #[serde(default = "default_lines")]
    pub max_lines: usize,
}

fn default_lines() -> usize {
    3
}

/// A heading held while driving.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Drive {
    /// ENU heading [deg].
    pub heading_deg: f64,
    /// Forward speed [mm/s].
    pub speed_mm_s: f64,
    /// How long [s].
    pub seconds: f64,
}

impl Default for Drive {
    fn default() -> Self {
        Self {
            heading_deg: 0.0,
            speed_mm_s: 200.0,
            seconds: 6.0,
        }
    }
}

/// What an injection does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Signal a service through `reckon fault kill SERVICE --signal SIGNAL`.
    Kill {
        /// The service.
        service: String,
        /// KILL, STOP, TERM…
        signal: String,
    },
    /// Any `reckon` command line.
    Reckon(Vec<String>),
    /// SIGKILL the daemon itself (then: no orphan, and a new daemon starts the stack again).
    KillDaemon,
}

/// One injection.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(try_from = "InjectTable")]
pub struct Inject {
    /// Time from the start of the drive [s].
    pub at_s: f64,
    /// What it does.
    pub action: Action,
    /// Do it this many times.
    pub repeat: u32,
    /// Apart by this much [ms].
    pub every_ms: u64,
}

/// An `[[inject]]` table as written: exactly one of `kill`, `reckon`, `kill_daemon`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct InjectTable {
    at_s: f64,
    kill: Option<String>,
    signal: Option<String>,
    reckon: Option<Vec<String>>,
    #[serde(default)]
    kill_daemon: bool,
    #[serde(default = "one")]
    repeat: u32,
    #[serde(default)]
    every_ms: u64,
}

fn one() -> u32 {
    1
}

impl TryFrom<InjectTable> for Inject {
    type Error = String;

    fn try_from(table: InjectTable) -> Result<Self, String> {
        if !(table.at_s.is_finite() && table.at_s >= 0.0) {
            return Err(format!("at_s must be a time ≥ 0 [s], got {}", table.at_s));
        }
        if table.signal.is_some() && table.kill.is_none() {
            return Err("signal is for kill".into());
        }
        let action = match (table.kill, table.reckon, table.kill_daemon) {
            (Some(service), None, false) => Action::Kill {
                service,
                signal: table.signal.unwrap_or_else(|| "KILL".into()),
            },
            (None, Some(args), false) if !args.is_empty() => Action::Reckon(args),
            (None, None, true) => Action::KillDaemon,
            _ => {
                return Err(
                    "each [[inject]] needs exactly one of kill, reckon (a non-empty \
                            command line), kill_daemon = true"
                        .into(),
                );
            }
        };
        Ok(Self {
            at_s: table.at_s,
            action,
            repeat: table.repeat,
            every_ms: table.every_ms,
        })
    }
}

/// What must hold.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Check {
    /// Back with a new pid after the faults.
    pub restarted: Vec<String>,
    /// Marked failed (restart intensity exceeded), escalated, robot stopped.
    pub failed: Vec<String>,
    /// Whenever the controller or the estimator is gone longer than this, the robot must
    /// stop within it [ms].
    pub robot_stops_within_ms: Option<f64>,
    /// The fused pose across an estimator restart continues within this [m].
    pub pose_continuous_m: Option<f64>,
    /// What the log may miss.
    pub log_loss: LogLoss,
    /// Counters that must grow during the run.
    pub counters: Vec<Counter>,
    /// Text the services' output must contain.
    pub output_contains: Vec<String>,
    /// At the end the fused pose is within this of the simulator's truth [m].
    pub truth_error_max_m: Option<f64>,
    /// The serial link went down during the run and was up again at the end.
    pub link_lost: bool,
    /// Services that must keep their process through the faults (not restarted).
    pub kept: Vec<String>,
    /// The log holds at least this many samples.
    pub log_min_samples: u64,
}

/// What the union of the log files may miss.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LogLoss {
    /// No sequence gap at all.
    #[default]
    None,
    /// Only gaps the logger recorded as lost.
    Recorded,
    /// Not checked (the fault makes loss expected, e.g. the simulator's own restart).
    Any,
}

/// A counter of the stack's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Counter {
    /// `create2/sensors.bad_frames`: frames the serial driver rejected.
    BadFrames,
    /// `odometry/fused.glitches_rejected`: encoder glitches the estimator rejected.
    GlitchesRejected,
    /// `odometry/fused.compass_rejected`: compass samples the estimator did not fuse.
    CompassRejected,
}

impl Scenario {
    /// Reads a scenario file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// Parses a scenario file's text.
    pub fn parse(text: &str) -> Result<Self, toml::de::Error> {
        toml::from_str(text)
    }
}

/// The scenario files of `tests/scenarios/`, sorted by name.
pub fn files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("tests/scenarios")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inject(table: &str) -> Result<Inject, String> {
        let text = format!("fault = \"f\"\nexpect = \"e\"\n[[inject]]\n{table}");
        Scenario::parse(&text)
            .map(|s| s.inject[0].clone())
            .map_err(|e| e.to_string())
    }

    #[test]
    fn an_injection_is_one_typed_action() {
        let kill = inject("at_s = 1.5\nkill = \"odometry\"\nrepeat = 3\nevery_ms = 300").unwrap();
        assert_eq!(
            kill.action,
            Action::Kill {
                service: "odometry".into(),
                signal: "KILL".into()
            }
        );
        assert_eq!((kill.at_s, kill.repeat, kill.every_ms), (1.5, 3, 300));
        let stop = inject("at_s = 1\nkill = \"logger\"\nsignal = \"STOP\"").unwrap();
        assert!(matches!(stop.action, Action::Kill { signal, .. } if signal == "STOP"));
        let reckon = inject("at_s = 0\nreckon = [\"fault\", \"serial\", \"unplug\"]").unwrap();
        assert_eq!(
            reckon.action,
            Action::Reckon(vec!["fault".into(), "serial".into(), "unplug".into()])
        );
        assert_eq!(
            inject("at_s = 2\nkill_daemon = true").unwrap().action,
            Action::KillDaemon
        );
        assert_eq!(inject("at_s = 2\nkill = \"x\"").unwrap().repeat, 1);
    }

    #[test]
    fn an_injection_with_none_or_two_actions_or_a_bad_time_is_refused() {
        for (table, says) in [
            ("at_s = 1", "exactly one"),
            (
                "at_s = 1\nkill = \"odometry\"\nkill_daemon = true",
                "exactly one",
            ),
            (
                "at_s = 1\nkill = \"odometry\"\nreckon = [\"down\"]",
                "exactly one",
            ),
            ("at_s = 1\nreckon = []", "exactly one"),
            ("at_s = 1\nkill_daemon = false", "exactly one"),
            (
                "at_s = 1\nkill_daemon = true\nsignal = \"STOP\"",
                "signal is for kill",
            ),
            ("at_s = -1\nkill_daemon = true", "at_s"),
            ("at_s = nan\nkill_daemon = true", "at_s"),
            ("at_s = 1\nkill_daemon = true\nkil = \"x\"", "unknown field"),
        ] {
            let error = inject(table).unwrap_err();
            assert!(error.contains(says), "{table:?}: {error}");
        }
    }

    #[test]
    fn every_shipped_scenario_parses() {
        let files = files();
        assert!(files.len() >= 10, "{} scenario files", files.len());
        for file in files {
            Scenario::load(&file).unwrap();
        }
    }
}
