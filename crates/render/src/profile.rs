//! The thesis's table 2 as a feature: where the render's time goes.

use coray_accel::{clock, TraceStats};
use std::fmt::Write;

/// Time per phase. Traversal and intersection times are summed over threads (CPU seconds);
/// "other" is the rest of the threads' time in tiles (camera rays, shading, profiler overhead)
/// plus loading.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Profile {
    pub enabled: bool,
    pub load_seconds: f64,
    pub render_wall_seconds: f64,
    pub primary_traversal: f64,
    pub primary_intersection: f64,
    pub shadow_traversal: f64,
    pub shadow_intersection: f64,
    pub other: f64,
    pub stats: [TraceStats; 2],
}

impl Profile {
    pub fn new(load: f64, wall: f64, tile_ticks: u64, stats: &[TraceStats; 2], enabled: bool) -> Profile {
        let spt = if enabled { clock::seconds_per_tick() } else { 0.0 };
        let s = |t: u64| t as f64 * spt;
        let pi = s(stats[0].isect_ticks);
        let pt = s(stats[0].trace_ticks) - pi;
        let si = s(stats[1].isect_ticks);
        // Shadow traces run inside primary-ray shading, outside the primary trace's timer.
        let st = s(stats[1].trace_ticks) - si;
        let other = (s(tile_ticks) - s(stats[0].trace_ticks) - s(stats[1].trace_ticks)).max(0.0) + load;
        Profile {
            enabled,
            load_seconds: load,
            render_wall_seconds: wall,
            primary_traversal: pt.max(0.0),
            primary_intersection: pi,
            shadow_traversal: st.max(0.0),
            shadow_intersection: si,
            other,
            stats: *stats,
        }
    }

    /// The table, with each phase's share of the total.
    pub fn table(&self) -> String {
        let mut o = String::new();
        let total = self.primary_traversal
            + self.primary_intersection
            + self.shadow_traversal
            + self.shadow_intersection
            + self.other;
        let pct = |v: f64| if total > 0.0 { 100.0 * v / total } else { 0.0 };
        let _ = writeln!(o, "{:<34} {:>10} {:>7}", "phase", "seconds", "share");
        for (name, v) in [
            ("grid traversal, primary rays", self.primary_traversal),
            ("intersection tests, primary rays", self.primary_intersection),
            ("grid traversal, shadow rays", self.shadow_traversal),
            ("intersection tests, shadow rays", self.shadow_intersection),
            ("other (load, shading, overhead)", self.other),
        ] {
            let _ = writeln!(o, "{name:<34} {v:>10.3} {:>6.1}%", pct(v));
        }
        let _ = writeln!(
            o,
            "(CPU seconds summed over threads; load {:.3} s, render wall {:.3} s)",
            self.load_seconds, self.render_wall_seconds
        );
        for (name, s) in [("primary", &self.stats[0]), ("shadow", &self.stats[1])] {
            let _ = writeln!(
                o,
                "{name:>8} rays: {} ({} hit), {} triangle tests ({:.1} per ray), {} mesh voxels, {} scene voxels",
                s.rays,
                s.hits,
                s.tests,
                s.tests as f64 / s.rays.max(1) as f64,
                s.mesh_voxels,
                s.scene_voxels
            );
        }
        o
    }
}
