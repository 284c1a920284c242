//! `coray bench`: rays per second for primary and shadow rays, and intersection tests per
//! second, on the generated scenes (and on any scene given), as medians over several runs.

use anyhow::Result;
use coray_accel::Scene;
use coray_coproc::Coprocessor;
use coray_formats::view::read_view;
use coray_render::camera::Camera;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// What to measure: `render` (rays per second of the direct and deferred tracers, the
    /// default) or `kernel` (the co-processor batch kernel against the machine's peak).
    #[arg(value_parser = ["render", "kernel"], default_value = "render")]
    what: String,
    /// Also time the deferred tracer (CPU co-processor) on each scene.
    #[arg(long)]
    deferred: bool,
    /// For `kernel`: also measure this co-processor through the protocol (for example `gpu`),
    /// transfers included.
    #[arg(long, value_enum)]
    backend: Option<crate::Backend>,
    /// Scene files to measure (each needs --view in the same order); default: the generated
    /// dragons and colony scenes.
    #[arg(short, long)]
    scene: Vec<PathBuf>,
    #[arg(short, long)]
    view: Vec<PathBuf>,
    /// Where to generate the default scenes.
    #[arg(long, default_value = "out/bench")]
    dir: PathBuf,
    /// Triangle detail for the generated scenes.
    #[arg(long, default_value_t = 1.0)]
    detail: f32,
    /// Image size for the generated views.
    #[arg(long, default_value_t = 400)]
    width: u32,
    #[arg(long, default_value_t = 300)]
    height: u32,
    /// 0, 1 or 2 (1, 4 or 16 samples per pixel).
    #[arg(long, default_value_t = 1)]
    multisample: u32,
    #[arg(long, default_value_t = 3)]
    runs: usize,
    #[arg(long)]
    threads: Option<usize>,
    /// Structures to measure (repeat to compare them side by side, runs alternating): grid,
    /// bvh, or SCENE,MESH.
    #[arg(long, value_parser = crate::parse_accel, default_value = "bvh")]
    accel: Vec<coray_accel::Accel>,
    /// Also write the results as JSON lines to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// For `kernel`: only these kernel levels (repeat; for example `avx512`, `fast-avx512`);
    /// default: every level this processor runs.
    #[arg(long)]
    level: Vec<String>,
    /// For `kernel`: the any-hit program (shadow rays) instead of closest hit.
    #[arg(long)]
    any_hit: bool,
    /// For `kernel`: rays per batch (the thesis's table 3 has about 900; the colony scene's
    /// small images have 5).
    #[arg(long, default_value_t = 900, value_parser = clap::value_parser!(u32).range(1..=65536))]
    batch_rays: u32,
    /// For `kernel`: triangles per batch.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=65536))]
    batch_tris: u32,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub fn run(a: BenchArgs) -> Result<()> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global()?;
    }
    if a.what == "kernel" {
        return kernel(&a);
    }
    if a.scene.len() != a.view.len() {
        anyhow::bail!("give one --view per --scene");
    }
    let mut cases: Vec<(String, PathBuf, PathBuf)> = Vec::new();
    if a.scene.is_empty() {
        for name in ["dragons", "colony"] {
            let dir = a.dir.join(name);
            let g = coray_gen::generate(name, &dir, a.detail, Some((a.width, a.height, a.multisample)))?;
            cases.push((name.to_string(), g.scene, g.view));
        }
    } else {
        for (s, v) in a.scene.iter().zip(&a.view) {
            cases.push((
                s.file_stem().unwrap_or_default().to_string_lossy().into_owned(),
                s.clone(),
                v.clone(),
            ));
        }
    }
    let mut json = String::new();
    println!(
        "{:<12} {:>9} {:>10} {:>9} {:>9} {:>12} {:>12} {:>13} {:>7}",
        "scene",
        "accel",
        "triangles",
        "load s",
        "hit %",
        "primary Mr/s",
        "shadow Mr/s",
        "tests M/s",
        "threads"
    );
    for (name, scene, view) in cases {
        let v = read_view(&view)?;
        let cam = Camera::from_view(&v);
        // Every structure loaded up front, then runs alternating between them, so that all see
        // the same machine noise.
        let scenes: Vec<Scene> =
            a.accel.iter().map(|&acc| crate::load_scene(&scene, acc)).collect::<Result<_, _>>()?;
        let mut all_runs: Vec<Vec<coray_render::bench::BenchResult>> =
            scenes.iter().map(|_| Vec::new()).collect();
        for _ in 0..a.runs.max(1) {
            for (k, s) in scenes.iter().enumerate() {
                all_runs[k].push(coray_render::bench::run(s, &cam));
            }
        }
        for (k, s) in scenes.iter().enumerate() {
            let runs = &all_runs[k];
            let acc = a.accel[k];
            if a.deferred {
                // Whole renders, direct and deferred, alternating so that both see the same noise.
                let opts = coray_render::direct::RenderOptions::default();
                let mut co = coray_coproc::cpu::CpuCoprocessor::new(None);
                let (mut td, mut tf) = (Vec::new(), Vec::new());
                for _ in 0..a.runs.max(1) {
                    let t0 = std::time::Instant::now();
                    let d = coray_render::direct::render(s, &cam, &opts, &|_| {});
                    td.push(t0.elapsed().as_secs_f64());
                    let t1 = std::time::Instant::now();
                    let (img, _) = coray_render::deferred::render(
                        s,
                        &cam,
                        &opts,
                        &Default::default(),
                        &mut co,
                        &|_| {},
                    )?;
                    tf.push(t1.elapsed().as_secs_f64());
                    if img.data.iter().zip(&d.image.data).any(|(x, y)| x.to_bits() != y.to_bits()) {
                        anyhow::bail!("{name}: the deferred image differs from the direct one");
                    }
                }
                let (md, mf) = (median(td), median(tf));
                // The deferred tracer walks the grids whatever the scene was loaded with; the
                // direct one the structure named.
                println!("{name:<12} render: direct ({}) {md:.3} s, deferred ({}) {mf:.3} s, deferred/direct {:.3}, images identical", acc.name(), co.name(), mf / md);
                json.push_str(&serde_json::json!({"scene": name, "direct_accel": acc.name(), "direct_render_seconds": md, "deferred_render_seconds": mf, "ratio": mf / md, "backend": co.name()}).to_string());
                json.push('\n');
            }
            let p = median(runs.iter().map(|r| r.primary_rays_per_second()).collect());
            let sh = median(runs.iter().map(|r| r.shadow_rays_per_second()).collect());
            let t = median(runs.iter().map(|r| r.tests_per_second()).collect());
            let hit = 100.0 * runs[0].primary_hits as f64 / runs[0].primary_rays.max(1) as f64;
            println!(
                "{:<12} {:>9} {:>10} {:>9.2} {:>9.1} {:>12.3} {:>12.3} {:>13.1} {:>7}",
                name,
                acc.name(),
                s.triangle_count(),
                s.load_seconds,
                hit,
                p / 1e6,
                sh / 1e6,
                t / 1e6,
                rayon::current_num_threads()
            );
            json.push_str(
            &serde_json::json!({
                "scene": name, "accel": acc.name(), "triangles": s.triangle_count(), "load_seconds": s.load_seconds,
                "primary_rays": runs[0].primary_rays, "primary_hits": runs[0].primary_hits, "shadow_rays": runs[0].shadow_rays,
                "primary_rays_per_second": p, "shadow_rays_per_second": sh, "tests_per_second": t,
                "runs": runs.len(), "threads": rayon::current_num_threads(),
            })
            .to_string(),
        );
            json.push('\n');
        }
    }
    if let Some(p) = a.json {
        coray_formats::atomic::write_bytes_atomic(&p, json.as_bytes())?;
    }
    Ok(())
}

