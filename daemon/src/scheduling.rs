//! Scheduling from the configuration: each service's policy (`other`, `batch`, `idle`,
//! `fifo`, `rr`), realtime priority, nice value and CPU set, checked when the file is loaded,
//! applied in the child between fork and exec (so every thread it starts inherits it), and read
//! back after the spawn. A realtime policy the daemon may not grant (no `RLIMIT_RTPRIO`, no
//! `CAP_SYS_NICE`) falls back to `other`; the supervisor then warns once.

use reckon_ipc_types::sched_policy;
use serde::Deserialize;

/// A scheduling policy as written in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// The normal time-sharing policy (`SCHED_OTHER`).
    #[default]
    Other,
    /// Time-sharing for batch work (`SCHED_BATCH`).
    Batch,
    /// Only when nothing else runs (`SCHED_IDLE`).
    Idle,
    /// Realtime, first in first out (`SCHED_FIFO`).
    Fifo,
    /// Realtime, round robin (`SCHED_RR`).
    Rr,
}

impl Policy {
    /// True for `fifo` and `rr`.
    pub fn realtime(self) -> bool {
        matches!(self, Policy::Fifo | Policy::Rr)
    }

    fn libc(self) -> libc::c_int {
        match self {
            Policy::Other => libc::SCHED_OTHER,
            Policy::Batch => libc::SCHED_BATCH,
            Policy::Idle => libc::SCHED_IDLE,
            Policy::Fifo => libc::SCHED_FIFO,
            Policy::Rr => libc::SCHED_RR,
        }
    }

    /// The byte on the wire (`reckon_ipc_types::sched_policy`).
    pub fn wire(self) -> u8 {
        match self {
            Policy::Other => sched_policy::OTHER,
            Policy::Batch => sched_policy::BATCH,
            Policy::Idle => sched_policy::IDLE,
            Policy::Fifo => sched_policy::FIFO,
            Policy::Rr => sched_policy::RR,
        }
    }

    fn from_libc(value: libc::c_int) -> Option<Self> {
        // SCHED_RESET_ON_FORK may be or-ed in.
        match value & !libc::SCHED_RESET_ON_FORK {
            libc::SCHED_OTHER => Some(Policy::Other),
            libc::SCHED_BATCH => Some(Policy::Batch),
            libc::SCHED_IDLE => Some(Policy::Idle),
            libc::SCHED_FIFO => Some(Policy::Fifo),
            libc::SCHED_RR => Some(Policy::Rr),
            _ => None,
        }
    }
}

/// Largest CPU number a CPU set may name.
pub const MAX_CPU: usize = 1023;

/// What a process is asked to run with, checked.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Scheduling {
    /// The policy.
    pub policy: Policy,
    /// Realtime priority 1..=99 (`fifo`, `rr`); 0 otherwise.
    pub priority: u8,
    /// Nice value −20..=19 (`other`, `batch`); 0 otherwise.
    pub nice: i8,
    /// CPUs to run on; empty: all.
    pub cpus: Vec<usize>,
}

impl Scheduling {
    /// Checks the table's keys; on a bad one returns (key, why).
    pub fn new(
        policy: Policy,
        priority: Option<i64>,
        nice: Option<i64>,
        cpus: &[i64],
    ) -> Result<Self, (&'static str, String)> {
        let priority = match (policy.realtime(), priority) {
            (true, Some(p)) if (1..=99).contains(&p) => p as u8,
            (true, Some(p)) => {
                return Err(("sched_priority", format!("{p} is outside 1..=99")));
            }
            (true, None) => {
                return Err((
                    "sched_priority",
                    "a realtime policy (fifo, rr) needs a priority 1..=99".into(),
                ));
            }
            (false, Some(_)) => {
                return Err((
                    "sched_priority",
                    "only the realtime policies (fifo, rr) take a priority".into(),
                ));
            }
            (false, None) => 0,
        };
        let nice = match (policy, nice) {
            (Policy::Other | Policy::Batch, Some(n)) if (-20..=19).contains(&n) => n as i8,
            (Policy::Other | Policy::Batch, Some(n)) => {
                return Err(("nice", format!("{n} is outside -20..=19")));
            }
            (_, Some(_)) => {
                return Err((
                    "nice",
                    "only the policies other and batch take a nice value".into(),
                ));
            }
            (_, None) => 0,
        };
        let mut checked = Vec::with_capacity(cpus.len());
        for &cpu in cpus {
            if !(0..=MAX_CPU as i64).contains(&cpu) {
                return Err(("cpus", format!("CPU {cpu} is outside 0..={MAX_CPU}")));
            }
            if checked.contains(&(cpu as usize)) {
                return Err(("cpus", format!("CPU {cpu} is listed twice")));
            }
            checked.push(cpu as usize);
        }
        Ok(Self {
            policy,
            priority,
            nice,
            cpus: checked,
        })
    }

