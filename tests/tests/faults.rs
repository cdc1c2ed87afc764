//! The fault-injection suite: every scenario file of `tests/scenarios/` run against the real
//! stack on the simulator, a few at a time, then one table of scenario, fault, expectation and
//! result (with what was measured).
//!
//! One scenario: `RECKON_SCENARIOS=sigkill-odometry cargo test --release -p reckon-tests
//! --test faults -- --nocapture` (a comma-separated list of name fragments).

use reckon_tests::scenario;
use std::io::Write;
use std::sync::{Arc, Mutex};

#[test]
fn every_fault_scenario_holds_its_expectations() {
    let filter: Vec<String> = std::env::var("RECKON_SCENARIOS")
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    let files: Vec<_> = scenario::files()
        .into_iter()
        .filter(|f| {
            let name = f.file_stem().unwrap().to_string_lossy().to_string();
            filter.is_empty() || filter.iter().any(|want| name.contains(want.as_str()))
        })
        .collect();
    assert!(!files.is_empty(), "no scenario matches {filter:?}");
    // The stacks mostly wait on timers: a few at once fit on two cores.
    let jobs: usize = std::env::var("RECKON_SCENARIO_JOBS")
        .ok()
        .and_then(|j| j.parse().ok())
        .unwrap_or(4);
    let queue = Arc::new(Mutex::new(files.clone()));
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let workers: Vec<_> = (0..jobs.max(1))
        .map(|_| {
            let queue = Arc::clone(&queue);
            let outcomes = Arc::clone(&outcomes);
            std::thread::spawn(move || {
                loop {
                    let Some(file) = queue.lock().unwrap().pop() else {
                        return;
                    };
                    let outcome = scenario::run(&file);
                    eprintln!("scenario {}: {}", outcome.name, outcome.result());
                    outcomes.lock().unwrap().push(outcome);
                }
            })
        })
        .collect();
    for worker in workers {
        worker.join().expect("scenario worker");
    }
    let mut outcomes = outcomes.lock().unwrap().clone();
    outcomes.sort_by(|a, b| a.name.cmp(&b.name));
    let table = scenario::table(&outcomes);
    // Straight to stderr, past the test harness's capture: the table is the suite's report,
    // wanted in the log of a passing run too.
    let _ = writeln!(std::io::stderr(), "\n{table}");
    let failed: Vec<&str> = outcomes
        .iter()
        .filter(|o| !o.passed())
        .map(|o| o.name.as_str())
        .collect();
    assert!(
        failed.is_empty(),
        "{} of {} scenarios failed: {failed:?}",
        failed.len(),
        outcomes.len()
    );
}
