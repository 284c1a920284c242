//! A cheap cycle clock for the profiler: the time-stamp counter on x86-64 (a few nanoseconds a
//! read), `Instant` elsewhere. Ticks are converted to seconds by a calibration against `Instant`.

use std::sync::OnceLock;
use std::time::Instant;

#[inline]
pub fn ticks() -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: RDTSC is available on every x86-64 processor.
        unsafe { core::arch::x86_64::_rdtsc() }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        static START: OnceLock<Instant> = OnceLock::new();
        START.get_or_init(Instant::now).elapsed().as_nanos() as u64
    }
}

/// Seconds per tick, measured once over 20 ms.
pub fn seconds_per_tick() -> f64 {
    static S: OnceLock<f64> = OnceLock::new();
    *S.get_or_init(|| {
        let (t0, c0) = (Instant::now(), ticks());
        while t0.elapsed().as_millis() < 20 {
            std::hint::spin_loop();
        }
        let (dt, dc) = (t0.elapsed().as_secs_f64(), ticks().wrapping_sub(c0));
        if dc == 0 {
            1e-9
        } else {
            dt / dc as f64
        }
    })
}