    /// "fifo 50", "other", "other nice 5", "batch on 2,3".
    pub fn describe(&self) -> String {
        let mut text = format!("{:?}", self.policy).to_lowercase();
        if self.policy.realtime() {
            text += &format!(" {}", self.priority);
        }
        if self.nice != 0 {
            text += &format!(" nice {}", self.nice);
        }
        if !self.cpus.is_empty() {
            let cpus: Vec<String> = self.cpus.iter().map(usize::to_string).collect();
            text += &format!(" on {}", cpus.join(","));
        }
        text
    }

    /// The libc values, ready for a child between fork and exec (nothing left to allocate).
    pub fn prepare(&self) -> Prepared {
        #[allow(unsafe_code)]
        // SAFETY: cpu_set_t is plain bits; all zeros is the empty set.
        let mut cpus: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &cpu in &self.cpus {
            #[allow(unsafe_code)]
            // SAFETY: cpu ≤ MAX_CPU < CPU_SETSIZE (1024), checked in `new`.
            unsafe {
                libc::CPU_SET(cpu, &mut cpus)
            };
        }
        Prepared {
            policy: self.policy.libc(),
            priority: libc::c_int::from(self.priority),
            nice: libc::c_int::from(self.nice),
            cpus,
            pin: !self.cpus.is_empty(),
        }
    }

    /// Applies it to the daemon itself, which its children do not inherit
    /// (`SCHED_RESET_ON_FORK`; each child gets its own in [`Prepared::apply_to_self`]).
    #[allow(unsafe_code)]
    pub fn apply_to_daemon(&self) -> Result<(), String> {
        let prepared = self.prepare();
        let param = libc::sched_param {
            sched_priority: prepared.priority,
        };
        // SAFETY: plain system calls on this process with valid pointers to locals.
        unsafe {
            if libc::sched_setscheduler(0, prepared.policy | libc::SCHED_RESET_ON_FORK, &param) != 0
            {
                return Err(format!(
                    "cannot run reckond at {}: {} ({})",
                    self.describe(),
                    std::io::Error::last_os_error(),
                    realtime_limit_hint()
                ));
            }
            if libc::setpriority(libc::PRIO_PROCESS, 0, prepared.nice) != 0 {
                return Err(format!("cannot set reckond's nice value {}", self.nice));
            }
            if prepared.pin
                && libc::sched_setaffinity(
                    0,
                    std::mem::size_of::<libc::cpu_set_t>(),
                    &prepared.cpus,
                ) != 0
            {
                return Err(format!("cannot pin reckond to CPUs {:?}", self.cpus));
            }
        }
        Ok(())
    }
}

/// [`Scheduling`] as libc values.
#[derive(Clone, Copy)]
pub struct Prepared {
    policy: libc::c_int,
    priority: libc::c_int,
    nice: libc::c_int,
    cpus: libc::cpu_set_t,
    /// False without a CPU set: the inherited affinity (the unit's CPUAffinity=) stays.
    pin: bool,
}

