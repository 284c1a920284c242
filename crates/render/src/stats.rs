//! The thesis's measurements as a feature: the batch statistics of its table 3, time per phase,
//! bytes per task, and what fixed-size transfers (the Mithal limitation, thesis 3.1) would
//! have cost.

use crate::camera::Camera;
use crate::deferred::{DeferredOptions, DeferredStats};
use crate::direct::RenderOptions;
use coray_accel::Scene;
use coray_coproc::protocol::Program;
use coray_coproc::{CoprocError, Coprocessor};
use std::fmt::Write;

/// Figures summarised from a deferred run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Mesh voxels that primary rays waited on (one batch each before any split), over waves.
    pub primary_voxels: u64,
    /// The batch unit the voxel figures count (`"voxel"` or `"treelet"`).
    pub unit: &'static str,
    pub primary_batches: u64,
    pub primary_avg_rays: f64,
    pub primary_avg_tris: f64,
    pub primary_max_rays: u64,
    pub primary_max_tris: u64,
    pub shadow_batches: u64,
    pub shadow_avg_rays: f64,
    pub shadow_avg_tris: f64,
    pub largest_batch_bytes: u64,
    pub tasks: u64,
    pub primary_waves: u32,
    pub shadow_waves: u32,
    pub bytes_to: u64,
    pub bytes_from: u64,
    pub max_task_bytes_to: u64,
    pub max_task_bytes_from: u64,
    /// Bytes of triangles the co-processor held, sent once rather than in the tasks (0: the
    /// tasks carried them).
    pub held_bytes: u64,
    /// Bytes moved if every task sent and received a whole fixed-size buffer.
    pub fixed_buffer_bytes: u64,
    pub tests: u64,
    /// Mesh voxels and scene voxels the host walked through (primary and shadow rays; the
    /// direct tracer on the same grids walks the same).
    pub mesh_voxels: u64,
    pub scene_voxels: u64,
    pub coproc_seconds: f64,
    /// Host time and waiting time, summed over the lanes (host threads tracing bands at once).
    pub host_seconds: f64,
    pub wait_seconds: f64,
    /// The host time by step (summed over lanes).
    pub host_phases: crate::deferred::HostPhases,
    pub lanes: u32,
    /// Clock cycles, where the co-processor counts them (the RTL simulation).
    pub cycles: Option<CycleSummary>,
    /// The clock the cycle counts are projected at, in MHz.
    pub clock_mhz: f64,
}

/// Where a cycle-accurate co-processor's clock went, summed over the tasks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CycleSummary {
    /// From start to done, over all tasks.
    pub total: u64,
    /// By phase (see [`coray_coproc::BatchCycles`]).
    pub phases: coray_coproc::BatchCycles,
    /// Ray-triangle tests per cycle (at most the number of pipelines).
    pub tests_per_cycle: f64,
}

/// The clock cycle counts are projected at unless told otherwise: the FPGA design's target
/// (docs/fpga.md gives the clock place-and-route reaches).
pub const DEFAULT_CLOCK_MHZ: f64 = 100.0;

/// The bus the thesis measured: 8 MB moved in about 12 ms (thesis 2.8.4), in bytes per second.
pub const THESIS_BUS_BYTES_PER_SECOND: f64 = 8.0 * 1048576.0 / 0.012;

impl CycleSummary {
    /// Seconds the co-processor would take at `mhz`.
    pub fn seconds_at(&self, mhz: f64) -> f64 {
        self.total as f64 / (mhz * 1e6)
    }
}

