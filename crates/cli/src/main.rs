//! The `coray` command: `gen`, `meshconv`, `render` (the thesis's `rt`), `fbconv`, `trace`
//! and `bench`. Exit status: 0 on success, 1 on bad input or a failed run (the error chain on
//! stderr), 2 on a usage error.

mod backend;
mod bench;
mod parts;
mod plots;

use anyhow::{anyhow, bail, Context, Result};
use backend::{Backend, CoprocArgs};
use clap::{Parser, Subcommand, ValueEnum};
use coray_accel::import;
use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_accel::{Accel, Scene, Tier};
use coray_formats::image::{write_image, OutputKind, ToneMap};
use coray_formats::import::import_model;
use coray_render::camera::Camera;
use coray_render::direct::{render, RenderOptions};
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "coray",
    version,
    about = "A ray tracer for large offline scenes, after \"FPGA Assisted Ray Tracing\" (Chalmers, 2007)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum Tone {
    /// Divide by the image's largest value (the thesis's fbconv).
    Max,
    /// Multiply by --exposure and clamp to [0, 1].
    Clamp,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate a procedural scene through the real pipeline (.3ds -> meshconv -> XML).
    ///
    /// Both scenes stand in for the thesis's scenes of the same names, at their triangle counts;
    /// neither holds the thesis's models (benches/real-models.sh renders the real Stanford dragon).
    Gen {
        /// `dragons`: no dragon, but three procedural meshes, each placed twice (~217k triangles
        /// at --detail 1, 4 lights): a knotted tube (a (2, 3) torus knot), a lumpy blob whose
        /// triangles crowd towards one pole, and a terrain (a height field) with a dense cluster
        /// of spikes in one corner. `colony`: twelve meshes, each placed three times (~690k
        /// triangles, 2 lights): four hulls (lumpy blobs), four conduits (torus-knot tubes) and
        /// four antenna fields (spiky terrains). `island`: a scene of the Moana Island's class
        /// (at --scale 1 about 24 M distinct triangles in ~300 meshes, ~10 M instances in a
        /// binary instance table, ~207 G instanced triangles, a sun and a sky).
        name: String,
        #[arg(short, long, default_value = "out")]
        output: PathBuf,
        /// Scales the triangle counts (1 = the thesis's sizes; dragons and colony).
        #[arg(long, default_value_t = 1.0)]
        detail: f32,
        /// Scales the island: the placements of each mesh by F, the mesh counts and their triangles
        /// by the square root of F (so the instances by F^1.5).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// View size as WIDTHxHEIGHT (default 800x600).
        #[arg(long, value_parser = parse_size)]
        size: Option<(u32, u32)>,
        /// View multisampling: 0, 1 or 2 (1, 4 or 16 samples per pixel; default 2).
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=2))]
        multisample: u32,
        /// Store the scene's instance BVH compact, as `coray bvh --compact` does (about half its
        /// bytes per instance, for slower rays).
        #[arg(long)]
        compact: bool,
        /// Store the mesh BVHs with indexed leaves, as `coray bvh --indexed` does.
        #[arg(long)]
        indexed: bool,
        /// Store the mesh BVHs with quantised nodes, as `coray bvh --quantised` does.
        #[arg(long)]
        quantised: bool,
    },
    /// Convert a .3ds, .obj or .ply model to an .object file and mesh blobs.
    Meshconv {
        input: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
        /// Target triangles per voxel for the subdivision formula.
        #[arg(long, default_value_t = 10.0)]
        target: f64,
        /// Fixed subdivision I,J,K for every mesh.
        #[arg(long, value_parser = parse_grid)]
        grid: Option<[u32; 3]>,
        /// Show each mesh's grid statistics and let me choose the subdivision.
        #[arg(long)]
        interactive: bool,
        /// Do not build and store each mesh's BVH next to its blob (scenes then build it at
        /// load time).
        #[arg(long)]
        no_bvh: bool,
    },
    /// Import a glTF 2.0 (.gltf, .glb) or pbrt-v4 (.pbrt) scene: one .object per mesh (pbrt: per
    /// object definition, and one for the shapes outside them), DIR/NAME.scene with its
    /// instances and lights, DIR/NAME.view from its camera.
    Import {
        input: PathBuf,
        /// The folder to write into.
        #[arg(short, long)]
        output: PathBuf,
        /// Which of the scene's perspective cameras (in node order) the view takes (default:
        /// the first; without one, a camera framing the scene).
        #[arg(long)]
        camera: Option<usize>,
        /// The view's image size, WxH (default: pbrt's Film resolution; else 800 wide at the
        /// camera's aspect ratio).
        #[arg(long, value_parser = parse_size)]
        size: Option<(u32, u32)>,
        /// The view's multisample level: 0, 1 or 2 (1, 4 or 16 samples per pixel; default:
        /// the nearest to pbrt's Sampler "pixelsamples", else 1).
        #[arg(long)]
        multisample: Option<u32>,
    },
    /// Render a scene with the direct tracer (the thesis's rt).
    #[command(alias = "rt")]
    Render {
        /// A .scene file, or a glTF (.gltf, .glb) or pbrt-v4 (.pbrt) file: imported into the
        /// folder NAME.coray beside it (as `coray import` would), which later renders reuse
        /// while none of the files the import read has changed.
        #[arg(short, long)]
        scene: PathBuf,
        /// The view; for a glTF or pbrt scene, default: its imported view.
        #[arg(short, long)]
        view: Option<PathBuf>,
        /// Output file (.hdfb, .png, .tga or .exr); default: the view's `<output file>` (for a
        /// glTF or pbrt scene, NAME.png beside it).
        #[arg(short, long)]
        output: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
        /// Print time per phase (the thesis's table 2).
        #[arg(long)]
        profile: bool,
        /// 8-bit output mapping.
        #[arg(long, value_enum, default_value_t = Tone::Max)]
        tonemap: Tone,
        #[arg(long, default_value_t = 1.0)]
        exposure: f32,
        /// Trace with the deferred tracer (batches sent to a co-processor); `coray rt_def` implies it.
        #[arg(long)]
        deferred: bool,
        /// Multiplies how far shadow rays start off the surface (the ray epsilon: 4e-5 of the
        /// hit's magnitude, at least 1e-6 of the scene's size). A reduced-precision
        /// co-processor (cpu-narrow, a narrow rtl-sim build) raises it to what its precision
        /// needs (3.8 for 17 fraction bits) if this is smaller.
        #[arg(long, default_value_t = 1.0)]
        shadow_offset_scale: f32,
        /// Structure at each tier: grid (the thesis's), bvh, or SCENE,MESH such as grid,bvh
        /// (default bvh). With --deferred the scene tier is walked as given (default grid, the
        /// thesis's) and each mesh is batched by grid voxel or treelet (--batch); device mode
        /// walks the grids.
        #[arg(long, value_parser = parse_accel)]
        accel: Option<Accel>,
        /// Render only the pixels X0..X1, Y0..Y1 (X1, Y1 excluded) into an .hdfb fragment that
        /// records where it belongs and the render's fingerprint; `coray merge` assembles them.
        #[arg(long, value_parser = parts::parse_region, conflicts_with = "tile")]
        region: Option<[u32; 4]>,
        /// Render part I (0 to N-1) of N: a band of whole rows of tiles, as a fragment (see --region).
        #[arg(long, value_parser = parts::parse_tile)]
        tile: Option<(u32, u32)>,
        /// Keep each finished 64-pixel tile in DIR as a fragment (written atomically); the same
        /// command run again renders only the tiles DIR lacks, and the image is the
        /// uninterrupted one bit for bit. DIR holding another render's tiles is refused.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Print where the scene's bytes go (per structure, mapped or held, per distinct
        /// triangle and per instance) and the process's peak resident memory after the render.
        #[arg(long)]
        memory: bool,
        #[command(flatten)]
        co: CoprocArgs,
    },
    /// Assemble .hdfb fragments of one render (--region, --tile, --checkpoint) into the whole
    /// image, bit for bit the single render's; fragments of different renders, overlapping
    /// fragments and missing parts are refused.
    Merge {
        fragments: Vec<PathBuf>,
        /// The image (.hdfb, .png, .tga or .exr).
        #[arg(short, long)]
        output: PathBuf,
        #[arg(long, value_enum, default_value_t = Tone::Max)]
        tonemap: Tone,
        #[arg(long, default_value_t = 1.0)]
        exposure: f32,
    },
    /// Convert an .hdfb framebuffer to TGA, PNG or EXR (by the output's extension).
    Fbconv {
        input: PathBuf,
        output: PathBuf,
        #[arg(long, value_enum, default_value_t = Tone::Max)]
        tonemap: Tone,
        #[arg(long, default_value_t = 1.0)]
        exposure: f32,
    },
    /// Compare two .hdfb images: the largest difference and the share of pixels that differ by
    /// more than the tolerance; exits 1 if more than --max-differing of them do.
    Diff {
        a: PathBuf,
        b: PathBuf,
        #[arg(long, default_value_t = 1e-3)]
        tolerance: f32,
        /// Largest share of differing pixels accepted (0 to 1).
        #[arg(long, default_value_t = 0.0)]
        max_differing: f64,
    },
    /// Trace rays from a NumPy (N, 8) float32 array: origin xyz, tmin, direction xyz, tmax.
    Trace {
        #[arg(short, long)]
        scene: PathBuf,
        #[arg(long)]
        rays: PathBuf,
        /// (N, 3) float32 t, u, v (t = inf on a miss); with --occlusion, (N,) uint8.
        #[arg(short, long)]
        output: PathBuf,
        /// Also write (N, 2) uint32 instance and triangle ids (4294967295 on a miss).
        #[arg(long)]
        ids: Option<PathBuf>,
        #[arg(long)]
        occlusion: bool,
        #[arg(long)]
        threads: Option<usize>,
        /// Structure at each tier: grid (the thesis's), bvh, or SCENE,MESH such as grid,bvh.
        #[arg(long, value_parser = parse_accel, default_value = "bvh")]
        accel: Accel,
        /// Largest packet of neighbouring rays traced together: 16 (one AVX-512 register, or two
        /// AVX2 halves), 8, or 1 for ray by ray; by default 16 wherever AVX2 runs.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=16))]
        packet: Option<u64>,
        /// Rays read, traced and written at a time (ray files larger than memory stream
        /// through in blocks of this many).
        #[arg(long, default_value_t = 1 << 20, value_parser = clap::value_parser!(u64).range(1..=1 << 30))]
        block_rays: u64,
        /// Trace every block this many times and report the fastest pass over all the rays
        /// (`trace_seconds`; each pass in `trace_seconds_runs`), as a benchmark reports its best
        /// run; the answers are the same every time.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
        repeat: u64,
    },
    /// Write a view's camera rays (and, optionally, the shadow rays of their hits) as NumPy
    /// (N, 8) float32 arrays in the `trace` layout, for `coray trace` and for other tracers.
    Rays {
        #[arg(short, long)]
        scene: PathBuf,
        #[arg(short, long)]
        view: PathBuf,
        /// Override the view's multisampling: 0, 1 or 2 (1, 4 or 16 samples per pixel).
        #[arg(long, value_parser = clap::value_parser!(u32).range(0..=2))]
        multisample: Option<u32>,
        /// Override the view's image size, WxH.
        #[arg(long, value_parser = parse_size)]
        size: Option<(u32, u32)>,
        /// The camera rays.
        #[arg(short, long)]
        output: PathBuf,
        /// Also trace them and write a shadow ray from each hit to each light.
        #[arg(long)]
        shadow: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Build and store the mesh BVHs of objects converted without them (or whose stored trees
    /// no longer match their blobs), and name them in the object files.
    Bvh {
        /// Object files (.object): their meshes' BVHs; scene files (.scene, or a glTF or pbrt
        /// file: its import's scene): the mesh BVHs of every object the scene names, then the
        /// instance BVH, stored beside the scene as `SCENE.ibvh`.
        #[arg(required = true)]
        objects: Vec<PathBuf>,
        /// Rebuild even trees that are stored and match their blobs.
        #[arg(long)]
        rebuild: bool,
        /// A scene's instance BVH with leaves of up to four instances, which a ray that enters
        /// a leaf's box visits in turn: about half its bytes per instance (11 against 21 on
        /// `coray gen island`'s), for rays traced about 1.1 to 1.3 times slower (AMD EPYC, AVX2; not measured on AVX-512). A stored tree
        /// that fits is kept, compact or not, unless this or --rebuild asks for another.
        #[arg(long)]
        compact: bool,
        /// Mesh BVHs whose leaves name each triangle's corners in a table of the mesh's distinct
        /// positions instead of holding copies of its corner and edges: about half the bytes
        /// per triangle a render reads, the same hits bit for bit, rays traced more slowly
        /// (docs/benchmarks.md). A stored tree with blocks is indexed and stored again.
        #[arg(long)]
        indexed: bool,
        /// Mesh BVHs whose 8-wide nodes are quantised: 96 bytes a node against 224, each child's
        /// box on a grid of 255 steps grown outwards, so the same hits bit for bit (rays
        /// traced a little more slowly). A stored tree with plain nodes is quantised and
        /// stored again; 4-wide trees (a processor without AVX2) are kept as they are.
        #[arg(long)]
        quantised: bool,
    },
    /// Export a scene as one flat binary file (indexed triangle meshes and instance transforms;
    /// docs/formats.md) for other tracers, such as the Embree harness in benches/.
    Export {
        #[arg(short, long)]
        scene: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Measure rays per second (primary and shadow) and intersection tests per second.
    Bench(bench::BenchArgs),
    /// The thesis's measurements: batch statistics (table 3), time per phase (table 2),
    /// bytes per task, and PNG plots.
    Stats {
        #[arg(short, long)]
        scene: PathBuf,
        #[arg(short, long)]
        view: PathBuf,
        /// Write the figures as one JSON object.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write PNG plots into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Skip the direct tracer's profile (table 2).
        #[arg(long)]
        no_direct: bool,
        #[arg(long)]
        threads: Option<usize>,
        /// The clock that cycle counts (`--backend rtl-sim`) are projected at, in MHz.
        #[arg(long, default_value_t = coray_render::stats::DEFAULT_CLOCK_MHZ)]
        clock_mhz: f64,
        #[command(flatten)]
        co: CoprocArgs,
    },
}

fn parse_grid(s: &str) -> std::result::Result<[u32; 3], String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 3 {
        return Err("expected I,J,K".into());
    }
    let mut d = [0u32; 3];
    for (k, p) in v.iter().enumerate() {
        d[k] = p.trim().parse().map_err(|_| format!("\"{p}\" is not a whole number"))?;
        if d[k] == 0 || d[k] > coray_formats::object::MAX_MESH_GRID_SIDE {
            return Err(format!(
                "each of I,J,K must be from 1 to {}",
                coray_formats::object::MAX_MESH_GRID_SIDE
            ));
        }
    }
    if d.iter().map(|&x| x as u64).product::<u64>() > coray_formats::object::MAX_MESH_GRID_VOXELS {
        return Err(format!("more than {} voxels", coray_formats::object::MAX_MESH_GRID_VOXELS));
    }
    Ok(d)
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or("expected WIDTHxHEIGHT")?;
    let w: u32 = w.parse().map_err(|_| "bad width")?;
    let h: u32 = h.parse().map_err(|_| "bad height")?;
    if w == 0 || h == 0 || w > 65536 || h > 65536 {
        return Err("width and height must be from 1 to 65536".into());
    }
    Ok((w, h))
}

fn tone(t: Tone, exposure: f32) -> ToneMap {
    match t {
        Tone::Max => ToneMap::ScaleToMax,
        Tone::Clamp => ToneMap::Clamp { exposure },
    }
}

fn set_threads(n: Option<usize>) -> Result<()> {
    if let Some(n) = n {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting up the thread pool")?;
    }
    Ok(())
}

fn print_stats(name: &str, s: &coray_accel::build::GridStats) {
    eprintln!(
        "{name}: grid {}x{}x{}\n  * voxels: {} ({} empty)\n  * triangles: {} min, {} max, {:.1} average ({:.1} per non-empty voxel)\n  * {} triangles total ({} distinct; skipped {} degenerate, {} non-finite)",
        s.dims[0], s.dims[1], s.dims[2], s.voxels, s.empty_voxels, s.min_per_voxel, s.max_per_voxel,
        s.avg_per_voxel(), s.avg_per_nonempty(), s.references, s.triangles, s.skipped_degenerate, s.skipped_non_finite
    );
}

fn meshconv(input: &Path, output: &Path, opts: ConvertOptions, interactive: bool) -> Result<()> {
    if !(opts.target > 0.0 && opts.target.is_finite()) {
        bail!("--target must be a positive number");
    }
    let t0 = Instant::now();
    let model = import_model(input)?;
    for w in &model.warnings {
        eprintln!("coray: warning: {w}");
    }
    if model.meshes.is_empty() {
        bail!("{}: the file holds no triangle meshes", input.display());
    }
    let stdin = std::io::stdin();
    let mut review = |name: &str, b: &coray_accel::build::BuiltMesh| -> Option<[u32; 3]> {
        if !interactive {
            return None;
        }
        print_stats(name, &b.stats);
        loop {
            eprint!(
                "subdivision for {name} as I,J,K (Enter keeps {}x{}x{}): ",
                b.stats.dims[0], b.stats.dims[1], b.stats.dims[2]
            );
            let _ = std::io::stderr().flush();
            let mut line = String::new();
            if stdin.lock().read_line(&mut line).unwrap_or(0) == 0 || line.trim().is_empty() {
                return None;
            }
            match parse_grid(line.trim()) {
                Ok(d) => return Some(d),
                Err(e) => eprintln!("  {e}"),
            }
        }
    };
    let report = convert_model(&model, output, opts, &mut review)?;
    for m in &report {
        print_stats(&m.name, &m.stats);
    }
    eprintln!(
        "wrote {} and {} blob(s){} in {:.2} s",
        output.display(),
        report.len(),
        if opts.bvh { " with their BVHs" } else { "" },
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn progress_bar(total: u64) -> indicatif::ProgressBar {
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(total);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {percent}% ({eta} left)",
        )
        .expect("valid template"),
    );
    pb
}

/// The process's peak resident set (VmHWM), where /proc tells it.
fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Parses `--accel`.
pub fn parse_accel(s: &str) -> std::result::Result<Accel, String> {
    Accel::parse(s)
}

#[allow(clippy::too_many_arguments)]
fn render_cmd(
    scene: &Path,
    view: &Path,
    output: Option<PathBuf>,
    threads: Option<usize>,
    profile: bool,
    tm: ToneMap,
    deferred: Option<&CoprocArgs>,
    accel: Option<Accel>,
    shadow_offset_scale: f32,
    parts: Parts,
) -> Result<()> {
    let started = Instant::now();
    set_threads(threads)?;
    let v = coray_formats::view::read_view(view)?;
    let in_parts = parts.region.is_some() || parts.tile.is_some() || parts.checkpoint.is_some();
    if in_parts && deferred.is_some() {
        bail!("--region, --tile and --checkpoint work with the direct tracer (no --deferred or --backend): the deferred tracer and device mode render whole images");
    }
    let out = output
        .or_else(|| v.output_path.clone())
        .ok_or_else(|| anyhow!("{}: the view has no <output file>; give one with -o", view.display()))?;
    if OutputKind::from_path(&out).is_none() {
        bail!("{}: unknown output extension: expected .hdfb, .png, .tga or .exr", out.display());
    }
    // The deferred tracer batches by mesh voxel or treelet, through the scene tier asked for
    // (the thesis's grid unless told); device mode walks both grid tiers on the GPU.
    let accel = match deferred {
        None => accel.unwrap_or(Accel::DEFAULT),
        Some(co) if co.backend.is_device_mode() => Accel::GRIDS,
        Some(_) => Accel { scene: accel.map_or(Tier::Grid, |a| a.scene), mesh: Tier::Grid },
    };
    let mut s = load_scene(scene, accel)?;
    if let Some(co) = deferred {
        co.prepare(&mut s)?;
    }
    let s = s;
    eprintln!(
        "loaded {} in {:.2} s ({}{}{}): {} meshes ({} triangles), {} mesh instances ({} triangles instanced), {} lights",
        scene.display(),
        s.load_seconds,
        accel.name(),
        match s.meshes.iter().filter(|m| m.bvh_is_stored()).count() {
            0 => String::new(),
            n => format!(", {n} stored BVHs mapped"),
        },
        if s.instance_bvh.as_ref().is_some_and(|b| b.is_stored()) { ", the stored instance BVH mapped" } else { "" },
        s.meshes.len(),
        s.distinct_triangles(),
        s.instances.len(),
        s.triangle_count(),
        s.lights.len()
    );
    *MEMORY_TABLE.lock().unwrap_or_else(|p| p.into_inner()) = Some(memory_table(&s));
    let cam = Camera::from_view(&v);
    let pb = progress_bar(v.width as u64 * v.height as u64);
    let opts = RenderOptions { profile, shadow_offset_scale, ..Default::default() };
    let t0 = Instant::now();
    if deferred.is_some_and(|a| a.backend.is_device_mode()) {
        return render_device_mode(&s, &v, &cam, &opts, &out, tm, &pb);
    }
    if let Some(args) = deferred {
        let dopts = args.options()?;
        let opened = args.backend.open()?;
        let mut co = opened.co;
        let (image, st) =
            match coray_render::deferred::render(&s, &cam, &opts, &dopts, co.as_mut(), &|n| pb.inc(n)) {
                Ok(r) => r,
                // With `--backend auto`, a co-processor that fails mid-render hands over to the CPU.
                Err(e) if args.backend.falls_back_to_cpu() && !opened.backend.is_cpu() => {
                    eprintln!(
                        "coray: backend {}: {} failed ({e}); rendering again on the CPU co-processor",
                        args.backend,
                        co.name()
                    );
                    co = Box::new(coray_coproc::cpu::CpuCoprocessor::new(None));
                    coray_render::deferred::render(&s, &cam, &opts, &dopts, co.as_mut(), &|_| {})
                        .with_context(|| format!("deferred render with backend {}", co.name()))?
                }
                Err(e) => {
                    return Err(
                        anyhow::Error::new(e).context(format!("deferred render with backend {}", co.name()))
                    )
                }
            };
        pb.finish_and_clear();
        let secs = t0.elapsed().as_secs_f64();
        write_image(&out, &image, tm)?;
        let rays: u64 = st.tasks.iter().map(|t| t.rays as u64).sum();
        eprintln!(
            "rendered {}x{} at {} spp deferred on {} in {:.2} s: {} tasks, {} batches, {} ray-voxel visits ({:.2} M/s); wrote {}",
            v.width,
            v.height,
            cam.samples_per_side * cam.samples_per_side,
            co.name(),
            secs,
            st.tasks.len(),
            st.batches.len(),
            rays,
            rays as f64 / secs / 1e6,
            out.display()
        );
        if profile {
            print!("{}", coray_render::stats::phase_table(&st, secs));
        }
        return Ok(());
    }
    if in_parts {
        return render_parts(&s, &cam, opts, &out, tm, &parts, &pb);
    }
    // From the command's start (reading the view, loading the scene) to the first tile done.
    let first_tile = std::sync::OnceLock::new();
    let r = render(&s, &cam, &opts, &|n| {
        first_tile.get_or_init(|| started.elapsed().as_secs_f64());
        pb.inc(n)
    });
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    write_image(&out, &r.image, tm)?;
    let rays = r.stats[0].rays + r.stats[1].rays;
    eprintln!(
        "rendered {}x{} at {} spp in {:.2} s on {} threads, {} ({:.2} M rays/s; first tile {:.2} s after the start); wrote {}",
        v.width,
        v.height,
        cam.samples_per_side * cam.samples_per_side,
        secs,
        rayon::current_num_threads(),
        match s.packet_size() {
            _ if profile => "ray by ray".to_owned(),
            0 | 1 => "ray by ray".to_owned(),
            p => format!("packets of {p} ({})", s.packet_isa()),
        },
        rays as f64 / secs / 1e6,
        first_tile.get().copied().unwrap_or(f64::NAN),
        out.display()
    );
    if profile {
        print!("{}", r.profile.table());
    }
    Ok(())
}

/// The loaded scene's memory table, printed after the render with `--memory`.
static MEMORY_TABLE: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// Where a loaded scene's bytes go ([`Scene::memory`]), as a table.
fn memory_table(s: &Scene) -> String {
    use coray_accel::Per;
    let (tris, insts) = (s.distinct_triangles().max(1) as f64, s.instances.len().max(1) as f64);
    let mut out = format!(
        "memory of the scene: {} distinct triangles, {} instances ({} triangles instanced)\n{:<58} {:>10} {:>7} {:>14}\n",
        s.distinct_triangles(),
        s.instances.len(),
        s.triangle_count(),
        "structure",
        "MB",
        "",
        "bytes per"
    );
    let mut sums = [(0f64, 0f64, 0f64); 3];
    for l in s.memory() {
        let (per, n, unit) = match l.per {
            Per::Triangle => (0, tris, "triangle"),
            Per::Instance => (1, insts, "instance"),
            Per::Scene => (2, 1.0, ""),
        };
        sums[per].0 += l.bytes as f64;
        if !l.mapped {
            sums[per].1 += l.bytes as f64;
        }
        if l.read {
            sums[per].2 += l.bytes as f64;
        }
        let each =
            if unit.is_empty() { String::new() } else { format!("{:.1} / {unit}", l.bytes as f64 / n) };
        out += &format!(
            "{:<58} {:>10.2} {:>7} {:>14}{}\n",
            l.what,
            l.bytes as f64 / 1e6,
            if l.mapped { "mapped" } else { "held" },
            each,
            if l.read { "" } else { "  (not read by the render)" }
        );
    }
    out += &format!(
        "per distinct triangle: {:.1} bytes ({:.1} held, {:.1} read by the render); per instance: {:.1} bytes; textures and per-mesh materials {:.2} MB\n",
        sums[0].0 / tris,
        sums[0].1 / tris,
        sums[0].2 / tris,
        sums[1].0 / insts,
        sums[2].0 / 1e6
    );
    out
}

/// What part of the image a render makes, and where it keeps finished tiles.
struct Parts {
    region: Option<[u32; 4]>,
    tile: Option<(u32, u32)>,
    checkpoint: Option<PathBuf>,
}

/// The direct tracer on a region (`--region`, `--tile`: written as an .hdfb fragment) and/or
/// with a checkpoint (finished tiles kept; those already kept are not rendered again).
fn render_parts(
    s: &Scene,
    cam: &Camera,
    mut opts: RenderOptions,
    out: &Path,
    tm: ToneMap,
    parts: &Parts,
    pb: &indicatif::ProgressBar,
) -> Result<()> {
    use coray_formats::hdfb::{write_fragment, Fragment};
    let (w, h) = (cam.width, cam.height);
    let region = match (parts.region, parts.tile) {
        (Some(r), _) => {
            parts::check_region(r, w, h)?;
            Some(r)
        }
        (None, Some((i, n))) => Some(parts::tile_region(i, n, w, h, opts.tile)?),
        (None, None) => None,
    };
    if region.is_some() && OutputKind::from_path(out) != Some(OutputKind::Hdfb) {
        bail!(
            "{}: a part of an image (--region, --tile) is written as an .hdfb fragment: name a .hdfb output",
            out.display()
        );
    }
    let rect = region.unwrap_or([0, 0, w, h]);
    let fingerprint = coray_render::direct::fingerprint(s, cam, &opts);
    let t0 = Instant::now();
    let ck = match &parts.checkpoint {
        Some(dir) => {
            opts.tile = parts::CHECKPOINT_TILE;
            let tiles = coray_render::direct::region_tiles(rect, opts.tile);
            let ck = parts::Checkpoint::open(dir, fingerprint, [w, h], &tiles)?;
            eprintln!(
                "checkpoint {}: {} of {} tiles already rendered",
                dir.display(),
                ck.done.len(),
                tiles.len()
            );
            Some(ck)
        }
        None => None,
    };
    let skip = |t: [u32; 4]| ck.as_ref().is_some_and(|c| c.done.contains_key(&t));
    let keep = |t: [u32; 4], px: &[coray_geom::Vec3]| {
        if let Some(c) = &ck {
            c.keep(t, px);
        }
    };
    let mut r = coray_render::direct::render_region(s, cam, &opts, rect, &skip, &|n| pb.inc(n), &keep);
    pb.finish_and_clear();
    if let Some(c) = &ck {
        c.finish()?;
        c.fill(&mut r.image, rect);
    }
    let secs = t0.elapsed().as_secs_f64();
    match region {
        Some(rect) => {
            let f = Fragment { image: r.image, full: [w, h], origin: [rect[0], rect[1]], fingerprint };
            write_fragment(out, &f)?;
        }
        None => write_image(out, &r.image, tm)?,
    }
    eprintln!(
        "rendered pixels {rect:?} of {w}x{h} at {} spp in {:.2} s on {} threads (fingerprint {fingerprint:016x}); wrote {}",
        cam.samples_per_side * cam.samples_per_side,
        secs,
        rayon::current_num_threads(),
        out.display()
    );
    Ok(())
}

/// Device mode (`--backend gpu-wavefront`): the whole walk on the GPU, shading on the host.
fn render_device_mode(
    s: &Scene,
    v: &coray_formats::view::ViewDef,
    cam: &Camera,
    opts: &RenderOptions,
    out: &Path,
    tm: ToneMap,
    pb: &indicatif::ProgressBar,
) -> Result<()> {
    Backend::GpuWavefront.check_built()?;
    #[cfg(feature = "gpu")]
    {
        let t0 = Instant::now();
        let mut dev = coray_gpu::device::DeviceScene::new(s)?;
        let upload = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let image = coray_render::bands::render_bands(s, cam, opts, &mut dev, &|n| pb.inc(n))
            .context("device-mode render")?;
        pb.finish_and_clear();
        let secs = t1.elapsed().as_secs_f64();
        write_image(out, &image, tm)?;
        let samples = v.width as u64 * v.height as u64 * (cam.samples_per_side * cam.samples_per_side) as u64;
        eprintln!(
            "rendered {}x{} at {} spp in device mode on {} in {:.2} s (scene upload {:.2} s, {} MB): {:.2} M primary rays/s with host shading; wrote {}",
            v.width,
            v.height,
            cam.samples_per_side * cam.samples_per_side,
            dev.adapter(),
            secs,
            upload,
            dev.scene_bytes / 1_000_000,
            samples as f64 / secs / 1e6,
            out.display()
        );
    }
    #[cfg(not(feature = "gpu"))]
    let _ = (s, v, cam, opts, out, tm, pb);
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn trace_cmd(
    scene: &Path,
    rays: &Path,
    output: &Path,
    ids: Option<&Path>,
    occlusion: bool,
    threads: Option<usize>,
    accel: Accel,
    packet: usize,
    block_rays: usize,
    repeat: usize,
) -> Result<()> {
    use coray_formats::npy::{NpyF32Reader, NpyWriter};
    set_threads(threads)?;
    if occlusion && ids.is_some() {
        bail!("--ids goes with closest-hit queries, not --occlusion");
    }
    let mut reader = NpyF32Reader::open(rays, 8)?;
    let rows = reader.header().rows;
    let t0 = Instant::now();
    let s = load_scene(scene, accel)?;
    coray_accel::release_free_memory();
    let load = t0.elapsed().as_secs_f64();
    let mut out = if occlusion {
        NpyWriter::create(output, "|u1", &[rows])?
    } else {
        NpyWriter::create(output, "<f4", &[rows, 3])?
    };
    let mut ids_out = match ids {
        Some(p) => Some(NpyWriter::create(p, "<u4", &[rows, 2])?),
        None => None,
    };
    // Per pass over all the rays (`--repeat`), the seconds spent tracing.
    let mut runs = vec![0.0f64; repeat.max(1)];
    let (mut tests, mut nhit) = (0u64, 0usize);
    // One set of buffers for every block: fresh ones would fault in page by page each time.
    let mut block = Vec::new();
    let (mut occ, mut tuv, mut hit_ids) = (Vec::new(), Vec::new(), Vec::new());
    while reader.read_rows(block_rays, &mut block)? > 0 {
        let n = block.len() / 8;
        if occlusion {
            occ.resize(n, 0u8);
            let mut st = Default::default();
            for run in runs.iter_mut() {
                let t1 = Instant::now();
                st = coray_render::query::trace_occluded_into(&s, &block, packet, &mut occ);
                *run += t1.elapsed().as_secs_f64();
            }
            tests += st.tests;
            nhit += occ.iter().filter(|&&v| v != 0).count();
            out.write_u8(&occ)?;
        } else {
            tuv.resize(n, [0f32; 3]);
            hit_ids.resize(n, [0u32; 2]);
            let mut st = Default::default();
            for run in runs.iter_mut() {
                let t1 = Instant::now();
                st = coray_render::query::trace_closest_into(&s, &block, packet, &mut tuv, &mut hit_ids);
                *run += t1.elapsed().as_secs_f64();
            }
            tests += st.tests;
            nhit += tuv.iter().filter(|v| v[0].is_finite()).count();
            out.write_f32(tuv.as_flattened())?;
            if let Some(w) = ids_out.as_mut() {
                w.write_u32(hit_ids.as_flattened())?;
            }
        }
    }
    let trace = runs.iter().copied().fold(f64::INFINITY, f64::min);
    out.finish()?;
    if let Some(w) = ids_out {
        w.finish()?;
    }
    eprintln!(
        "{}",
        serde_json::json!({
            "rays": rows,
            "hits": nhit,
            "mode": if occlusion { "occlusion" } else { "closest" },
            "threads": rayon::current_num_threads(),
            "accel": accel.name(),
            "packet": packet.min(s.packet_size()).max(1),
            "packet_isa": if packet.min(s.packet_size()) > 1 { s.packet_isa() } else { "single" },
            "load_seconds": load,
            "stored_bvhs": s.meshes.iter().filter(|m| m.bvh_is_stored()).count(),
            "trace_seconds": trace,
            "repeat": runs.len(),
            "trace_seconds_runs": runs,
            "rays_per_second": rows as f64 / trace.max(1e-9),
            "intersection_tests": tests,
            "structure_bytes": s.structure_bytes(),
            "peak_rss_bytes": peak_rss_bytes(),
        })
    );
    Ok(())
}

/// Loads a scene with the structures `accel` names and shows what loading recovered from.
pub fn load_scene(path: &Path, accel: Accel) -> Result<Scene> {
    let s = Scene::load_with(path, accel)?;
    for w in &s.warnings {
        eprintln!("coray: warning: {w}");
    }
    Ok(s)
}

#[allow(clippy::too_many_arguments)]
fn stats_cmd(
    scene: &Path,
    view: &Path,
    json: Option<&Path>,
    plots: Option<&Path>,
    no_direct: bool,
    threads: Option<usize>,
    clock_mhz: f64,
    co: &CoprocArgs,
) -> Result<()> {
    set_threads(threads)?;
    let v = coray_formats::view::read_view(view)?;
    let mut s = Scene::load(scene)?;
    co.prepare(&mut s)?;
    let s = s;
    let cam = Camera::from_view(&v);
    let dopts = co.options()?;
    let mut backend = co.backend.open()?.co;
    let r = coray_render::stats::report(&s, &cam, !no_direct, &dopts, backend.as_mut(), clock_mhz)?;
    print!("{}", r.text);
    let mut out = serde_json::Map::new();
    out.insert("scene".into(), scene.display().to_string().into());
    out.extend(r.json);
    let st = r.deferred;
    if let Some(p) = json {
        let text = serde_json::to_string_pretty(&serde_json::Value::Object(out))? + "\n";
        coray_formats::atomic::write_bytes_atomic(p, text.as_bytes())?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(dir) = plots {
        let files = plots::write(dir, &st)?;
        eprintln!("wrote {} plots in {}", files.len(), dir.display());
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Gen { name, output, detail, scale, size, multisample, compact, indexed, quantised } => {
            let form = coray_accel::meshconv::MeshForm { indexed, quantised };
            let t0 = Instant::now();
            let (w, h) = size.unwrap_or((800, 600));
            let g = if name == "island" {
                coray_gen::generate_island(&output, scale, Some((w, h, multisample)), compact, form)?
            } else {
                let g = coray_gen::generate(&name, &output, detail, Some((w, h, multisample)))?;
                if form != Default::default() {
                    for r in coray_formats::scene::read_scene(&g.scene)?.resources {
                        coray_accel::meshconv::store_bvhs(&r.path, false, form)?;
                    }
                }
                if compact {
                    Scene::store_instance_bvh(&g.scene, true, true)?;
                }
                g
            };
            eprintln!(
                "wrote {} and {} ({} meshes, {} instances, {} triangles) in {:.2} s",
                g.scene.display(),
                g.view.display(),
                g.meshes,
                g.instances,
                g.triangles,
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Cmd::Import { input, output, camera, size, multisample } => {
            if multisample.is_some_and(|m| m > 2) {
                bail!("--multisample must be 0, 1 or 2");
            }
            import::import(&import::ImportArgs {
                input: &input,
                output: &output,
                camera,
                size,
                multisample,
            })?;
            Ok(())
        }
        Cmd::Meshconv { input, output, target, grid, interactive, no_bvh } => meshconv(
            &input,
            &output,
            ConvertOptions { target, grid, bvh: !no_bvh, form: Default::default() },
            interactive,
        ),
        Cmd::Render {
            scene,
            view,
            output,
            threads,
            profile,
            tonemap,
            exposure,
            deferred,
            shadow_offset_scale,
            accel,
            region,
            tile,
            checkpoint,
            memory,
            co,
        } => {
            if !(shadow_offset_scale.is_finite() && shadow_offset_scale > 0.0) {
                bail!("--shadow-offset-scale must be a positive number");
            }
            // A backend or batch unit other than the default implies a co-processor render.
            let deferred = deferred || co.imply_deferred();
            let (scene, view, output) = if coray_formats::import::SceneFormat::of(&scene).is_some() {
                let (s, v) = import::cached_import(&scene)?;
                // Without -o: the given view's <output file>, else NAME.png beside the scene.
                let output = match (&output, &view) {
                    (Some(_), _) | (None, Some(_)) => output,
                    (None, None) => {
                        let name = scene.file_name().unwrap_or_default().to_string_lossy().into_owned();
                        let lower = name.to_ascii_lowercase();
                        let stem = [".pbrt.gz", ".pbrt", ".gltf", ".glb"]
                            .iter()
                            .find(|e| lower.ends_with(*e))
                            .map_or(name.as_str(), |e| &name[..name.len() - e.len()]);
                        Some(scene.with_file_name(format!("{stem}.png")))
                    }
                };
                (s, view.unwrap_or(v), output)
            } else {
                let view = view.ok_or_else(|| anyhow!("--view is needed with a .scene file"))?;
                (scene, view, output)
            };
            render_cmd(
                &scene,
                &view,
                output,
                threads,
                profile,
                tone(tonemap, exposure),
                deferred.then_some(&co),
                accel,
                shadow_offset_scale,
                Parts { region, tile, checkpoint },
            )?;
            if memory {
                eprint!(
                    "{}",
                    MEMORY_TABLE.lock().unwrap_or_else(|p| p.into_inner()).take().unwrap_or_default()
                );
                match peak_rss_bytes() {
                    Some(b) => eprintln!("peak resident memory: {:.1} MB", b as f64 / 1e6),
                    None => eprintln!("peak resident memory: not known on this system"),
                }
            }
            Ok(())
        }
        Cmd::Merge { fragments, output, tonemap, exposure } => {
            if OutputKind::from_path(&output).is_none() {
                bail!("{}: unknown output extension: expected .hdfb, .png, .tga or .exr", output.display());
            }
            let image = parts::merge(&fragments)?;
            write_image(&output, &image, tone(tonemap, exposure))?;
            eprintln!(
                "merged {} fragments into {} ({}x{})",
                fragments.len(),
                output.display(),
                image.width,
                image.height
            );
            Ok(())
        }
        Cmd::Fbconv { input, output, tonemap, exposure } => {
            let img = coray_formats::hdfb::read_hdfb(&input)?;
            if matches!(OutputKind::from_path(&output), None | Some(OutputKind::Hdfb)) {
                bail!("{}: expected a .tga, .png or .exr output", output.display());
            }
            write_image(&output, &img, tone(tonemap, exposure))?;
            Ok(())
        }
        Cmd::Trace { scene, rays, output, ids, occlusion, threads, accel, packet, block_rays, repeat } => {
            let packet = packet.map_or(usize::MAX, |p| p as usize);
            trace_cmd(
                &scene,
                &rays,
                &output,
                ids.as_deref(),
                occlusion,
                threads,
                accel,
                packet,
                block_rays as usize,
                repeat as usize,
            )
        }
        Cmd::Rays { scene, view, multisample, size, output, shadow, threads } => {
            set_threads(threads)?;
            let mut v = coray_formats::view::read_view(&view)?;
            if let Some((w, h)) = size {
                v.width = w;
                v.height = h;
            }
            let mut cam = Camera::from_view(&v);
            if let Some(m) = multisample {
                cam.samples_per_side = 1 << m;
            }
            let rays = coray_render::bench::camera_rays(&cam);
            coray_formats::npy::write_npy_f32(&output, &[rays.len() / 8, 8], &rays)?;
            let mut msg = format!("wrote {} camera rays to {}", rays.len() / 8, output.display());
            if let Some(p) = shadow {
                let s = load_scene(&scene, Accel::DEFAULT)?;
                let hits = coray_render::query::trace_closest(&s, &rays);
                let sr = coray_render::bench::shadow_rays(&s, &rays, &hits.tuv);
                coray_formats::npy::write_npy_f32(&p, &[sr.len() / 8, 8], &sr)?;
                msg += &format!(" and {} shadow rays to {}", sr.len() / 8, p.display());
            }
            eprintln!("{msg}");
            Ok(())
        }
        Cmd::Bvh { objects, rebuild, compact, indexed, quantised } => {
            let form = coray_accel::meshconv::MeshForm { indexed, quantised };
            for o in &objects {
                let t0 = Instant::now();
                // A glTF or pbrt scene: its import's scene (made or brought up to date first).
                let imported;
                let o = if coray_formats::import::SceneFormat::of(o).is_some() {
                    imported = import::cached_import(o)?.0;
                    &imported
                } else {
                    o
                };
                if o.extension().is_some_and(|e| e == "scene") {
                    // Its objects' trees first (kept where stored and current), each file once.
                    let def = coray_formats::scene::read_scene(o)?;
                    let mut seen = std::collections::HashSet::new();
                    let (mut built, mut kept) = (0, 0);
                    let same = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
                    for r in def.resources.iter().filter(|r| seen.insert(same(&r.path))) {
                        let report =
                            coray_accel::meshconv::store_bvhs(&r.path, rebuild, form).map_err(|e| {
                                coray_formats::Error::at_line(
                                    o,
                                    r.line,
                                    1,
                                    format!("resource \"{}\": {e}", r.id),
                                )
                            })?;
                        built += report.iter().filter(|r| !r.kept).count();
                        kept += report.iter().filter(|r| r.kept).count();
                    }
                    let (n, wrote) = Scene::store_instance_bvh(o, rebuild, compact)?;
                    eprintln!(
                        "{}: {built} mesh BVH(s) of its {} objects built and stored, {kept} already stored; the {}instance BVH over {n} instances {} {}, in {:.2} s",
                        o.display(),
                        seen.len(),
                        if compact { "compact " } else { "" },
                        if wrote { "built and stored in" } else { "already stored in" },
                        coray_accel::bvh::instances_file::ibvh_path(o).display(),
                        t0.elapsed().as_secs_f64()
                    );
                    continue;
                }
                let report = coray_accel::meshconv::store_bvhs(o, rebuild, form)?;
                let built = report.iter().filter(|r| !r.kept).count();
                eprintln!(
                    "{}: {built} BVH(s) built and stored, {} already stored, in {:.2} s",
                    o.display(),
                    report.len() - built,
                    t0.elapsed().as_secs_f64()
                );
            }
            Ok(())
        }
        Cmd::Export { scene, output } => {
            let s = Scene::load(&scene)?;
            let bytes = coray_render::export::flat_scene(&s);
            coray_formats::atomic::write_bytes_atomic(&output, &bytes)?;
            eprintln!(
                "wrote {} meshes and {} instances ({} bytes) to {}",
                s.meshes.len(),
                s.instances.len(),
                bytes.len(),
                output.display()
            );
            Ok(())
        }
        Cmd::Bench(a) => bench::run(a),
        Cmd::Diff { a, b, tolerance, max_differing } => {
            let (x, y) = (coray_formats::hdfb::read_hdfb(&a)?, coray_formats::hdfb::read_hdfb(&b)?);
            if (x.width, x.height, x.channels) != (y.width, y.height, y.channels) {
                bail!(
                    "{} is {}x{}x{} but {} is {}x{}x{}",
                    a.display(),
                    x.width,
                    x.height,
                    x.channels,
                    b.display(),
                    y.width,
                    y.height,
                    y.channels
                );
            }
            let c = x.channels as usize;
            let (mut max, mut differing) = (0f32, 0usize);
            for (p, q) in x.data.chunks_exact(c).zip(y.data.chunks_exact(c)) {
                let d = p
                    .iter()
                    .zip(q)
                    .map(|(u, v)| if u.to_bits() == v.to_bits() { 0.0 } else { (u - v).abs() })
                    .fold(0f32, f32::max);
                max = max.max(if d.is_nan() { f32::INFINITY } else { d });
                differing += (d > tolerance || d.is_nan()) as usize;
            }
            let pixels = (x.width * x.height) as usize;
            let share = differing as f64 / pixels as f64;
            println!(
                "{}",
                serde_json::json!({"pixels": pixels, "differing": differing, "share": share, "max_difference": max, "tolerance": tolerance, "identical": max == 0.0})
            );
            if share > max_differing {
                bail!("{differing} of {pixels} pixels differ by more than {tolerance} (largest difference {max})");
            }
            Ok(())
        }
        Cmd::Stats { scene, view, json, plots, no_direct, threads, clock_mhz, co } => {
            if !(clock_mhz > 0.0 && clock_mhz.is_finite()) {
                bail!("--clock-mhz must be a positive number");
            }
            stats_cmd(&scene, &view, json.as_deref(), plots.as_deref(), no_direct, threads, clock_mhz, &co)
        }
    }
}

fn main() {
    std::panic::set_hook(Box::new(|info| {
        eprintln!("coray: internal error (a bug, please report it): {info}");
    }));
    // `coray rt_def ...` is `coray render --deferred ...` (the thesis's deferred tracer).
    let mut args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    if args.get(1).is_some_and(|a| a == "rt_def") {
        args[1] = "render".into();
        args.push("--deferred".into());
    }
    let cli = Cli::parse_from(args);
    if let Err(e) = run(cli) {
        eprintln!("coray: error: {e}");
        for cause in e.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