impl Prepared {
    /// Applies it to the calling process; async-signal-safe (system calls only), for
    /// `pre_exec`. A realtime policy that is refused falls back to `other` (the supervisor
    /// reads back what was granted); a CPU set that is refused is left out.
    #[allow(unsafe_code)]
    pub fn apply_to_self(&self) {
        let param = libc::sched_param {
            sched_priority: self.priority,
        };
        // SAFETY: plain system calls on this process with valid pointers to locals.
        unsafe {
            if libc::sched_setscheduler(0, self.policy, &param) != 0 {
                let normal = libc::sched_param { sched_priority: 0 };
                libc::sched_setscheduler(0, libc::SCHED_OTHER, &normal);
            }
            libc::setpriority(libc::PRIO_PROCESS, 0, self.nice);
            if self.pin {
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.cpus);
            }
        }
    }
}

/// What a process runs with, read back: (policy, priority, nice), `None` when it is gone.
#[allow(unsafe_code)]
pub fn effective(pid: u32) -> Option<(Policy, u8, i8)> {
    let pid = pid as libc::pid_t;
    // SAFETY: plain system calls with valid pointers to locals.
    unsafe {
        let policy = Policy::from_libc(libc::sched_getscheduler(pid))?;
        let mut param = libc::sched_param { sched_priority: 0 };
        if libc::sched_getparam(pid, &mut param) != 0 {
            return None;
        }
        *libc::__errno_location() = 0;
        let nice = libc::getpriority(libc::PRIO_PROCESS, pid as libc::id_t);
        if nice == -1 && *libc::__errno_location() != 0 {
            return None;
        }
        Some((
            policy,
            param.sched_priority.clamp(0, 99) as u8,
            nice.clamp(-20, 19) as i8,
        ))
    }
}

/// Why a realtime policy may have been refused, for the warning.
pub fn realtime_limit_hint() -> String {
    match nix::sys::resource::getrlimit(nix::sys::resource::Resource::RLIMIT_RTPRIO) {
        Ok((soft, _)) if !nix::unistd::geteuid().is_root() => format!(
            "RLIMIT_RTPRIO is {soft} and reckond is not root; raise it (`LimitRTPRIO=` in the unit, `ulimit -r`) or give CAP_SYS_NICE"
        ),
        _ => "the kernel refused it (CAP_SYS_NICE missing, or realtime time is not available to this cgroup)".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_checked_key_by_key() {
        let ok = Scheduling::new(Policy::Fifo, Some(50), None, &[1, 0]).unwrap();
        assert_eq!(ok.describe(), "fifo 50 on 1,0");
        assert_eq!(
            Scheduling::new(Policy::Other, None, Some(5), &[])
                .unwrap()
                .describe(),
            "other nice 5"
        );
        for (policy, priority, nice, cpus, key) in [
            (Policy::Fifo, None, None, vec![], "sched_priority"),
            (Policy::Rr, Some(0), None, vec![], "sched_priority"),
            (Policy::Fifo, Some(100), None, vec![], "sched_priority"),
            (Policy::Other, Some(10), None, vec![], "sched_priority"),
            (Policy::Other, None, Some(20), vec![], "nice"),
            (Policy::Batch, None, Some(-21), vec![], "nice"),
            (Policy::Fifo, Some(10), Some(1), vec![], "nice"),
            (Policy::Idle, None, Some(1), vec![], "nice"),
            (Policy::Other, None, None, vec![-1], "cpus"),
            (Policy::Other, None, None, vec![1024], "cpus"),
            (Policy::Other, None, None, vec![1, 1], "cpus"),
        ] {
            let error = Scheduling::new(policy, priority, nice, &cpus).unwrap_err();
            assert_eq!(
                error.0, key,
                "{policy:?} {priority:?} {nice:?} {cpus:?}: {error:?}"
            );
        }
    }

    #[test]
    fn what_a_child_applies_is_read_back() {
        // In a forked child: policy batch with nice 3 needs no privilege.
        let wanted = Scheduling::new(Policy::Batch, None, Some(3), &[])
            .unwrap()
            .prepare();
        let mut command = std::process::Command::new("sleep");
        command.arg("5");
        #[allow(unsafe_code)]
        // SAFETY: apply_to_self makes system calls only.
        unsafe {
            use std::os::unix::process::CommandExt;
            command.pre_exec(move || {
                wanted.apply_to_self();
                Ok(())
            });
        }
        let mut child = command.spawn().unwrap();
        let seen = effective(child.id());
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(seen, Some((Policy::Batch, 0, 3)));
    }
}
