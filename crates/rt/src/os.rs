//! The operating-system calls of the real-time thread: the monotonic clock, absolute
//! sleeps, `SCHED_FIFO`, `mlockall` and CPU affinity. The only `unsafe` in the crate,
//! each call a thin checked wrapper over libc.
#![allow(unsafe_code)]

use std::io;

/// `clock_gettime(CLOCK_MONOTONIC)` in nanoseconds.
#[inline]
pub(crate) fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on
    // Linux, so the call cannot fail (and a failure would leave ts at 0, not UB).
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until `deadline_ns`, resumed
/// after signals (EINTR) so that a signal never shortens a period.
#[inline]
pub(crate) fn sleep_until_monotonic_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remainder pointer
        // is unused and may be NULL.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number instead of setting errno.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Puts the calling thread in `SCHED_FIFO` at `priority` (1..=99).
pub(crate) fn set_fifo(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread; `param` is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::from_raw_os_error(rc))
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`, then touches `stack_bytes` of stack so the
/// pages the loop will use are resident before the first tick.
pub(crate) fn lock_memory(stack_bytes: usize) -> io::Result<()> {
    // SAFETY: mlockall takes only flags and has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    prefault_stack(stack_bytes);
    Ok(())
}

#[inline(never)]
fn prefault_stack(bytes: usize) {
    // 64 KiB at most: the loop's frames are small, and the thread's stack is larger.
    let mut buf = [0u8; 64 * 1024];
    let n = bytes.min(buf.len());
    for i in (0..n).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&buf);
}

/// Pins the calling thread to one CPU.
pub(crate) fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("CPU {cpu} is beyond the largest CPU number the system supports"),
        ));
    }
    // SAFETY: cpu_set_t is plain data for which all-zero is the empty set; CPU_SET
    // writes inside it because cpu < CPU_SETSIZE (checked above); tid 0 is the calling
    // thread, and the size passed is the set's own.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Sets the calling thread's timer slack to 1 ns (`PR_SET_TIMERSLACK`). A normal
/// thread's sleeps may end up to 50 µs late by default so the kernel can batch
/// wake-ups; a `SCHED_FIFO` thread has no slack, and a loop that could not get
/// `SCHED_FIFO` should not add it either.
pub(crate) fn minimal_timer_slack() -> io::Result<()> {
    // SAFETY: prctl(PR_SET_TIMERSLACK, n) takes an integer and touches no memory.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}
