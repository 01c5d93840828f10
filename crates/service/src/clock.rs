//! Clocks of a run.
//!
//! - [`Schedule`] and [`LatenessStats`] are sans-IO: they turn wake-up and finish times (ns on a
//!   monotonic clock, handed in) into cycle indices, lateness and overrun counts.
//! - [`sleep_until_ns`] sleeps to an absolute deadline with `clock_nanosleep(CLOCK_MONOTONIC,
//!   TIMER_ABSTIME)`, so that sleep error never accumulates: the real-time loop of
//!   [`crate::run`] drives a [`Schedule`] with it on a dedicated thread; [`RtOptions`] asks for
//!   SCHED_FIFO and `mlockall` where permitted and warns clearly where not.

use hdrhistogram::Histogram;

/// Absolute-deadline schedule: cycle `k` is due at `start_ns + k * period_ns`.
///
/// A cycle that wakes after the following deadline has passed is an overrun; the schedule then
/// skips the missed deadlines instead of bursting to catch up, and counts them.
#[derive(Debug, Clone)]
pub struct Schedule {
    start_ns: u64,
    period_ns: u64,
    next_index: u64,
}

/// What one wake-up of the schedule means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleTiming {
    /// Index of the cycle being run.
    pub index: u64,
    /// Its deadline [ns, monotonic].
    pub deadline_ns: u64,
    /// How late the wake-up was against the deadline [ns] (0 if early).
    pub lateness_ns: u64,
    /// Deadlines skipped because the wake-up came after them (0 normally).
    pub skipped: u64,
}

impl Schedule {
    /// A schedule whose cycle 0 is due at `start_ns`. `period_ns` must be > 0 (1 is used if 0).
    pub fn new(start_ns: u64, period_ns: u64) -> Self {
        Self {
            start_ns,
            period_ns: period_ns.max(1),
            next_index: 0,
        }
    }

    /// Period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Deadline of cycle `index` [ns].
    pub fn deadline_ns(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// Deadline of the next cycle to run [ns]: sleep until this.
    pub fn next_deadline_ns(&self) -> u64 {
        self.deadline_ns(self.next_index)
    }

    /// Account a wake-up at `now_ns` for the next cycle.
    pub fn on_wake(&mut self, now_ns: u64) -> CycleTiming {
        let index = self.next_index;
        let deadline_ns = self.deadline_ns(index);
        let lateness_ns = now_ns.saturating_sub(deadline_ns);
        // Deadlines after this one that have also passed are skipped.
        let skipped = lateness_ns / self.period_ns;
        self.next_index = index + 1 + skipped;
        CycleTiming {
            index,
            deadline_ns,
            lateness_ns,
            skipped,
        }
    }
}

/// Lateness and overrun statistics of a periodic loop.
#[derive(Debug, Clone)]
pub struct LatenessStats {
    lateness: Histogram<u64>,
    work: Histogram<u64>,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose work ended after the next deadline, plus deadlines skipped.
    pub overruns: u64,
    /// Deadlines skipped altogether.
    pub skipped: u64,
}

/// A summary of [`LatenessStats`] in seconds, for reports and the `/run/timing` channel.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TimingSummary {
    pub cycles: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub lateness_p50_s: f64,
    pub lateness_p99_s: f64,
    pub lateness_max_s: f64,
    pub work_p50_s: f64,
    pub work_p99_s: f64,
    pub work_max_s: f64,
}

impl Default for LatenessStats {
    fn default() -> Self {
        Self::new()
    }
}

impl LatenessStats {
    /// Empty statistics (1 ns resolution up to 60 s, 3 significant digits).
    pub fn new() -> Self {
        let h =
            || Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds are valid");
        Self {
            lateness: h(),
            work: h(),
            cycles: 0,
            overruns: 0,
            skipped: 0,
        }
    }

    /// Account one cycle: its timing and when its work finished [ns].
    pub fn record(&mut self, timing: &CycleTiming, finished_ns: u64, period_ns: u64) {
        self.cycles += 1;
        self.skipped += timing.skipped;
        let wake_ns = timing.deadline_ns + timing.lateness_ns;
        let next_deadline = timing.deadline_ns + period_ns * (1 + timing.skipped);
        if timing.skipped > 0 || finished_ns > next_deadline {
            self.overruns += 1 + timing.skipped;
        }
        self.lateness.saturating_record(timing.lateness_ns.max(1));
        self.work
            .saturating_record(finished_ns.saturating_sub(wake_ns).max(1));
    }

