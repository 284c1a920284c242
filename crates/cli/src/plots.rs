//! `coray stats --plots DIR`: PNG plots of the deferred tracer's batches and tasks, drawn with
//! plotters and written atomically: histograms of rays and of triangles per batch, and
//! co-processor time against task size (the analogue of the thesis's figure 12), and with a
//! cycle-accurate backend (`--backend rtl-sim`) clock cycles per batch against its rays and
//! its triangles.

use anyhow::{anyhow, bail, Context, Result};
use coray_coproc::protocol::Program;
use coray_render::deferred::DeferredStats;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use std::path::Path;

const SIZE: (u32, u32) = (900, 600);

/// Registers a TrueType font for the labels: `$CORAY_FONT`, or DejaVu Sans where Debian and
/// most Linux systems put it.
fn register_font() -> Result<()> {
    let candidates = [
        std::env::var("CORAY_FONT").unwrap_or_default(),
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into(),
        "/usr/share/fonts/TTF/DejaVuSans.ttf".into(),
        "/usr/share/fonts/dejavu/DejaVuSans.ttf".into(),
        "/System/Library/Fonts/Supplemental/Arial.ttf".into(),
    ];
    for c in candidates.iter().filter(|c| !c.is_empty()) {
        if let Ok(bytes) = std::fs::read(c) {
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| anyhow!("{c}: not a usable TrueType font"))?;
            return Ok(());
        }
    }
    bail!("plots need a TrueType font for their labels: install DejaVu Sans (Debian: fonts-dejavu-core) or set CORAY_FONT to a .ttf file")
}

fn save(path: &Path, buf: &[u8]) -> Result<()> {
    let img = image::RgbImage::from_raw(SIZE.0, SIZE.1, buf.to_vec()).expect("plot buffer size");
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    coray_formats::atomic::write_bytes_atomic(path, &png)?;
    Ok(())
}

/// A plot on a white bitmap of `SIZE`, written to `path` as a PNG: titled, its axes labelled,
/// over `x` by `y` (the y labels `y_label_width` pixels wide), its marks drawn by `series`.
fn plot<X, Y>(
    path: &Path,
    (title, xlabel, ylabel): (&str, &str, &str),
    y_label_width: u32,
    (x, y): (X, Y),
    series: impl FnOnce(
        &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<X::CoordDescType, Y::CoordDescType>>,
    ) -> Result<()>,
) -> Result<()>
where
    X: AsRangedCoord,
    Y: AsRangedCoord,
    X::CoordDescType: ValueFormatter<X::Value>,
    Y::CoordDescType: ValueFormatter<Y::Value>,
{
    let mut buf = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(y_label_width)
            .build_cartesian_2d(x, y)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(xlabel)
            .y_desc(ylabel)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        series(&mut chart)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    save(path, &buf)
}

fn histogram(path: &Path, title: &str, xlabel: &str, values: &[u32]) -> Result<()> {
    let max = values.iter().copied().max().unwrap_or(1).max(1);
    let bins = 50u32;
    let width = max.div_ceil(bins).max(1);
    let mut counts = vec![0u32; bins as usize + 1];
    for &v in values {
        counts[(v / width) as usize] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let ranges = (0u32..(bins + 1) * width, 0u32..top + top / 10 + 1);
    plot(path, (title, xlabel, "batches"), 70, ranges, |chart| {
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = i as u32 * width;
                Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
            }))
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

fn scatter(path: &Path, title: &str, xlabel: &str, ylabel: &str, points: &[(f64, f64)]) -> Result<()> {
    let xmax = points.iter().map(|p| p.0).fold(1.0, f64::max);
    let ymax = points.iter().map(|p| p.1).fold(1e-6, f64::max);
    plot(path, (title, xlabel, ylabel), 80, (0.0..xmax * 1.05, 0.0..ymax * 1.1), |chart| {
        chart
            .draw_series(points.iter().map(|&(x, y)| Circle::new((x, y), 3, RED.mix(0.7).filled())))
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

/// Writes the plots into `dir`; returns the files written.
pub fn write(dir: &Path, s: &DeferredStats) -> Result<Vec<String>> {
    register_font()?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let primary: Vec<_> = s.batches.iter().filter(|b| b.program == Program::ClosestHit).collect();
    let rays: Vec<u32> = primary.iter().map(|b| b.rays).collect();
    let tris: Vec<u32> = primary.iter().map(|b| b.tris).collect();
    let mut files = Vec::new();
    let mut out = |name: &str| {
        files.push(name.to_string());
        dir.join(name)
    };
    histogram(&out("rays-per-batch.png"), "Rays per batch (primary rays)", "rays", &rays)?;
    histogram(&out("triangles-per-batch.png"), "Triangles per batch (primary rays)", "triangles", &tris)?;
    let pts = |f: &dyn Fn(&coray_render::deferred::TaskRecord) -> f64| -> Vec<(f64, f64)> {
        s.tasks.iter().map(|t| (f(t), t.busy_seconds * 1e3)).collect()
    };
    scatter(
        &out("time-vs-tests.png"),
        "Co-processor time per task against its ray-triangle tests",
        "tests (millions)",
        "co-processor time (ms)",
        &pts(&|t| t.tests as f64 / 1e6),
    )?;
    scatter(
        &out("time-vs-rays.png"),
        "Co-processor time per task against its rays",
        "rays",
        "co-processor time (ms)",
        &pts(&|t| t.rays as f64),
    )?;
    scatter(
        &out("time-vs-triangles.png"),
        "Co-processor time per task against its triangles",
        "triangles",
        "co-processor time (ms)",
        &pts(&|t| t.tris as f64),
    )?;
    // Cycle-accurate backends (the RTL simulation): the clock cycles of every batch against
    // its rays and its triangles (the thesis's figure 12, over a whole scene).
    let counted: Vec<(f64, f64, f64)> = s
        .batches
        .iter()
        .filter_map(|b| b.cycles.as_deref().map(|c| (b.rays as f64, b.tris as f64, c.total() as f64 / 1e3)))
        .collect();
    if !counted.is_empty() {
        let by_rays: Vec<_> = counted.iter().map(|c| (c.0, c.2)).collect();
        let by_tris: Vec<_> = counted.iter().map(|c| (c.1, c.2)).collect();
        scatter(
            &out("cycles-vs-rays.png"),
            "Co-processor cycles per batch against its rays",
            "rays",
            "thousand cycles",
            &by_rays,
        )?;
        scatter(
            &out("cycles-vs-triangles.png"),
            "Co-processor cycles per batch against its triangles",
            "triangles",
            "thousand cycles",
            &by_tris,
        )?;
    }
    Ok(files)
}
