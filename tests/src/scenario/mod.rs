//! Fault-injection scenarios: a file per case (`tests/scenarios/*.toml`) says how to start the
//! stack, what to drive, which faults to inject when, and what must hold; [`run`] executes one
//! against the real binaries on the simulator and returns its result row.
//!
//! - [`file`]: the file format (the injection an [`Action`] enum);
//! - `runner`: the stack up, the drive, the faults on time, the settling;
//! - `judges`: what must hold, judged on the timeline recorded;
//! - `table`: the result table.
//!
//! A scenario file, all keys but `fault` and `expect` optional:
//!
//! ```toml
//! fault = "SIGKILL of the estimator while driving"      # the table's FAULT column
//! expect = "robot stops or estimator back in time; pose continues within 1 cm; log complete"
//! small_fs_kib = 192                                   # a tmpfs at {scenario_dir}/small-fs
//! [config.services.logger]                             # merged over config/sim.toml
//! args = ["--dir", "{scenario_dir}/small-fs"]
//! [drive]                                              # a heading held while driving
//! heading_deg = 0.0
//! speed_mm_s = 200.0
//! seconds = 6.0
//! [[inject]]                                           # at a time from the drive's start:
//! at_s = 2.0
//! kill = "odometry"                                    # a signal through `reckon fault kill`
//! signal = "KILL"                                      # (default KILL; STOP freezes it)
//! # or: reckon = ["fault", "serial", "garbage", "--rate", "0.01", "--for", "2000"]
//! # or: kill_daemon = true  (then: no orphan, and a new daemon starts the stack again)
//! # repeat = 5, every_ms = 300 (the same injection again)
//! [check]
//! restarted = ["odometry"]             # back with a new pid; restart latency recorded
//! robot_stops_within_ms = 400          # whenever the control chain is gone longer than that
//! pose_continuous_m = 0.01             # fused pose across the estimator's restart
//! failed = ["heading-controller"]      # marked failed, escalated, the robot stopped
//! log_loss = "none"                    # none | recorded (loss the logger recorded) | any
//! counters = ["bad_frames"]            # counters that must grow (see `Counter`)
//! output_contains = ["No space left"]  # in the services' output (through reckond)
//! truth_error_max_m = 0.05             # fused pose vs the simulator's truth at the end
//! link_lost = true                     # the serial link went down and came back
//! kept = ["serial-driver"]             # not restarted (same pid)
//! log_min_samples = 1000               # the log holds at least this many samples
//! ```
//!
//! Every scenario also checks that no process panicked and, unless `failed` is given, that
//! every service runs at the end.

mod file;
mod judges;
mod runner;
mod table;

pub use file::{Action, BadInput, Check, Counter, Drive, Inject, LogLoss, Scenario, files};
pub use runner::{service_pids, start_daemon};
pub use table::table;

use crate::Harness;
use std::path::Path;
use std::time::Duration;

/// The result row of one scenario.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    /// File stem.
    pub name: String,
    /// From the file.
    pub fault: String,
    /// From the file.
    pub expect: String,
    /// What failed; empty = passed.
    pub failures: Vec<String>,
    /// Figures measured, for the table.
    pub figures: Vec<String>,
    /// Restart latencies seen [ms].
    pub restart_latencies_ms: Vec<f64>,
    /// Why it could not run here (e.g. no permission to mount), if so.
    pub skipped: Option<String>,
}

impl Outcome {
    /// Passed?
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }

    /// The RESULT column.
    pub fn result(&self) -> &'static str {
        match (&self.skipped, self.passed()) {
            (_, false) => "FAIL",
            (Some(_), true) => "skip",
            (None, true) => "pass",
        }
    }
}

/// Runs one scenario file end to end.
pub fn run(path: &Path) -> Outcome {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut outcome = Outcome {
        name: name.clone(),
        ..Outcome::default()
    };
    let scenario = match Scenario::load(path) {
        Ok(s) => s,
        Err(error) => {
            outcome.failures.push(format!("{error:#}"));
            return outcome;
        }
    };
    outcome.fault = scenario.fault.clone();
    outcome.expect = scenario.expect.clone();
    let watchdog = Duration::from_secs_f64(90.0 + scenario.drive.seconds * 2.0);
    let harness = Harness::new(&format!("sc_{name}"), watchdog);
    if let Err(error) = runner::execute(&harness, &scenario, &mut outcome) {
        outcome.failures.push(format!("{error:#}"));
    }
    outcome
}
