//! What the kernel will grant this process: `SCHED_FIFO`, `mlockall`, a CPU.
//!
//! The real-time tests predict whether each setting the loop asks for must be
//! applied or must be refused, from the same facts the kernel decides by (the
//! effective capabilities and the resource limits in `/proc/self`), so that a test
//! run as root fails when `SCHED_FIFO` is refused, instead of accepting either
//! outcome. Read from `/proc`, not through system calls: nothing here is unsafe.

/// `CAP_IPC_LOCK`: lock any amount of memory.
const CAP_IPC_LOCK: u32 = 14;
/// `CAP_SYS_NICE`: any real-time priority.
const CAP_SYS_NICE: u32 = 23;
/// `CAP_SYS_ADMIN`: mount a filesystem, among much else.
const CAP_SYS_ADMIN: u32 = 21;

/// Whether the process's effective capabilities hold `cap`.
fn has_capability(cap: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << cap) != 0)
}

/// A resource limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Limit {
    Unlimited,
    At(u64),
}

/// The soft limit named `name` in `/proc/self/limits`, if it is listed.
fn soft_limit(name: &str) -> Option<Limit> {
    let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = limits.lines().find(|l| l.starts_with(name))?;
    match line[name.len()..].split_whitespace().next()? {
        "unlimited" => Some(Limit::Unlimited),
        n => n.parse().ok().map(Limit::At),
    }
}

/// Whether this process may mount a filesystem (a tmpfs of a given size, to fill a
/// disk for real): `CAP_SYS_ADMIN` in its effective set, which root in an
/// unprivileged container lacks.
pub fn may_mount() -> bool {
    has_capability(CAP_SYS_ADMIN)
}

/// Whether `sched_setscheduler(SCHED_FIFO, priority)` must succeed: with
/// `CAP_SYS_NICE`, or with `RLIMIT_RTPRIO` at or above the priority.
pub fn may_run_fifo(priority: i32) -> bool {
    has_capability(CAP_SYS_NICE)
        || match soft_limit("Max realtime priority") {
            Some(Limit::Unlimited) => true,
            Some(Limit::At(max)) => max >= priority as u64,
            None => false,
        }
}

/// Whether `mlockall(MCL_CURRENT | MCL_FUTURE)` must succeed: with `CAP_IPC_LOCK`,
/// or with no limit on locked memory. (A finite limit large enough for the
/// process would do too; the tests that need a prediction do not rely on one.)
pub fn may_lock_all_memory() -> bool {
    has_capability(CAP_IPC_LOCK) || soft_limit("Max locked memory") == Some(Limit::Unlimited)
}

/// Whether the process may run on CPU `cpu` (`Cpus_allowed_list`).
pub fn may_run_on_cpu(cpu: usize) -> bool {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return false;
    };
    let Some(list) = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
    else {
        return false;
    };
    list.trim().split(',').any(|range| {
        let mut ends = range.splitn(2, '-').map(|n| n.trim().parse::<usize>());
        match (ends.next(), ends.next()) {
            (Some(Ok(a)), None) => a == cpu,
            (Some(Ok(a)), Some(Ok(b))) => (a..=b).contains(&cpu),
            _ => false,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    // The facts read here agree with the kernel's own answer for this process: a
    // process may always run on a CPU it is running on.
    #[test]
    fn the_cpus_allowed_hold_the_current_one() {
        let allowed: Vec<usize> = (0..1024).filter(|&c| may_run_on_cpu(c)).collect();
        assert!(!allowed.is_empty());
        let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
        // Field 39 is the CPU last run on; the command (field 2) may hold spaces,
        // so count from after its closing parenthesis.
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        let cpu: usize = after.split_whitespace().nth(36).unwrap().parse().unwrap();
        assert!(allowed.contains(&cpu), "{cpu} not in {allowed:?}");
    }

    #[test]
    fn limits_are_read_by_name() {
        // The soft limit on open files is finite on every Linux system.
        assert!(matches!(soft_limit("Max open files"), Some(Limit::At(n)) if n > 0));
        assert_eq!(soft_limit("No such limit"), None);
    }
}