impl Summary {
    pub fn new(s: &DeferredStats, task_bytes: usize) -> Summary {
        let mut m = Summary {
            primary_voxels: s.primary_voxels,
            unit: if s.unit.is_empty() { "voxel" } else { s.unit },
            largest_batch_bytes: s.largest_batch_bytes,
            held_bytes: s.held_bytes,
            clock_mhz: DEFAULT_CLOCK_MHZ,
            ..Default::default()
        };
        let (mut pr, mut pt, mut sr, mut stt) = (0u64, 0u64, 0u64, 0u64);
        for b in &s.batches {
            if b.program == Program::ClosestHit {
                m.primary_batches += 1;
                pr += b.rays as u64;
                pt += b.tris as u64;
                m.primary_max_rays = m.primary_max_rays.max(b.rays as u64);
                m.primary_max_tris = m.primary_max_tris.max(b.tris as u64);
            } else {
                m.shadow_batches += 1;
                sr += b.rays as u64;
                stt += b.tris as u64;
            }
        }
        let avg = |a: u64, n: u64| if n > 0 { a as f64 / n as f64 } else { 0.0 };
        m.primary_avg_rays = avg(pr, m.primary_batches);
        m.primary_avg_tris = avg(pt, m.primary_batches);
        m.shadow_avg_rays = avg(sr, m.shadow_batches);
        m.shadow_avg_tris = avg(stt, m.shadow_batches);
        m.tasks = s.tasks.len() as u64;
        m.primary_waves = s.waves[0];
        m.shadow_waves = s.waves[1];
        for t in &s.tasks {
            m.bytes_to += t.bytes_in;
            m.bytes_from += t.bytes_out;
            m.max_task_bytes_to = m.max_task_bytes_to.max(t.bytes_in);
            m.max_task_bytes_from = m.max_task_bytes_from.max(t.bytes_out);
            m.tests += t.tests;
            m.coproc_seconds += t.busy_seconds;
        }
        m.fixed_buffer_bytes = 2 * m.tasks * task_bytes as u64;
        let counted: Vec<_> = s.tasks.iter().filter_map(|t| t.cycles).collect();
        if !counted.is_empty() && counted.len() == s.tasks.len() {
            let mut c = CycleSummary::default();
            for (total, p) in counted {
                c.total += total;
                c.phases += p;
            }
            c.tests_per_cycle = m.tests as f64 / c.total.max(1) as f64;
            m.cycles = Some(c);
        }
        m.host_seconds = s.host_seconds;
        m.wait_seconds = s.wait_seconds;
        m.host_phases = s.host_phases;
        m.mesh_voxels = s.mesh_voxels;
        m.scene_voxels = s.scene_voxels;
        m.lanes = s.lanes.max(1);
        m
    }

    /// The table as printed by `coray stats`.
    pub fn table(&self) -> String {
        let mut o = String::new();
        let mut row = |k: &str, v: String| {
            let _ = writeln!(o, "{k:<44} {v:>16}");
        };
        row(&format!("{}s hit by primary rays", self.unit), self.primary_voxels.to_string());
        row("primary batches (after splits)", self.primary_batches.to_string());
        row("average triangles per batch (primary)", format!("{:.1}", self.primary_avg_tris));
        row("average rays per batch (primary)", format!("{:.1}", self.primary_avg_rays));
        row("maximal triangles per batch (primary)", self.primary_max_tris.to_string());
        row("maximal rays per batch (primary)", self.primary_max_rays.to_string());
        row("largest batch", format!("{} bytes", self.largest_batch_bytes));
        row("shadow batches", self.shadow_batches.to_string());
        row(
            "average rays / triangles per shadow batch",
            format!("{:.1} / {:.1}", self.shadow_avg_rays, self.shadow_avg_tris),
        );
        row("tasks", self.tasks.to_string());
        row("waves (primary / shadow)", format!("{} / {}", self.primary_waves, self.shadow_waves));
        let mb = |b: u64| format!("{:.2} MB", b as f64 / 1e6);
        row("sent to the co-processor", mb(self.bytes_to));
        row("received from the co-processor", mb(self.bytes_from));
        row(
            "triangles held by the co-processor",
            if self.held_bytes > 0 { mb(self.held_bytes) } else { "none (in the tasks)".into() },
        );
        row(
            "per task, average sent / received",
            format!(
                "{:.0} / {:.0} B",
                self.bytes_to as f64 / self.tasks.max(1) as f64,
                self.bytes_from as f64 / self.tasks.max(1) as f64
            ),
        );
        row(
            "per task, largest sent / received",
            format!("{} / {} B", self.max_task_bytes_to, self.max_task_bytes_from),
        );
        row("fixed-size buffers would move", mb(self.fixed_buffer_bytes));
        let ours = self.bytes_to + self.bytes_from;
        row(
            "  of which wasted",
            format!(
                "{} ({:.1}%)",
                mb(self.fixed_buffer_bytes.saturating_sub(ours)),
                100.0 * self.fixed_buffer_bytes.saturating_sub(ours) as f64
                    / self.fixed_buffer_bytes.max(1) as f64
            ),
        );
        row("ray-triangle tests", self.tests.to_string());
        row("mesh voxels / scene voxels walked", format!("{} / {}", self.mesh_voxels, self.scene_voxels));
        row("co-processor busy", format!("{:.3} s", self.coproc_seconds));
        row(
            "co-processor tests per second",
            format!("{:.1} M", self.tests as f64 / self.coproc_seconds.max(1e-9) / 1e6),
        );
        if let Some(c) = &self.cycles {
            row("co-processor clock cycles", c.total.to_string());
            let pct = |x: u64| format!("{x} ({:.1}%)", 100.0 * x as f64 / c.total.max(1) as f64);
            row("  decoding header and control words", pct(c.phases.decode));
            row("  loading rays", pct(c.phases.rays));
            row("  streaming triangles, intersecting", pct(c.phases.tris));
            row("  draining the pipelines", pct(c.phases.drain));
            row("  writing results", pct(c.phases.write));
            row("ray-triangle tests per cycle", format!("{:.3}", c.tests_per_cycle));
            let mhz = self.clock_mhz;
            row(&format!("projected co-processor time at {mhz} MHz"), format!("{:.4} s", c.seconds_at(mhz)));
            row(
                &format!("projected tests per second at {mhz} MHz"),
                format!("{:.1} M", c.tests_per_cycle * mhz),
            );
            row(
                "bus transfers at 8 MB per 12 ms (thesis)",
                format!("{:.4} s", (self.bytes_to + self.bytes_from) as f64 / THESIS_BUS_BYTES_PER_SECOND),
            );
        }
        let summed = if self.lanes > 1 { format!(" ({} lanes, summed)", self.lanes) } else { String::new() };
        row(&format!("host: walking rays, packing tasks{summed}"), format!("{:.3} s", self.host_seconds));
        for (_, k, v) in self.host_phases.steps() {
            row(&format!("  {k}"), format!("{v:.3} s"));
        }
        row(&format!("host: waiting for the co-processor{summed}"), format!("{:.3} s", self.wait_seconds));
        o
    }
}

