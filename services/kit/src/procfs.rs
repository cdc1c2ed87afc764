//! A process's CPU time, resident memory and sleeps from `/proc` (for `reckon top`, the
//! benchmarks and the tests that count wake-ups).

use std::path::Path;

/// CPU time of a process so far [s] (utime + stime, in 10 ms clock ticks).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses: the fields start after the last ')'.
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Resident set size [KiB].
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Voluntary context switches in one thread's `/proc/…/status` file (e.g.
/// `/proc/thread-self/status`): how often that thread went to sleep and was woken.
pub fn voluntary_switches_in(status: &Path) -> Option<u64> {
    std::fs::read_to_string(status)
        .ok()?
        .lines()
        .find_map(|line| line.strip_prefix("voluntary_ctxt_switches:"))?
        .trim()
        .parse()
        .ok()
}

/// Voluntary context switches of every thread of `pid` so far.
pub fn voluntary_switches(pid: u32) -> Option<u64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    Some(
        tasks
            .flatten()
            .filter_map(|task| voluntary_switches_in(&task.path().join("status")))
            .sum(),
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn this_process_has_cpu_time_and_memory() {
        let pid = std::process::id();
        assert!(super::cpu_seconds(pid).is_some());
        assert!(super::rss_kib(pid).is_some_and(|kib| kib > 0));
        assert_eq!(super::cpu_seconds(u32::MAX), None);
        assert!(super::voluntary_switches(pid).is_some());
        assert_eq!(super::voluntary_switches(u32::MAX), None);
    }
}