    /// Percentiles and counts in seconds.
    pub fn summary(&self) -> TimingSummary {
        let s = |h: &Histogram<u64>, q: f64| {
            if h.is_empty() {
                0.0
            } else {
                h.value_at_quantile(q) as f64 * 1e-9
            }
        };
        TimingSummary {
            cycles: self.cycles,
            overruns: self.overruns,
            skipped: self.skipped,
            lateness_p50_s: s(&self.lateness, 0.5),
            lateness_p99_s: s(&self.lateness, 0.99),
            lateness_max_s: if self.lateness.is_empty() {
                0.0
            } else {
                self.lateness.max() as f64 * 1e-9
            },
            work_p50_s: s(&self.work, 0.5),
            work_p99_s: s(&self.work, 0.99),
            work_max_s: if self.work.is_empty() {
                0.0
            } else {
                self.work.max() as f64 * 1e-9
            },
        }
    }
}

/// Real-time options for the dedicated loop thread.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtOptions {
    /// Ask for SCHED_FIFO at this priority (1..=99).
    pub fifo_priority: Option<i32>,
    /// Lock all current and future pages in memory.
    pub mlockall: bool,
}

/// What the real-time set-up obtained; refusals are warnings, not errors.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtGrant {
    pub fifo: bool,
    pub mlockall: bool,
    pub warnings: Vec<String>,
}

/// Apply [`RtOptions`] to the calling thread, warning (tracing) where the system refuses.
pub fn apply_rt_options(opts: &RtOptions) -> RtGrant {
    let mut grant = RtGrant::default();
    if let Some(prio) = opts.fifo_priority {
        let param = libc::sched_param {
            sched_priority: prio.clamp(1, 99),
        };
        // SAFETY: plain syscall on the calling thread with a valid parameter struct.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            grant.fifo = true;
        } else {
            let e = std::io::Error::last_os_error();
            let w = format!(
                "SCHED_FIFO priority {prio} refused ({e}); running with normal scheduling: \
                 run as root or grant CAP_SYS_NICE / an rtprio limit (ulimit -r) for real-time priority"
            );
            tracing::warn!("{w}");
            grant.warnings.push(w);
        }
    }
    if opts.mlockall {
        // SAFETY: plain syscall, no pointers.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            grant.mlockall = true;
        } else {
            let e = std::io::Error::last_os_error();
            let w = format!(
                "mlockall refused ({e}); pages may be swapped: raise the memlock limit (ulimit -l) or run as root"
            );
            tracing::warn!("{w}");
            grant.warnings.push(w);
        }
    }
    grant
}

/// Now on CLOCK_MONOTONIC [ns].
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until the absolute monotonic time `deadline_ns` (restarting after signals).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_time_wakeups_have_no_lateness_and_consecutive_indices() {
        let mut s = Schedule::new(1_000, 100);
        for k in 0..5 {
            let t = s.on_wake(1_000 + k * 100);
            assert_eq!(
                t,
                CycleTiming {
                    index: k,
                    deadline_ns: 1_000 + k * 100,
                    lateness_ns: 0,
                    skipped: 0
                }
            );
        }
    }

    #[test]
    fn deadlines_are_absolute_so_lateness_does_not_accumulate() {
        let mut s = Schedule::new(0, 1_000);
        // Every wake-up 30 ns late: the next deadline still sits on the grid.
        for k in 0..10 {
            let t = s.on_wake(k * 1_000 + 30);
            assert_eq!(t.lateness_ns, 30);
            assert_eq!(s.next_deadline_ns(), (k + 1) * 1_000);
        }
    }

    #[test]
    fn a_wakeup_past_later_deadlines_skips_and_counts_them() {
        let mut s = Schedule::new(0, 1_000);
        s.on_wake(0);
        // Cycle 1 due at 1000 wakes at 3500: deadlines 2000 and 3000 are skipped.
        let t = s.on_wake(3_500);
        assert_eq!((t.index, t.lateness_ns, t.skipped), (1, 2_500, 2));
        assert_eq!(s.next_deadline_ns(), 4_000);
        let mut st = LatenessStats::new();
        st.record(&t, 3_600, 1_000);
        assert_eq!((st.overruns, st.skipped), (3, 2));
    }

    #[test]
    fn work_past_the_next_deadline_is_an_overrun() {
        let mut st = LatenessStats::new();
        let t = CycleTiming {
            index: 0,
            deadline_ns: 0,
            lateness_ns: 10,
            skipped: 0,
        };
        st.record(&t, 900, 1_000);
        assert_eq!(st.overruns, 0);
        st.record(&t, 1_001, 1_000);
        assert_eq!(st.overruns, 1);
        let sum = st.summary();
        assert_eq!(sum.cycles, 2);
        // 3 significant digits of the histogram.
        assert!((sum.lateness_max_s - 10e-9).abs() < 1e-11);
    }
}