/// The time per phase of a deferred render (the analogue of table 2). With several lanes the
/// host and waiting times are sums over lanes that ran at once, so they are not parts of the
/// wall time.
pub fn phase_table(s: &DeferredStats, wall: f64) -> String {
    let busy: f64 = s.tasks.iter().map(|t| t.busy_seconds).sum();
    let mut o = String::new();
    let lanes = s.lanes.max(1);
    let summed = if lanes > 1 { format!(", {lanes} lanes summed") } else { String::new() };
    let _ = writeln!(o, "{:<52} {:>10}", "phase (deferred)", "seconds");
    let _ =
        writeln!(o, "{:<52} {:>10.3}", format!("host: walking rays, packing tasks{summed}"), s.host_seconds);
    for (_, k, v) in s.host_phases.steps() {
        let _ = writeln!(o, "{:<52} {:>10.3}", format!("  {k}"), v);
    }
    let _ =
        writeln!(o, "{:<52} {:>10.3}", format!("host: waiting for the co-processor{summed}"), s.wait_seconds);
    let _ = writeln!(o, "{:<52} {:>10.3}", "co-processor busy (overlaps the host)", busy);
    if lanes == 1 {
        let _ = writeln!(
            o,
            "{:<52} {:>10.3}",
            "other (camera, shading)",
            (wall - s.host_seconds - s.wait_seconds).max(0.0)
        );
    }
    let _ = writeln!(o, "{:<52} {:>10.3}", "wall", wall);
    o
}

/// What [`report`] measured: the tables as text (as `coray stats` prints them), the same
/// figures as JSON fields (as `coray stats --json` writes them, less the scene's path), and the
/// deferred tracer's statistics (for plots).
pub struct StatsReport {
    pub text: String,
    pub json: serde_json::Map<String, serde_json::Value>,
    pub deferred: DeferredStats,
}

