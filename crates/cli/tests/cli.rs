//! The `coray` binary end to end: generate, convert, render, convert framebuffers, trace rays;
//! exit codes and error messages for bad input.

use coray_testkit::cli::{on, s, Coray};
use std::path::Path;

const CORAY: Coray = Coray::new(env!("CARGO_BIN_EXE_coray"));

/// `trace -s scene --rays rays -o out args...`.
fn trace<'a>(scene: &'a Path, rays: &'a Path, out: &'a Path, args: &[&'a str]) -> Vec<&'a str> {
    let mut all = vec!["trace", "-s", s(scene), "--rays", s(rays), "-o", s(out)];
    all.extend(args);
    all
}

#[test]
fn gen_render_fbconv_trace() {
    let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "64x48", "--multisample", "1"]);
    assert!(g.log.contains("3 meshes, 6 instances"), "{}", g.log);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    // Default output: the view's <output file>, resolved beside the view.
    let out = CORAY.ok(&on("render", scene, view, &["--profile", "--threads", "2"]));
    assert!(out.contains("intersection tests, shadow rays"), "{out}");
    let img = coray_formats::hdfb::read_hdfb(&d.join("dragons.hdfb")).unwrap();
    assert_eq!((img.width, img.height), (64, 48));
    assert!(img.data.iter().any(|&v| v > 0.0), "black image");
    // PNG by extension, equal to fbconv of the hdfb.
    CORAY.ok(&on("render", scene, view, &["-o", s(&d.join("a.png"))]));
    CORAY.ok(&["fbconv", s(&d.join("dragons.hdfb")), s(&d.join("b.png"))]);
    CORAY.ok(&["fbconv", s(&d.join("dragons.hdfb")), s(&d.join("b.tga"))]);
    CORAY.ok(&on("rt", scene, view, &["-o", s(&d.join("c.exr"))]));
    let a = std::fs::read(d.join("a.png")).unwrap();
    let b = std::fs::read(d.join("b.png")).unwrap();
    assert_eq!(a, b);
    // No temporary files left behind.
    assert!(std::fs::read_dir(d).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .contains(".tmp")));

    // Ray queries: rays from the camera through the middle, and one that misses.
    let rows: Vec<f32> = [
        [0.0, 0.0, 480.0, 0.0, 0.0, 0.0, -1.0, f32::INFINITY],
        [0.0, 0.0, 480.0, 0.0, 0.0, 0.0, 1.0, f32::INFINITY],
        [-210.0, -100.0, 480.0, 0.0, 0.0, 0.0, -1.0, 1000.0],
    ]
    .concat();
    let rays = d.join("rays.npy");
    coray_formats::npy::write_npy_f32(&rays, &[3, 8], &rows).unwrap();
    let hits = d.join("hits.npy");
    let ids = d.join("ids.npy");
    let out = CORAY.ok(&trace(scene, &rays, &hits, &["--ids", s(&ids)]));
    let json: serde_json::Value =
        serde_json::from_str(out.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
    assert_eq!(json["rays"], 3);
    assert!(json["rays_per_second"].as_f64().unwrap() > 0.0);
    let b = std::fs::read(&hits).unwrap();
    let t: Vec<f32> =
        b[b.len() - 36..].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    assert!(t[3].is_infinite(), "the ray pointing away must miss: {t:?}");
    // Streamed in blocks of one ray and of two: the same files.
    for block in ["1", "2"] {
        let (h2, i2) = (d.join(format!("h{block}.npy")), d.join(format!("i{block}.npy")));
        let out =
            CORAY.ok(&trace(scene, &rays, &h2, &["--ids", s(&i2), "--block-rays", block, "--repeat", "3"]));
        // Each block traced three times: three passes timed, the fastest reported.
        let json: serde_json::Value =
            serde_json::from_str(out.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
        let runs: Vec<f64> =
            json["trace_seconds_runs"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(runs.len(), 3);
        assert_eq!(
            json["trace_seconds"].as_f64().unwrap(),
            runs.iter().copied().fold(f64::INFINITY, f64::min)
        );
        assert_eq!(std::fs::read(&h2).unwrap(), b, "hits with --block-rays {block}");
        assert_eq!(
            std::fs::read(&i2).unwrap(),
            std::fs::read(&ids).unwrap(),
            "ids with --block-rays {block}"
        );
    }
    let occ = d.join("occ.npy");
    CORAY.ok(&trace(scene, &rays, &occ, &["--occlusion"]));
    let b = std::fs::read(&occ).unwrap();
    assert_eq!(b[b.len() - 2], 0, "the ray pointing away is not occluded");
    assert_eq!(b[b.len() - 3] != 0, t[0].is_finite(), "occlusion agrees with the closest hit");
}

#[test]
fn meshconv_round_trips_gen_3ds_and_takes_a_grid() {
    let g = CORAY.gen("dragons", &["--detail", "0.02"]);
    let d = g.dir();
    let src = d.join("knot.3ds");
    let model = coray_formats::import::import_model(&src).unwrap();
    let out = CORAY.ok(&["meshconv", s(&src), "-o", s(&d.join("k2.object")), "--grid", "3,4,5"]);
    assert!(out.contains("grid 3x4x5") && out.contains("voxels: 60"), "{out}");
    let obj = coray_formats::object::read_object(&d.join("k2.object")).unwrap();
    assert_eq!(obj.meshes.len(), model.meshes.len());
    // Every source triangle is stored at least once, with the same corners.
    for (m, im) in obj.meshes.iter().zip(&model.meshes) {
        let blob = coray_formats::blob::MeshBlob::open(&m.blob_path, Some(m.vertices)).unwrap();
        assert_eq!(blob.source_triangles() as usize, im.triangles.len());
        let mut seen = vec![false; im.triangles.len()];
        for (k, &id) in blob.prim_ids().iter().enumerate() {
            let want = im.triangles[id as usize].map(|v| im.positions[v as usize].to_array());
            assert_eq!(&blob.positions()[3 * k..3 * k + 3], &want);
            seen[id as usize] = true;
        }
        assert!(seen.iter().all(|&x| x));
    }
    // The same through an interactive session answering "2,2,2" and then accepting.
    let mut child = CORAY
        .command()
        .args(["meshconv", s(&d.join("spikes.3ds")), "-o", s(&d.join("i.object")), "--interactive"])
        .stdin(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child.stdin.take().unwrap().write_all(b"2,2,2\n\n\n\n").unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("grid 2x2x2"), "{err}");
}

#[test]
fn bad_input_exits_1_with_the_file_and_place() {
    let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "16x12", "--multisample", "0"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    // A misspelt element in the view.
    let bad_view = d.join("bad.view");
    std::fs::write(&bad_view, std::fs::read_to_string(view).unwrap().replace("<buffer", "<bufer")).unwrap();
    CORAY.fails(&["render", "-s", s(scene), "-v", s(&bad_view)], "bad.view: line 3");
    // A resource that does not exist.
    let bad_scene = d.join("bad.scene");
    std::fs::write(&bad_scene, std::fs::read_to_string(scene).unwrap().replace("knot.object", "gone.object"))
        .unwrap();
    CORAY.fails(&["render", "-s", s(&bad_scene), "-v", s(view)], "gone.object");
    // A blob cut short.
    let blob = d.join("lump-OBJ01.blob");
    let bytes = std::fs::read(&blob).unwrap();
    std::fs::write(&blob, &bytes[..bytes.len() - 100]).unwrap();
    CORAY.fails(&on("render", scene, view, &[]), "truncated");
    std::fs::write(&blob, &bytes).unwrap();
    // A blob whose bytes changed.
    let mut flipped = bytes.clone();
    flipped[1000] ^= 0x40;
    std::fs::write(&blob, &flipped).unwrap();
    CORAY.fails(&on("render", scene, view, &[]), "checksum");
    std::fs::write(&blob, &bytes).unwrap();
    // Unknown output extension, missing input, not an hdfb.
    CORAY.fails(&on("render", scene, view, &["-o", s(&d.join("x.jpg"))]), "unknown output extension");
    CORAY.fails(&["fbconv", s(&d.join("nope.hdfb")), s(&d.join("x.png"))], "nope.hdfb");
    CORAY.fails(&["fbconv", s(scene), s(&d.join("x.png"))], "magic");
    CORAY.fails(&["meshconv", s(scene), "-o", s(&d.join("x.object"))], "unknown model format");
    let rays = d.join("r.npy");
    coray_formats::npy::write_npy_f32(&rays, &[2, 3], &[0.0; 6]).unwrap();
    CORAY.fails(&trace(scene, &rays, &d.join("h.npy"), &[]), "expected (N, 8)");
    CORAY.fails(&["gen", "castle", "-o", s(d)], "unknown scene");
    // Usage errors exit 2.
    assert_eq!(CORAY.run(&["render"]).status.code(), Some(2));
    assert_eq!(CORAY.run(&["meshconv", "x", "-o", "y", "--grid", "1,2"]).status.code(), Some(2));
    assert_eq!(CORAY.run(&["frobnicate"]).status.code(), Some(2));
}

#[test]
fn shared_testdata_3ds_converts_and_renders() {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/testdata/3ds/fels.3ds");
    if !shared.exists() {
        eprintln!("skipped: ../shared/testdata not found");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = CORAY.ok(&["meshconv", s(&shared), "-o", s(&d.join("fels.object"))]);
    assert!(out.contains("768 distinct"), "{out}");
    let obj = coray_formats::object::read_object(&d.join("fels.object")).unwrap();
    let c = obj.meshes[0].aabb.center();
    let r = obj.meshes[0].sphere.unwrap().1;
    std::fs::write(
        d.join("fels.scene"),
        format!(
            "<scene><resource rel=\"object\" id=\"f\" source=\"fels.object\"/><instance rsrc=\"f\">\
             <transform type=\"translate\" x=\"{}\" y=\"{}\" z=\"{}\"/></instance>\
             <light><position x=\"0\" y=\"0\" z=\"{}\"/><color name=\"diffuse\" r=\"1\" g=\"1\" b=\"1\"/></light></scene>",
            -c.x,
            -c.y,
            -c.z,
            3.0 * r
        ),
    )
    .unwrap();
    std::fs::write(
        d.join("fels.view"),
        format!("<view><buffer width=\"32\" height=\"24\"/><camera fov=\"60\"><transform type=\"translate\" x=\"0\" y=\"0\" z=\"{}\"/></camera></view>", -3.0 * r),
    )
    .unwrap();
    CORAY.ok(&[
        "render",
        "-s",
        s(&d.join("fels.scene")),
        "-v",
        s(&d.join("fels.view")),
        "-o",
        s(&d.join("fels.png")),
    ]);
}

#[test]
fn deferred_render_stats_and_kernel_bench() {
    let g = CORAY.gen("dragons", &["--detail", "0.03", "--size", "40x30", "--multisample", "1"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    CORAY.ok(&on("render", scene, view, &["-o", s(&d.join("direct.hdfb"))]));
    let out =
        CORAY.ok(&on("render", scene, view, &["--deferred", "-o", s(&d.join("def.hdfb")), "--profile"]));
    assert!(out.contains("co-processor busy"), "{out}");
    CORAY.ok(&on(
        "rt_def",
        scene,
        view,
        &["-o", s(&d.join("small.hdfb")), "--task-bytes", "2048", "--backend", "cpu-scalar"],
    ));
    let direct = std::fs::read(d.join("direct.hdfb")).unwrap();
    assert_eq!(direct, std::fs::read(d.join("def.hdfb")).unwrap(), "deferred image differs from direct");
    assert_eq!(
        direct,
        std::fs::read(d.join("small.hdfb")).unwrap(),
        "deferred image with small tasks differs"
    );
    // Batching by treelet: the same image; the table counts treelets.
    let tre = d.join("treelet.hdfb");
    CORAY.ok(&on(
        "render",
        scene,
        view,
        &["--deferred", "--batch", "treelet", "--treelet-tris", "40", "-o", s(&tre)],
    ));
    assert_eq!(direct, std::fs::read(&tre).unwrap(), "deferred image by treelet differs from direct");
    // Through the instance BVH instead of the scene grid, by voxel and by treelet: the same image.
    for batch in ["voxel", "treelet"] {
        let ib = d.join(format!("ib-{batch}.hdfb"));
        CORAY.ok(&on(
            "render",
            scene,
            view,
            &["--deferred", "--accel", "bvh", "--batch", batch, "-o", s(&ib)],
        ));
        assert_eq!(
            direct,
            std::fs::read(&ib).unwrap(),
            "deferred image through the instance BVH ({batch}) differs"
        );
    }
    let out = CORAY.ok(&on("stats", scene, view, &["--no-direct", "--batch", "treelet"]));
    assert!(out.contains("treelets hit by primary rays"), "{out}");
    let bad = CORAY.run(&on("render", scene, view, &["--deferred", "--batch", "octant"]));
    assert_eq!(bad.status.code(), Some(2), "a bad --batch is a usage error");
    // A misspelt backend is a usage error that lists the backends.
    let bad = CORAY.run(&on("render", scene, view, &["--deferred", "--backend", "fpga"]));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "a bad --backend is a usage error: {err}");
    assert!(
        err.contains("'fpga'") && err.contains("cpu-fast-scalar") && err.contains("gpu-wavefront"),
        "{err}"
    );
    // The fast kernel: an image within rounding of the direct one where AVX-512 or AVX2 runs it,
    // else a refusal that names the exact backends.
    let fast = d.join("fast.hdfb");
    let args =
        ["render", "--deferred", "--backend", "cpu-fast", "-s", s(scene), "-v", s(view), "-o", s(&fast)];
    let o = CORAY.run(&args);
    if o.status.success() {
        let o = CORAY.run(&[
            "diff",
            s(&d.join("direct.hdfb")),
            s(&fast),
            "--tolerance",
            "1e-3",
            "--max-differing",
            "0.01",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    } else {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("lacks AVX-512 and AVX2") && err.contains("cpu-fast-scalar"), "{err}");
    }
    CORAY.fails(&on("render", scene, view, &["--deferred", "--task-bytes", "100"]), "at least 1024");
    // The FPGA design's reduced-precision arithmetic, emulated: not the exact image, but close
    // to it (docs/fpga.md measures 0.14% of pixels off by more than 0.1 at 400x300).
    let narrow = d.join("narrow.hdfb");
    CORAY.ok(&on("render", scene, view, &["--backend", "cpu-narrow", "-o", s(&narrow)]));
    let direct = d.join("direct.hdfb");
    let same = CORAY.run(&["diff", s(&direct), s(&narrow), "--tolerance", "0"]);
    assert_eq!(same.status.code(), Some(1), "the narrow image equals the exact one");
    CORAY.ok(&["diff", s(&direct), s(&narrow), "--tolerance", "0.1", "--max-differing", "0.02"]);
    CORAY.fails(&on("render", scene, view, &["--shadow-offset-scale", "0"]), "must be a positive number");

    let json = d.join("stats.json");
    let plots = d.join("plots");
    let o = CORAY.run(&on("stats", scene, view, &["--json", s(&json), "--plots", s(&plots)]));
    let err = String::from_utf8_lossy(&o.stderr);
    let out = String::from_utf8_lossy(&o.stdout);
    if o.status.success() {
        for f in ["rays-per-batch.png", "triangles-per-batch.png", "time-vs-tests.png"] {
            let img = image::open(plots.join(f)).unwrap();
            assert_eq!((img.width(), img.height()), (900, 600));
        }
    } else {
        // Only a missing font may stop the plots; the table and JSON come first.
        assert!(err.contains("TrueType font"), "{err}");
        eprintln!("skipped plot checks: {err}");
    }
    assert!(
        out.contains("voxels hit by primary rays") && out.contains("intersection tests, shadow rays"),
        "{out}"
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let b = &v["batches"];
    assert!(b["voxels_hit_by_primary_rays"].as_u64().unwrap() > 0);
    assert_eq!(b["batch_unit"], "voxel");
    assert!(b["tasks"].as_u64().unwrap() >= 2);
    let t = &v["transfers"];
    let per_task = t["per_task"].as_array().unwrap();
    let sent: u64 = per_task.iter().map(|x| x["bytes_in"].as_u64().unwrap()).sum();
    assert_eq!(sent, t["bytes_to_coprocessor"].as_u64().unwrap());
    assert!(t["fixed_buffer_bytes"].as_u64().unwrap() > sent);
    // The CPU co-processor held the triangles; with `--triangles inline` the tasks carry them.
    assert!(t["held_triangle_bytes"].as_u64().unwrap() > 0);
    assert!(out.contains("triangles held by the co-processor"), "{out}");
    let inline = d.join("stats-inline.json");
    CORAY.ok(&on("stats", scene, view, &["--triangles", "inline", "--json", s(&inline)]));
    let vi: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&inline).unwrap()).unwrap();
    assert_eq!(vi["transfers"]["held_triangle_bytes"].as_u64(), Some(0));
    assert!(vi["transfers"]["bytes_to_coprocessor"].as_u64().unwrap() > 2 * sent);
    assert_eq!(vi["batches"]["primary_waves"], v["batches"]["primary_waves"]);
    // The host's time by step, and the deferred walk's voxels equal to the direct tracer's.
    let ph = &v["deferred_phases"];
    let steps = ["walk", "sort", "plan", "encode", "merge"].map(|k| ph["host_by_step"][k].as_f64().unwrap());
    assert!(
        steps.iter().all(|&x| x >= 0.0) && steps.iter().sum::<f64>() <= ph["host"].as_f64().unwrap() + 1e-6
    );
    let direct = &v["direct_phases"];
    for (k, a, b) in [
        ("mesh_voxels", "primary_mesh_voxels", "shadow_mesh_voxels"),
        ("scene_voxels", "primary_scene_voxels", "shadow_scene_voxels"),
    ] {
        let want = direct[a].as_u64().unwrap() + direct[b].as_u64().unwrap();
        assert!(want > 0);
        assert_eq!(ph[k].as_u64().unwrap(), want, "{k}");
    }

    let out = CORAY.ok(&["bench", "kernel", "--runs", "1"]);
    let lines: Vec<serde_json::Value> =
        out.lines().filter(|l| l.starts_with('{')).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(lines.len() >= 2, "{out}");
    assert!(lines.iter().all(|l| l["tests_per_second"].as_f64().unwrap() > 0.0));
    // One level, the any-hit program: its two lines (one thread, all); a level that does not
    // exist is refused with the ones that do.
    let out = CORAY.ok(&["bench", "kernel", "--runs", "1", "--level", "fast-scalar", "--any-hit"]);
    let lines: Vec<serde_json::Value> =
        out.lines().filter(|l| l.starts_with('{')).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines
        .iter()
        .all(|l| l["kernel"] == "fast-scalar" && l["program"] == "any-hit" && l["exact"] == false));
    CORAY.fails(&["bench", "kernel", "--level", "avx1024"], "fast-scalar");
    // A batch shape of its own.
    let out = CORAY.ok(&[
        "bench",
        "kernel",
        "--runs",
        "1",
        "--level",
        "scalar",
        "--batch-rays",
        "3",
        "--batch-tris",
        "7",
    ]);
    let lines: Vec<serde_json::Value> =
        out.lines().filter(|l| l.starts_with('{')).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(
        lines.len() == 2 && lines.iter().all(|l| l["batch_rays"] == 3 && l["batch_triangles"] == 7),
        "{out}"
    );
    // (A usage error, clap's exit status 2.)
    let o = CORAY.run(&["bench", "kernel", "--batch-rays", "0"]);
    assert!(o.status.code() == Some(2) && String::from_utf8_lossy(&o.stderr).contains("--batch-rays"));
}

/// Without a Vulkan driver: `--backend gpu` stops with a clear message and exit 1; `--backend
/// auto` says so and renders on the CPU, the same image as the CPU co-processor.
#[cfg(feature = "gpu")]
#[test]
fn gpu_backend_without_a_driver() {
    let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "24x18", "--multisample", "0"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    let no_driver = |args: &[&str]| {
        CORAY
            .command()
            .args(args)
            .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
            .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
            .env("WGPU_BACKEND", "vulkan")
            .output()
            .unwrap()
    };
    let o = no_driver(&on("render", scene, view, &["--backend", "gpu", "-o", s(&d.join("g.hdfb"))]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no adapter") && err.contains("mesa-vulkan-drivers"), "{err}");
    let o = no_driver(&on("render", scene, view, &["--backend", "auto", "-o", s(&d.join("a.hdfb"))]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("using the CPU co-processor"), "{err}");
    CORAY.ok(&on("render", scene, view, &["--deferred", "-o", s(&d.join("c.hdfb"))]));
    assert_eq!(std::fs::read(d.join("a.hdfb")).unwrap(), std::fs::read(d.join("c.hdfb")).unwrap());
}

/// `rays` writes one row per sample; `trace` and `render` give identical answers with every
/// `--accel` choice; `export` writes a flat file whose layout walks to its exact length.
#[test]
fn rays_accel_choices_and_export() {
    let g = CORAY.gen("colony", &["--detail", "0.05", "--size", "48x32", "--multisample", "0"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    let (rays, shadow) = (d.join("p.npy"), d.join("s.npy"));
    let out =
        CORAY.ok(&on("rays", scene, view, &["--multisample", "1", "-o", s(&rays), "--shadow", s(&shadow)]));
    assert!(out.contains(&format!("wrote {} camera rays", 48 * 32 * 4)), "{out}");
    let p = coray_formats::npy::read_npy_f32(&rays, 8).unwrap();
    assert_eq!(p.rows, 48 * 32 * 4);
    let sh = coray_formats::npy::read_npy_f32(&shadow, 8).unwrap();
    assert!(sh.rows > 0, "the colony is hit, so there are shadow rays");
    let mut answers = Vec::new();
    for accel in ["grid", "bvh", "grid,bvh", "bvh,grid"] {
        let (h, i, o) = (
            d.join(format!("h-{accel}.npy")),
            d.join(format!("i-{accel}.npy")),
            d.join(format!("o-{accel}.npy")),
        );
        CORAY.ok(&trace(scene, &rays, &h, &["--ids", s(&i), "--accel", accel]));
        CORAY.ok(&trace(scene, &shadow, &o, &["--occlusion", "--accel", accel]));
        let img = d.join(format!("r-{accel}.hdfb"));
        CORAY.ok(&on("render", scene, view, &["-o", s(&img), "--accel", accel]));
        answers.push([h, i, o, img].map(|f| std::fs::read(f).unwrap()));
    }
    for a in &answers[1..] {
        assert!(a == &answers[0], "an --accel choice changed the answers");
    }
    // The stored BVHs meshconv wrote were mapped; damaged ones are rebuilt with a warning and
    // the answers stay the same.
    let h = d.join("h-stored.npy");
    let out = CORAY.ok(&trace(scene, &rays, &h, &[]));
    assert!(!out.contains("warning") && !out.contains("\"stored_bvhs\":0"), "{out}");
    let bvhs: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    assert!(!bvhs.is_empty());
    let mut b = std::fs::read(&bvhs[0]).unwrap();
    let n = b.len();
    b[n - 1] ^= 0x10;
    std::fs::write(&bvhs[0], &b).unwrap();
    let out = CORAY.ok(&trace(scene, &rays, &h, &[]));
    assert!(
        out.contains("warning") && out.contains("payload checksum") && out.contains("from its blob"),
        "{out}"
    );
    assert!(std::fs::read(&h).unwrap() == answers[0][0]);
    // `coray bvh SCENE` stores that tree again, keeping the scene's other trees, and stores
    // its instance tree; then loads map them all without a warning, and a second run keeps all.
    let def = coray_formats::scene::read_scene(scene).unwrap();
    let objects = def.resources.len();
    let meshes: usize =
        def.resources.iter().map(|r| coray_formats::object::read_object(&r.path).unwrap().meshes.len()).sum();
    let out = CORAY.ok(&["bvh", s(scene)]);
    let want = format!(
        "1 mesh BVH(s) of its {objects} objects built and stored, {} already stored; the instance BVH over",
        meshes - 1
    );
    assert!(out.contains(&want) && out.contains("built and stored in"), "{out}\n(wanted {want})");
    let out = CORAY.ok(&trace(scene, &rays, &h, &[]));
    assert!(!out.contains("warning") && !out.contains("\"stored_bvhs\":0"), "{out}");
    let out = CORAY.ok(&["bvh", s(scene)]);
    let want = format!("0 mesh BVH(s) of its {objects} objects built and stored, {meshes} already stored");
    assert!(out.contains(&want) && out.contains("already stored in"), "{out}");
    assert!(std::fs::read(&h).unwrap() == answers[0][0]);
    // `coray bvh --indexed` stores every tree again with indexed leaves; a later `coray bvh`
    // keeps them; the answers and the image are the same bits, and the memory report names
    // the indexed leaves.
    let out = CORAY.ok(&["bvh", "--indexed", s(scene)]);
    assert!(
        out.contains(&format!("{meshes} mesh BVH(s) of its {objects} objects built and stored")),
        "{out}"
    );
    let out = CORAY.ok(&["bvh", s(scene)]);
    assert!(out.contains(&format!("{meshes} already stored")), "{out}");
    let (hi, ii, oi, imgi) =
        (d.join("h-idx.npy"), d.join("i-idx.npy"), d.join("o-idx.npy"), d.join("r-idx.hdfb"));
    CORAY.ok(&trace(scene, &rays, &hi, &["--ids", s(&ii), "--accel", "bvh"]));
    CORAY.ok(&trace(scene, &shadow, &oi, &["--occlusion", "--accel", "bvh"]));
    let out = CORAY.ok(&on("render", scene, view, &["-o", s(&imgi), "--memory", "--accel", "bvh"]));
    assert!(out.contains("indexed leaves") && out.contains("distinct positions"), "{out}");
    assert!(
        [hi, ii, oi, imgi].map(|f| std::fs::read(f).unwrap()) == answers[0],
        "indexed leaves changed the answers"
    );
    // `coray bvh --quantised` (on an 8-wide machine) quantises their nodes too, and again the
    // answers and the image are the same bits.
    let out = CORAY.ok(&["bvh", "--indexed", "--quantised", s(scene)]);
    let eight = coray_accel::bvh::Width::best() == coray_accel::bvh::Width::W8;
    let stored = if eight { format!("{meshes} mesh BVH(s)") } else { format!("{meshes} already stored") };
    assert!(out.contains(&stored), "{out}");
    assert!(CORAY.ok(&["bvh", "--quantised", s(scene)]).contains(&format!("{meshes} already stored")));
    let (hq, iq, oq, imgq) = (d.join("h-q.npy"), d.join("i-q.npy"), d.join("o-q.npy"), d.join("r-q.hdfb"));
    CORAY.ok(&trace(scene, &rays, &hq, &["--ids", s(&iq), "--accel", "bvh"]));
    CORAY.ok(&trace(scene, &shadow, &oq, &["--occlusion", "--accel", "bvh"]));
    let out = CORAY.ok(&on("render", scene, view, &["-o", s(&imgq), "--memory", "--accel", "bvh"]));
    assert!(out.contains("quantised nodes") == eight, "{out}");
    assert!(
        [hq, iq, oq, imgq].map(|f| std::fs::read(f).unwrap()) == answers[0],
        "quantised nodes changed the answers"
    );
    let nb = d.join("nobvh");
    CORAY.ok(&["meshconv", s(&d.join("hull0.3ds")), "-o", s(&nb.join("hull.object")), "--no-bvh"]);
    assert!(std::fs::read_dir(&nb).unwrap().all(|e| e
        .unwrap()
        .path()
        .extension()
        .is_none_or(|e| e != "bvh")));
    // `coray bvh` adds them afterwards, and keeps trees that match.
    let out = CORAY.ok(&["bvh", s(&nb.join("hull.object"))]);
    assert!(out.contains("1 BVH(s) built and stored, 0 already stored"), "{out}");
    let obj = coray_formats::object::read_object(&nb.join("hull.object")).unwrap();
    let m = &obj.meshes[0];
    let blob = coray_formats::blob::MeshBlob::open(&m.blob_path, None).unwrap();
    let w = coray_accel::bvh::Width::best();
    assert!(coray_accel::bvh::MeshBvh::load(m.bvh_path.as_ref().unwrap(), &blob, w).is_ok());
    let out = CORAY.ok(&["bvh", s(&nb.join("hull.object"))]);
    assert!(out.contains("0 BVH(s) built and stored, 1 already stored"), "{out}");
    CORAY.fails(&["bvh", s(&nb.join("missing.object"))], "missing.object");
    let bad = CORAY.run(&trace(scene, &rays, &d.join("x.npy"), &["--accel", "octree"]));
    assert_eq!(bad.status.code(), Some(2), "a bad --accel is a usage error");
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected grid or bvh"));

    let flat = d.join("colony.flat");
    CORAY.ok(&["export", "-s", s(scene), "-o", s(&flat)]);
    let b = std::fs::read(&flat).unwrap();
    let u = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap()) as usize;
    assert_eq!(&b[..8], b"CORAYFLT");
    assert_eq!(u(8), 1);
    let (meshes, instances) = (u(12), u(16));
    assert!(meshes > 0 && instances >= meshes);
    let mut o = 24;
    for _ in 0..meshes {
        let (v, t) = (u(o), u(o + 4));
        o += 8;
        let idx = o + 12 * v;
        assert!((0..3 * t).all(|k| u(idx + 4 * k) < v), "vertex index out of range");
        o += 12 * v + 16 * t;
    }
    o += instances * 52;
    assert_eq!(o, b.len());
}

/// A build without the `rtl-sim` feature says how to get the simulation and exits 1.
#[cfg(not(feature = "rtl-sim"))]
#[test]
fn rtl_sim_backend_without_the_feature() {
    let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "24x18", "--multisample", "0"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    CORAY.fails(
        &on("render", scene, view, &["--deferred", "--backend", "rtl-sim", "-o", s(&d.join("a.hdfb"))]),
        "--features rtl-sim",
    );
    assert!(!d.join("a.hdfb").exists());
}

/// The help names every backend and says what the generated scenes hold (no dragon in
/// "dragons").
#[test]
fn help_lists_the_backends_and_the_scenes_contents() {
    let render = CORAY.ok(&["render", "--help"]);
    for b in [
        "cpu",
        "cpu-avx512",
        "cpu-avx2",
        "cpu-scalar",
        "cpu-fast",
        "cpu-fast-avx512",
        "cpu-fast-avx2",
        "cpu-fast-scalar",
        "cpu-narrow",
        "gpu",
        "gpu-wavefront",
        "rtl-sim",
        "auto",
    ] {
        assert!(render.contains(&format!("- {b}:")), "render --help lacks backend {b}: {render}");
    }
    let gen = CORAY.ok(&["gen", "--help"]);
    for want in ["no dragon", "torus knot", "blob", "terrain", "real-models.sh", "colony", "hulls"] {
        assert!(gen.contains(want), "gen --help lacks \"{want}\": {gen}");
    }
}

/// `coray import` on a glTF node hierarchy (../shared/testdata: four cubes under two parents,
/// one mesh placed twice): the scene renders with both structures and the deferred tracer to
/// one image, and that image is the one of the same scene written by hand in our XML (each
/// node's transform as rotations and translations) within rounding of the transforms.
#[test]
fn gltf_import_renders_as_the_hand_written_scene() {
    let gltf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/testdata/gltf/CubeHierarchy/CubeHierarchy.gltf");
    if !gltf.exists() {
        eprintln!("skipped: ../shared/testdata not found");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = CORAY.ok(&["import", s(&gltf), "-o", s(d), "--size", "64x48", "--multisample", "0"]);
    assert!(log.contains("3 meshes (36 triangles), 4 instances"), "{log}");
    let (scene, view) = (d.join("CubeHierarchy.scene"), d.join("CubeHierarchy.view"));
    let render = |scene: &Path, name: &str, extra: &[&str]| {
        let out = d.join(name);
        let mut args = vec!["render", "-s", s(scene), "-v", s(&view), "-o", s(&out)];
        args.extend_from_slice(extra);
        CORAY.ok(&args);
        coray_formats::hdfb::read_hdfb(&out).unwrap().data
    };
    let direct = render(&scene, "bvh.hdfb", &[]);
    assert_eq!(direct, render(&scene, "grid.hdfb", &["--accel", "grid"]));
    assert_eq!(direct, render(&scene, "deferred.hdfb", &["--deferred"]));
    let lit = direct.chunks(3).filter(|p| p.iter().any(|&c| c > 0.0)).count();
    assert!(lit > 64 * 48 / 10, "{lit} lit pixels");
    // The same scene by hand: the imported objects and lights, each node's world matrix as the
    // rotation and translation it is.
    let text = std::fs::read_to_string(&scene).unwrap();
    let lights = &text[text.find("<light>").unwrap()..text.rfind("</light>").unwrap() + 8];
    let inst = |id: &str, axis_deg: f32, t: [f32; 3]| {
        format!(
            "<instance rsrc=\"{id}\"><transform type=\"rotate\" x=\"1\" y=\"0\" z=\"0\" degrees=\"{axis_deg}\"/>\
             <transform type=\"translate\" x=\"{}\" y=\"{}\" z=\"{}\"/></instance>",
            t[0], t[1], t[2]
        )
    };
    let hand = d.join("hand.scene");
    std::fs::write(
        &hand,
        format!(
            "<scene><resource rel=\"object\" id=\"g\" source=\"Green_cube.object\"/>\
             <resource rel=\"object\" id=\"b\" source=\"Blue_cube.object\"/>\
             <resource rel=\"object\" id=\"r\" source=\"Red_cube.object\"/>{}{}{}{}{lights}</scene>",
            inst("g", 180.0, [2.0, 0.0, 0.0]),
            inst("b", 180.0, [0.0, 0.0, -2.0]),
            inst("r", -90.0, [0.0, 0.0, 0.0]),
            inst("r", -90.0, [0.0, 2.0, 0.0]),
        ),
    )
    .unwrap();
    let by_hand = render(&hand, "hand.hdfb", &[]);
    let differing = direct.iter().zip(&by_hand).filter(|(a, b)| (**a - **b).abs() > 1e-3).count();
    assert!(differing * 200 < direct.len(), "{differing} of {} values differ", direct.len());
    // `coray bvh` on the glTF file (a copy: its import is cached beside it) stores the trees of
    // its import's scene: the meshes' (which the import stored) and the instance tree.
    let src = d.join("src");
    std::fs::create_dir(&src).unwrap();
    for e in std::fs::read_dir(gltf.parent().unwrap()).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, src.join(p.file_name().unwrap())).unwrap();
        }
    }
    let out = CORAY.ok(&["bvh", s(&src.join("CubeHierarchy.gltf"))]);
    assert!(
        out.contains("0 mesh BVH(s) of its 3 objects built and stored, 3 already stored; the instance BVH over 4 instances built and stored"),
        "{out}"
    );
}

/// `coray import` on a pbrt-v4 scene that is not symmetric (a red square at world +x, an
/// instanced grey one at upper -x, seen from +z): pbrt's camera is left-handed, so world +x
/// shows on the image's left, as pbrt renders it. The scene renders with both structures and
/// the deferred tracer to one image, which is that of the same scene written by hand in our
/// XML.
#[test]
fn pbrt_import_renders_as_pbrt_and_as_the_hand_written_scene() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let src = d.join("asym.pbrt");
    std::fs::write(
        &src,
        r#"LookAt 0 0 6  0 0 0  0 1 0
Camera "perspective" "float fov" 40
Film "rgb" "integer xresolution" 64 "integer yresolution" 48
Sampler "independent" "integer pixelsamples" 1
WorldBegin
LightSource "point" "point3 from" [0 0 6] "rgb I" [2 2 2]
LightSource "distant" "point3 from" [-1 1 1] "point3 to" [0 0 0] "rgb L" [3 3 3]
LightSource "infinite" "rgb L" [0.1 0.1 0.1]
ObjectBegin "sq"
  Shape "bilinearmesh" "point3 P" [0 0 0  1 0 0  0 1 0  1 1 0]
ObjectEnd
AttributeBegin
  Material "diffuse" "rgb reflectance" [0.9 0.1 0.1]
  Shape "trianglemesh" "point3 P" [1 -0.5 0  2 -0.5 0  2 0.5 0  1 0.5 0] "integer indices" [0 1 2  0 2 3]
AttributeEnd
AttributeBegin
  Translate -2 0.5 0
  ObjectInstance "sq"
AttributeEnd
"#,
    )
    .unwrap();
    let out = d.join("imp");
    let log = CORAY.ok(&["import", s(&src), "-o", s(&out)]);
    assert!(log.contains("2 meshes (4 triangles), 2 instances"), "{log}");
    assert!(log.contains("1 samples per pixel asked for: the view takes 1 (multisample 0)"), "{log}");
    let (scene, view) = (out.join("asym.scene"), out.join("asym.view"));
    let render = |scene: &Path, view: &Path, name: &str, extra: &[&str]| {
        let o = d.join(name);
        let mut args = vec!["render", "-s", s(scene), "-v", s(view), "-o", s(&o)];
        args.extend_from_slice(extra);
        CORAY.ok(&args);
        let img = coray_formats::hdfb::read_hdfb(&o).unwrap();
        assert_eq!((img.width, img.height), (64, 48));
        img.data
    };
    assert!(std::fs::read_to_string(&scene).unwrap().contains("<light type=\"directional\">"));
    let direct = render(&scene, &view, "bvh.hdfb", &[]);
    // The environment is what the rays that miss see.
    assert_eq!(&direct[..3], &[0.1, 0.1, 0.1], "the corner sees the environment");
    assert_eq!(direct, render(&scene, &view, "grid.hdfb", &["--accel", "grid"]));
    assert_eq!(direct, render(&scene, &view, "deferred.hdfb", &["--deferred"]));
    // Red pixels (the square at world +x) on the left; grey ones (the instance at world -x,
    // above the middle) on the right, in the upper half.
    let (mut red, mut grey) = (Vec::new(), Vec::new());
    for (k, p) in direct.chunks(3).enumerate() {
        let (x, y) = ((k % 64) as f32, (k / 64) as f32);
        if p[0] > 0.2 && p[1] < 0.3 * p[0] {
            red.push((x, y));
        } else if p[0] > 0.2 && (p[0] - p[1]).abs() < 0.01 {
            grey.push((x, y));
        }
    }
    let mean = |v: &[(f32, f32)]| {
        let n = v.len().max(1) as f32;
        (v.iter().map(|p| p.0).sum::<f32>() / n, v.iter().map(|p| p.1).sum::<f32>() / n)
    };
    assert!(red.len() > 30 && grey.len() > 30, "{} red, {} grey pixels", red.len(), grey.len());
    let ((rx, ry), (gx, gy)) = (mean(&red), mean(&grey));
    assert!(rx < 28.0 && gx > 36.0, "red at x {rx}, grey at x {gx}: the image is mirrored");
    assert!(gy < ry && gy < 24.0, "grey at y {gy}, red at y {ry}");
    // The same scene by hand: the imported objects, the instance as a translation, and a
    // camera at +z whose x axis is world -x (pbrt's LookAt).
    let hand_scene = out.join("hand.scene");
    std::fs::write(
        &hand_scene,
        "<scene version=\"2\"><resource rel=\"object\" id=\"sq\" source=\"sq.object\"/>\
         <resource rel=\"object\" id=\"w\" source=\"world.object\"/>\
         <instance rsrc=\"sq\"><transform type=\"translate\" x=\"-2\" y=\"0.5\" z=\"0\"/></instance>\
         <instance rsrc=\"w\"/>\
         <light><position x=\"0\" y=\"0\" z=\"6\"/><color name=\"ambient\" r=\"0.05\" g=\"0.05\" b=\"0.05\"/>\
         <color name=\"diffuse\" r=\"1\" g=\"1\" b=\"1\"/><color name=\"specular\" r=\"1\" g=\"1\" b=\"1\"/></light>\
         <light type=\"directional\"><direction x=\"1\" y=\"-1\" z=\"-1\"/><color name=\"ambient\" r=\"0.05\" g=\"0.05\" b=\"0.05\"/>\
         <color name=\"diffuse\" r=\"1\" g=\"1\" b=\"1\"/><color name=\"specular\" r=\"1\" g=\"1\" b=\"1\"/></light>\
         <light type=\"environment\"><color name=\"diffuse\" r=\"0.1\" g=\"0.1\" b=\"0.1\"/></light></scene>",
    )
    .unwrap();
    let hand_view = out.join("hand.view");
    std::fs::write(
        &hand_view,
        "<view><buffer width=\"64\" height=\"48\"/><camera fov=\"40\" near=\"0\" multisample=\"0\">\
         <transform type=\"scale\" x=\"-1\" y=\"1\" z=\"1\"/><transform type=\"translate\" x=\"0\" y=\"0\" z=\"6\"/>\
         <transform type=\"invert\"/></camera></view>",
    )
    .unwrap();
    let by_hand = render(&hand_scene, &hand_view, "hand.hdfb", &[]);
    let differing = direct.iter().zip(&by_hand).filter(|(a, b)| (**a - **b).abs() > 1e-3).count();
    assert!(differing * 200 < direct.len(), "{differing} of {} values differ", direct.len());
}

/// `coray render -s SCENE.pbrt`: the import goes into SCENE.pbrt.coray beside it and the image
/// to SCENE.png; a second render reuses the import; changing a file it includes imports again,
/// and the image follows the change.
#[test]
fn render_takes_a_pbrt_file_and_reuses_its_import_until_a_source_changes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let src = d.join("room.pbrt");
    std::fs::write(
        &src,
        "LookAt 0 0 5  0 0 0  0 1 0\nCamera \"perspective\" \"float fov\" 50\n\
         Film \"rgb\" \"integer xresolution\" 32 \"integer yresolution\" 24\n\
         WorldBegin\nLightSource \"point\" \"point3 from\" [0 0 5]\n\
         Texture \"gone\" \"spectrum\" \"imagemap\" \"string filename\" \"nothere.png\"\n\
         AttributeBegin\nMaterial \"diffuse\" \"texture reflectance\" \"gone\"\n\
         Shape \"trianglemesh\" \"point3 P\" [5 5 0  6 5 0  5 6 0] \"integer indices\" [0 1 2]\nAttributeEnd\n\
         Include \"geometry.pbrt\"\n",
    )
    .unwrap();
    let geometry = |colour: &str| {
        std::fs::write(
            d.join("geometry.pbrt"),
            format!(
                "Material \"diffuse\" \"rgb reflectance\" [{colour}]\n\
                 Shape \"trianglemesh\" \"point3 P\" [-1 -1 0  1 -1 0  1 1 0  -1 1 0] \"integer indices\" [0 1 2  0 2 3]\n"
            ),
        )
        .unwrap()
    };
    geometry("0.8 0.2 0.2");
    let png = d.join("room.png");
    let log = CORAY.ok(&["render", "-s", s(&src), "-o", s(&d.join("a.hdfb"))]);
    assert!(log.contains("importing") && d.join("room.pbrt.coray/room.scene").exists(), "{log}");
    let stamp = std::fs::read_to_string(d.join("room.pbrt.coray/import.stamp")).unwrap();
    assert!(stamp.contains("geometry.pbrt"), "the stamp lists the included file:\n{stamp}");
    // A texture the import looked for and did not find is listed as missing.
    assert!(stamp.contains("missing - ") && stamp.contains("nothere.png"), "{stamp}");
    let log = CORAY.ok(&["render", "-s", s(&src)]);
    assert!(log.contains("is unchanged") && png.exists(), "{log}");
    let a = coray_formats::hdfb::read_hdfb(&d.join("a.hdfb")).unwrap();
    let centre = |img: &coray_formats::hdfb::FloatImage| img.pixel(16, 12).to_vec();
    assert!(centre(&a)[0] > 2.0 * centre(&a)[1], "red: {:?}", centre(&a));
    // A changed included file (another size, so no clock granularity can hide it).
    geometry("0.1 0.9 0.15");
    let log = CORAY.ok(&["render", "-s", s(&src), "-o", s(&d.join("b.hdfb"))]);
    assert!(log.contains("importing") && !log.contains("unchanged"), "{log}");
    let b = coray_formats::hdfb::read_hdfb(&d.join("b.hdfb")).unwrap();
    assert!(centre(&b)[1] > 2.0 * centre(&b)[0], "green after the change: {:?}", centre(&b));
    // A scene file still needs its view.
    CORAY.fails(&["render", "-s", s(&d.join("room.pbrt.coray/room.scene"))], "--view is needed");
    // A folder of the cache's name that coray did not make is never replaced.
    std::fs::copy(&src, d.join("other.pbrt")).unwrap();
    std::fs::create_dir(d.join("other.pbrt.coray")).unwrap();
    std::fs::write(d.join("other.pbrt.coray/notes.txt"), "mine").unwrap();
    CORAY.fails(&["render", "-s", s(&d.join("other.pbrt"))], "is not an import coray made");
    assert!(d.join("other.pbrt.coray/notes.txt").exists());
}

/// The glTF counterpart of the pbrt test above: glTF's camera space is right-handed (looking
/// down -z, +x right), so a red triangle at world +x seen from +z shows on the image's right.
#[test]
fn gltf_import_is_not_mirrored() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let src = d.join("asym.gltf");
    std::fs::write(
        &src,
        r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
  "nodes": [{"mesh": 0}, {"camera": 0, "translation": [0, 0, 6]}],
  "cameras": [{"type": "perspective", "perspective": {"yfov": 0.7, "aspectRatio": 1.3333, "znear": 0.1}}],
  "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.9, 0.1, 0.1, 1], "metallicFactor": 0}}],
  "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "material": 0}]}],
  "buffers": [{"uri": "data:application/octet-stream;base64,AACAPwAAAL8AAAAAAAAAQAAAAL8AAAAAAADAPwAAAD8AAAAA", "byteLength": 36}],
  "bufferViews": [{"buffer": 0, "byteLength": 36}],
  "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [1, -0.5, 0], "max": [2, 0.5, 0]}]}"#,
    )
    .unwrap();
    let out = d.join("imp");
    CORAY.ok(&["import", s(&src), "-o", s(&out), "--size", "64x48", "--multisample", "0"]);
    let o = d.join("a.hdfb");
    CORAY.ok(&["render", "-s", s(&out.join("asym.scene")), "-v", s(&out.join("asym.view")), "-o", s(&o)]);
    let img = coray_formats::hdfb::read_hdfb(&o).unwrap();
    let red: Vec<f32> = img
        .data
        .chunks(3)
        .enumerate()
        .filter(|(_, p)| p[0] > 0.2 && p[1] < 0.3 * p[0])
        .map(|(k, _)| (k % 64) as f32)
        .collect();
    assert!(red.len() > 20, "{} red pixels", red.len());
    let x = red.iter().sum::<f32>() / red.len() as f32;
    assert!(x > 36.0, "red at x {x}: the image is mirrored");
    // The same scene by hand: the imported object where the node puts it (nowhere else), the
    // import's lights (the file has none: they are placed beside the camera), and a camera at
    // +z looking down -z with glTF's yfov of 0.7 radians.
    let imported = std::fs::read_to_string(out.join("asym.scene")).unwrap();
    let lights = &imported[imported.find("<light>").unwrap()..imported.rfind("</light>").unwrap() + 8];
    let hand_scene = out.join("hand.scene");
    std::fs::write(
        &hand_scene,
        format!("<scene><resource rel=\"object\" id=\"m\" source=\"mesh0.object\"/><instance rsrc=\"m\"/>{lights}</scene>"),
    )
    .unwrap();
    let hand_view = out.join("hand.view");
    std::fs::write(
        &hand_view,
        format!(
            "<view><buffer width=\"64\" height=\"48\"/><camera fov=\"{}\" near=\"0.1\" multisample=\"0\">\
             <transform type=\"translate\" x=\"0\" y=\"0\" z=\"-6\"/></camera></view>",
            0.7f32.to_degrees()
        ),
    )
    .unwrap();
    let h = d.join("hand.hdfb");
    CORAY.ok(&["render", "-s", s(&hand_scene), "-v", s(&hand_view), "-o", s(&h)]);
    let by_hand = coray_formats::hdfb::read_hdfb(&h).unwrap();
    let differing = img.data.iter().zip(&by_hand.data).filter(|(a, b)| (**a - **b).abs() > 1e-3).count();
    assert!(differing * 200 < img.data.len(), "{differing} of {} values differ", img.data.len());
}

/// A glTF quad with a 2 x 2 base colour texture (a PNG beside it) and texture coordinates:
/// imported (the blob gains its texture coordinates, the object its texture), lit by an
/// environment light only, every pixel is the light times the base colour factor times the
/// texture sampled bilinearly at the hit, both written out again here; the deferred tracer
/// gives the same image.
#[test]
fn gltf_base_colour_texture_is_sampled_at_each_hit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The quad [-1, 1]^2 at z = 0, u along +x, v down (glTF's convention), two triangles.
    let mut bin = Vec::new();
    for p in [[-1f32, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]] {
        p.iter().for_each(|c| bin.extend_from_slice(&c.to_le_bytes()));
    }
    for t in [[0f32, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]] {
        t.iter().for_each(|c| bin.extend_from_slice(&c.to_le_bytes()));
    }
    for i in [0u16, 1, 2, 0, 2, 3] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    std::fs::write(d.join("quad.bin"), &bin).unwrap();
    let texels: [[u8; 3]; 4] = [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]];
    image::RgbImage::from_raw(2, 2, texels.concat()).unwrap().save(d.join("tex.png")).unwrap();
    let (fov, eye) = (0.9f32, 2.2f32);
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, {"camera": 0, "translation": [0.0, 0.0, eye]}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": fov, "znear": 0.01, "aspectRatio": 1.0}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.75, 1.0, 1.0], "metallicFactor": 0.0,
            "baseColorTexture": {"index": 0}}}],
        "textures": [{"source": 0}],
        "images": [{"uri": "tex.png"}],
        "buffers": [{"uri": "quad.bin", "byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 48},
            {"buffer": 0, "byteOffset": 48, "byteLength": 32},
            {"buffer": 0, "byteOffset": 80, "byteLength": 12}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-1, -1, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}
        ]
    });
    let src = d.join("quad.gltf");
    std::fs::write(&src, serde_json::to_vec(&doc).unwrap()).unwrap();
    let out = d.join("imp");
    let (w, h) = (40u32, 40u32);
    let log = CORAY.ok(&["import", s(&src), "-o", s(&out), "--size", "40x40", "--multisample", "0"]);
    assert!(!log.contains("texture"), "no texture warning: {log}");
    let object = std::fs::read_to_string(out.join("mesh0.object")).unwrap();
    assert!(
        object.contains("<object name=\"mesh0\" version=\"2\">") && object.contains("<texture src=\"tex-"),
        "{object}"
    );
    // Lit by a white environment only: a pixel is the albedo.
    let scene_file = out.join("quad.scene");
    let scene = std::fs::read_to_string(&scene_file).unwrap();
    let start = scene.find("  <!-- LIGHTS -->").unwrap();
    let scene = format!(
        "{}  <light type=\"environment\"><color name=\"diffuse\" r=\"1\" g=\"1\" b=\"1\"/></light>\n</scene>\n",
        scene[..start].replace("<scene>", "<scene version=\"2\">")
    );
    std::fs::write(&scene_file, scene).unwrap();
    let view = out.join("quad.view");
    let render = |name: &str, extra: &[&str]| {
        let o = d.join(name);
        let mut args = vec!["render", "-s", s(&scene_file), "-v", s(&view), "-o", s(&o)];
        args.extend_from_slice(extra);
        CORAY.ok(&args);
        coray_formats::hdfb::read_hdfb(&o).unwrap()
    };
    let img = render("direct.hdfb", &[]);
    assert_eq!(img.data, render("deferred.hdfb", &["--deferred"]).data, "the deferred image differs");
    // sRGB 0 and 255 decode to 0 and 1; bilinear between texel centres, repeating.
    let texel = |x: i64, y: i64| {
        let t = texels[(y.rem_euclid(2) * 2 + x.rem_euclid(2)) as usize];
        [0, 1, 2].map(|k| t[k] as f32 / 255.0)
    };
    let base = [0.5f32, 0.75, 1.0];
    let t = (fov / 2.0).tan();
    let mut checked = 0;
    for y in 0..h {
        for x in 0..w {
            // Where the pixel's ray meets z = 0, and its texture coordinates there.
            let px = ((x as f32 + 0.5) / w as f32 * 2.0 - 1.0) * t * eye;
            let py = (1.0 - (y as f32 + 0.5) / h as f32 * 2.0) * t * eye;
            if px.abs() > 0.98 || py.abs() > 0.98 {
                continue;
            }
            let (u, v) = ((px + 1.0) / 2.0, (1.0 - py) / 2.0);
            let (sx, sy) = (u * 2.0 - 0.5, v * 2.0 - 0.5);
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            let got = img.pixel(x, y);
            for k in 0..3 {
                let top = texel(x0, y0)[k] * (1.0 - fx) + texel(x0 + 1, y0)[k] * fx;
                let bottom = texel(x0, y0 + 1)[k] * (1.0 - fx) + texel(x0 + 1, y0 + 1)[k] * fx;
                let want = base[k] * (top * (1.0 - fy) + bottom * fy);
                assert!(
                    (got[k] - want).abs() < 2e-3,
                    "pixel ({x}, {y}) channel {k}: {} against {want}",
                    got[k]
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked} pixels checked");
}

/// `render --memory`: where the scene's bytes go, line by line, with the totals per distinct
/// triangle and per instance that the lines add up to, and what the render reads of them (with
/// stored BVHs and their shading tables, nothing of the blobs).
#[test]
fn render_memory_report() {
    let g = CORAY.gen("dragons", &["--detail", "0.02", "--size", "32x24", "--multisample", "0"]);
    let out = CORAY.ok(&on("render", &g.scene, &g.view, &["-o", s(&g.dir().join("m.hdfb")), "--memory"]));
    for want in [
        "blob positions",
        "mesh BVH triangle blocks",
        "shading tables",
        "instance BVH",
        "peak resident memory",
    ] {
        assert!(out.contains(want), "{want}: {out}");
    }
    let unread = |l: &str| l.ends_with("(not read by the render)");
    for l in out.lines().filter(|l| l.starts_with("blob ")) {
        assert!(unread(l), "{l}: {out}");
    }
    // The per-triangle lines add up to the stated totals.
    let tri_lines: Vec<(f64, bool)> = out
        .lines()
        .filter_map(|l| {
            let (before, _) = l.split_once("/ triangle")?;
            Some((before.split_whitespace().last().unwrap().parse::<f64>().unwrap(), !unread(l)))
        })
        .collect();
    let per_tri: f64 = tri_lines.iter().map(|t| t.0).sum();
    let per_tri_read: f64 = tri_lines.iter().filter(|t| t.1).map(|t| t.0).sum();
    let totals = out.lines().find_map(|l| l.strip_prefix("per distinct triangle: ")).unwrap();
    let number = |after: &str| -> f64 {
        let at = totals.find(after).unwrap_or_else(|| panic!("{after}: {totals}"));
        totals[..at].split([' ', '(']).rfind(|w| !w.is_empty()).unwrap().parse().unwrap()
    };
    let (total, read) = (number(" bytes ("), number(" read by the render"));
    let slack = 0.1 * tri_lines.len() as f64;
    assert!((per_tri - total).abs() < slack, "{per_tri} against {total}: {out}");
    assert!((per_tri_read - read).abs() < slack, "{per_tri_read} against {read}: {out}");
    assert!(read < total && read > 30.0, "{out}");
    assert!(total > 50.0, "{out}");
}