/// `coray bench kernel`: tests per second of each kernel level on one thread and on all, next
/// to the measured multiply-add peaks, one JSON line per configuration.
fn kernel(a: &BenchArgs) -> Result<()> {
    use coray_coproc::cpu::run_task_parallel;
    use coray_coproc::fast::FAST_FLOPS_PER_TEST;
    use coray_coproc::kernel::{run_task, Level};
    use coray_coproc::peak::{measure, FLOPS_PER_TEST};
    use coray_coproc::protocol::{Bundles, Program, TaskBuilder, TaskView, WireRay};
    let threads = rayon::current_num_threads();
    let peaks = measure();
    // By default thesis-like batches: 900 rays and 50 triangles each (its table 3), rays
    // aimed at a small cluster of triangles so that some hit; about 36,000 rays per task.
    let mut seed = 1u64;
    let mut rnd = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 40) as f32) / (1u64 << 24) as f32
    };
    let program = if a.any_hit { Program::AnyHit } else { Program::ClosestHit };
    let levels: Vec<Level> = Level::all_available()
        .into_iter()
        .filter(|l| a.level.is_empty() || a.level.iter().any(|n| n == l.name()))
        .collect();
    if let Some(bad) = a.level.iter().find(|n| !levels.iter().any(|l| l.name() == n.as_str())) {
        let names: Vec<_> = Level::all_available().iter().map(|l| l.name()).collect();
        anyhow::bail!("--level {bad}: not a kernel level this processor runs ({})", names.join(", "));
    }
    let mut task = TaskBuilder::new(program, Bundles { rays: 8, tris: 1 });
    let (nr, nt) = (a.batch_rays as usize, a.batch_tris as usize);
    for _ in 0..(36_000 / nr).clamp(40, 20_000) {
        let rays = (0..nr)
            .map(|_| WireRay {
                origin: [rnd() - 0.5, rnd() - 0.5, 2.0],
                dir: [0.1 * (rnd() - 0.5), 0.1 * (rnd() - 0.5), -1.0],
                tmin: 0.0,
                tmax: f32::INFINITY,
            })
            .collect();
        let tris = (0..nt)
            .map(|_| {
                let (cx, cy, cz) = (rnd() - 0.5, rnd() - 0.5, rnd() - 0.5);
                [
                    cx,
                    cy,
                    cz,
                    cx + 0.2 * rnd(),
                    cy + 0.05 * rnd(),
                    cz,
                    cx + 0.05 * rnd(),
                    cy + 0.2 * rnd(),
                    cz + 0.1 * rnd(),
                ]
            })
            .collect();
        task.push(rays, tris);
    }
    let words = task.encode();
    let view = TaskView::parse(&words)?;
    let mut lines = String::new();
    let peak_json: Vec<_> = peaks
        .iter()
        .map(|p| serde_json::json!({"name": p.name, "gflops_one_thread": p.flops_per_second / 1e9}))
        .collect();
    for p in &peaks {
        println!("peak {:<16} {:>8.1} GFLOP/s on one thread", p.name, p.flops_per_second / 1e9);
    }
    // The machine is shared and its clock moves: each run measures the FMA peak right before
    // the kernel, and the fraction is taken per run (then the median).
    let fma_peak = || measure().into_iter().find(|p| p.name.ends_with("-fma")).map(|p| p.flops_per_second);
    for level in levels {
        // Each kernel's fraction counts its own arithmetic; the fast one's is also given in the
        // exact kernel's flops (its tests per second against the same 46-flop test).
        let flops = if level.is_exact() { FLOPS_PER_TEST } else { FAST_FLOPS_PER_TEST };
        for all in [false, true] {
            let nthreads = if all { threads } else { 1 };
            let (mut rates, mut fracs) = (Vec::new(), Vec::new());
            for _ in 0..a.runs.max(1) {
                let peak = fma_peak();
                let t0 = std::time::Instant::now();
                let mut tests = 0u64;
                let mut n = 0;
                while t0.elapsed().as_secs_f64() < 0.3 || n == 0 {
                    tests += if all { run_task_parallel(&words, level)?.1 } else { run_task(&view, level).1 };
                    n += 1;
                }
                let rate = tests as f64 / t0.elapsed().as_secs_f64();
                rates.push(rate);
                if let Some(p) = peak {
                    fracs.push(rate * flops / (p * nthreads as f64));
                }
            }
            let rate = median(rates);
            let frac = (!fracs.is_empty()).then(|| median(fracs));
            println!(
                "kernel {:<11} {:>2} thread(s): {:>8.1} M tests/s{}",
                level.name(),
                nthreads,
                rate / 1e6,
                frac.map(|f| format!(
                    ", {:.1}% of the FMA peak ({} flops per test{})",
                    100.0 * f,
                    flops,
                    if level.is_exact() {
                        String::new()
                    } else {
                        format!(
                            "; {:.1}% counting {FLOPS_PER_TEST} as the exact kernel",
                            100.0 * f * FLOPS_PER_TEST / flops
                        )
                    }
                ))
                .unwrap_or_default()
            );
            lines.push_str(
                &serde_json::json!({
                    "kernel": level.name(), "program": if a.any_hit { "any-hit" } else { "closest-hit" },
                    "batch_rays": nr, "batch_triangles": nt,
                    "threads": nthreads, "tests_per_second": rate,
                    "flops_per_test": flops, "fraction_of_fma_peak": frac, "exact": level.is_exact(),
                    "fraction_in_exact_flops": frac.map(|f| f * FLOPS_PER_TEST / flops), "peaks": peak_json,
                })
                .to_string(),
            );
            lines.push('\n');
        }
    }
    if let Some(b) = a.backend {
        // Through the whole interface: encode, transfer, kernel, read back; two tasks in flight.
        let mut co = b.open()?.co;
        let t0 = std::time::Instant::now();
        let (mut tests, mut n, mut busy, mut next) = (0u64, 0u64, 0.0f64, 0u64);
        while t0.elapsed().as_secs_f64() < 2.0 || n == 0 {
            while co.in_flight() < co.slots() {
                co.start(next, words.clone())?;
                next += 1;
            }
            let done = co.wait()?;
            tests += done.tests;
            busy += done.busy_seconds;
            n += 1;
        }
        while co.in_flight() > 0 {
            co.wait()?;
        }
        let secs = t0.elapsed().as_secs_f64();
        let rate = tests as f64 / secs;
        println!(
            "backend {}: {:.1} M tests/s through the protocol ({} tasks of {} bytes, {:.2} ms per task from start to results)",
            co.name(),
            rate / 1e6,
            n,
            4 * words.len(),
            1e3 * busy / n as f64
        );
        lines.push_str(&serde_json::json!({"backend": co.name(), "tests_per_second": rate, "tasks": n, "task_bytes": 4 * words.len(), "seconds_per_task": busy / n as f64}).to_string());
        lines.push('\n');
    }
    print!("{lines}");
    if let Some(p) = &a.json {
        coray_formats::atomic::write_bytes_atomic(p, lines.as_bytes())?;
    }
    Ok(())
}