/// The thesis's tables for a scene and camera: the direct tracer's time per phase (table 2,
/// unless `direct` is false) and the deferred tracer's batches, transfers and phases on
/// `backend` (table 3 and more; cycles where the backend counts them), with the clock that
/// cycles are projected at.
pub fn report(
    s: &Scene,
    cam: &Camera,
    direct: bool,
    dopts: &DeferredOptions,
    backend: &mut dyn Coprocessor,
    clock_mhz: f64,
) -> Result<StatsReport, CoprocError> {
    let opts = RenderOptions { profile: true, ..Default::default() };
    let mut out = serde_json::Map::new();
    let mut text = String::new();
    out.insert("width".into(), cam.width.into());
    out.insert("height".into(), cam.height.into());
    out.insert("samples_per_pixel".into(), (cam.samples_per_side * cam.samples_per_side).into());
    out.insert("threads".into(), rayon::current_num_threads().into());
    if direct {
        let r = crate::direct::render(s, cam, &opts, &|_| {});
        let p = &r.profile;
        let _ = writeln!(text, "time per phase, direct tracer (thesis table 2):\n{}", p.table());
        out.insert(
            "direct_phases".into(),
            serde_json::json!({
                "grid_traversal_primary": p.primary_traversal, "intersection_primary": p.primary_intersection,
                "grid_traversal_shadow": p.shadow_traversal, "intersection_shadow": p.shadow_intersection,
                "other": p.other, "wall": p.render_wall_seconds,
                "primary_rays": p.stats[0].rays, "shadow_rays": p.stats[1].rays,
                "primary_tests": p.stats[0].tests, "shadow_tests": p.stats[1].tests,
                "primary_mesh_voxels": p.stats[0].mesh_voxels, "shadow_mesh_voxels": p.stats[1].mesh_voxels,
                "primary_scene_voxels": p.stats[0].scene_voxels, "shadow_scene_voxels": p.stats[1].scene_voxels,
            }),
        );
    }
    let t0 = std::time::Instant::now();
    let (_, st) = crate::deferred::render(s, cam, &opts, dopts, backend, &|_| {})?;
    let wall = t0.elapsed().as_secs_f64();
    let mut sum = Summary::new(&st, dopts.task_bytes);
    sum.clock_mhz = clock_mhz;
    let _ = writeln!(
        text,
        "deferred tracer on {} with {}-byte tasks (thesis table 3 and more):\n{}",
        backend.name(),
        dopts.task_bytes,
        sum.table()
    );
    let _ = writeln!(text, "{}", phase_table(&st, wall));
    out.insert("backend".into(), backend.name().into());
    out.insert("task_bytes".into(), dopts.task_bytes.into());
    out.insert(
        "batches".into(),
        serde_json::json!({
            "batch_unit": sum.unit, "voxels_hit_by_primary_rays": sum.primary_voxels, "primary_batches": sum.primary_batches,
            "average_triangles_per_batch": sum.primary_avg_tris, "average_rays_per_batch": sum.primary_avg_rays,
            "maximal_triangles_per_batch": sum.primary_max_tris, "maximal_rays_per_batch": sum.primary_max_rays,
            "largest_batch_bytes": sum.largest_batch_bytes, "shadow_batches": sum.shadow_batches,
            "shadow_average_rays": sum.shadow_avg_rays, "shadow_average_triangles": sum.shadow_avg_tris,
            "tasks": sum.tasks, "primary_waves": sum.primary_waves, "shadow_waves": sum.shadow_waves,
        }),
    );
    out.insert(
        "transfers".into(),
        serde_json::json!({
            "bytes_to_coprocessor": sum.bytes_to, "bytes_from_coprocessor": sum.bytes_from,
            "held_triangle_bytes": sum.held_bytes,
            "fixed_buffer_bytes": sum.fixed_buffer_bytes,
            "fixed_buffer_waste_bytes": sum.fixed_buffer_bytes.saturating_sub(sum.bytes_to + sum.bytes_from),
            "per_task": st.tasks.iter().map(|t| serde_json::json!({
                "program": if t.program == Program::AnyHit { "any_hit" } else { "closest_hit" },
                "batches": t.batches, "rays": t.rays, "triangles": t.tris, "bytes_in": t.bytes_in, "bytes_out": t.bytes_out,
                "tests": t.tests, "busy_seconds": t.busy_seconds,
            })).collect::<Vec<_>>(),
        }),
    );
    out.insert(
        "deferred_phases".into(),
        serde_json::json!({"host": st.host_seconds, "host_by_step": st.host_phases.steps().iter().map(|&(k, _, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(), "wait": st.wait_seconds, "lanes": st.lanes.max(1), "coprocessor_busy": sum.coproc_seconds, "wall": wall, "tests": sum.tests, "mesh_voxels": sum.mesh_voxels, "scene_voxels": sum.scene_voxels}),
    );
    if let Some(c) = &sum.cycles {
        let ph = |p: &coray_coproc::BatchCycles| serde_json::json!({"decode": p.decode, "rays": p.rays, "triangles": p.tris, "drain": p.drain, "results": p.write});
        out.insert(
            "cycles".into(),
            serde_json::json!({
                "total": c.total, "phases": ph(&c.phases), "tests_per_cycle": c.tests_per_cycle,
                "clock_mhz": clock_mhz, "projected_seconds": c.seconds_at(clock_mhz),
                "projected_tests_per_second": c.tests_per_cycle * clock_mhz * 1e6,
                "bus_bytes_per_second": THESIS_BUS_BYTES_PER_SECOND,
                "bus_seconds": (sum.bytes_to + sum.bytes_from) as f64 / THESIS_BUS_BYTES_PER_SECOND,
                "per_batch": st.batches.iter().filter_map(|b| b.cycles.as_deref().map(|c| serde_json::json!({
                    "program": if b.program == Program::AnyHit { "any_hit" } else { "closest_hit" },
                    "rays": b.rays, "triangles": b.tris, "cycles": c.total(), "phases": ph(c),
                }))).collect::<Vec<_>>(),
            }),
        );
    }
    Ok(StatsReport { text, json: out, deferred: st })
}
