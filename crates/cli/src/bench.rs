//! `coray bench`: rays per second for primary and shadow rays, and intersection tests per
//! second, on the generated scenes (and on any scene given), as medians over several runs.

use anyhow::Result;
use coray_accel::Scene;
use coray_formats::view::read_view;
use coray_render::camera::Camera;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BenchArgs {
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
    /// Also write the results as JSON lines to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub fn run(a: BenchArgs) -> Result<()> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global()?;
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
        "{:<12} {:>10} {:>9} {:>9} {:>12} {:>12} {:>13} {:>7}",
        "scene", "triangles", "load s", "hit %", "primary Mr/s", "shadow Mr/s", "tests M/s", "threads"
    );
    for (name, scene, view) in cases {
        let s = Scene::load(&scene)?;
        let v = read_view(&view)?;
        let cam = Camera::from_view(&v);
        let runs: Vec<_> = (0..a.runs.max(1)).map(|_| coray_render::bench::run(&s, &cam)).collect();
        let p = median(runs.iter().map(|r| r.primary_rays_per_second()).collect());
        let sh = median(runs.iter().map(|r| r.shadow_rays_per_second()).collect());
        let t = median(runs.iter().map(|r| r.tests_per_second()).collect());
        let hit = 100.0 * runs[0].primary_hits as f64 / runs[0].primary_rays.max(1) as f64;
        println!(
            "{:<12} {:>10} {:>9.2} {:>9.1} {:>12.3} {:>12.3} {:>13.1} {:>7}",
            name,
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
                "scene": name, "triangles": s.triangle_count(), "load_seconds": s.load_seconds,
                "primary_rays": runs[0].primary_rays, "primary_hits": runs[0].primary_hits, "shadow_rays": runs[0].shadow_rays,
                "primary_rays_per_second": p, "shadow_rays_per_second": sh, "tests_per_second": t,
                "runs": runs.len(), "threads": rayon::current_num_threads(),
            })
            .to_string(),
        );
        json.push('\n');
    }
    if let Some(p) = a.json {
        coray_formats::atomic::write_bytes_atomic(&p, json.as_bytes())?;
    }
    Ok(())
}
