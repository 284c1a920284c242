//! Renders in parts: `--region` and `--tile` fragments merged into the single render bit for
//! bit, `coray merge` refusing fragments that do not belong together, and `--checkpoint`
//! resuming after SIGKILL at random moments with the uninterrupted image.

use coray_testkit::cli::{on, s, Coray};
use std::path::Path;

const CORAY: Coray = Coray::new(env!("CARGO_BIN_EXE_coray"));

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn fragments_merge_into_the_single_render_for_any_split() {
    let g = CORAY.gen("dragons", &["--detail", "0.03", "--size", "83x61", "--multisample", "1"]);
    let d = g.dir();
    let whole = d.join("whole.hdfb");
    CORAY.ok(&on("render", &g.scene, &g.view, &["-o", s(&whole)]));
    // Bands of rows (--tile I/N) for several N.
    for n in [1u32, 2, 4] {
        let mut files = Vec::new();
        for i in 0..n {
            let f = d.join(format!("t{i}of{n}.hdfb"));
            CORAY.ok(&on("render", &g.scene, &g.view, &["--tile", &format!("{i}/{n}"), "-o", s(&f)]));
            files.push(f);
        }
        let out = d.join(format!("m{n}.hdfb"));
        let mut args = vec!["merge"];
        args.extend(files.iter().rev().map(|f| s(f)));
        args.extend(["-o", s(&out)]);
        CORAY.ok(&args);
        assert_eq!(bytes(&out), bytes(&whole), "{n} bands");
    }
    // Rectangles that cut across tiles, rendered with different thread counts.
    let cuts = [[0, 0, 37, 20], [37, 0, 83, 20], [0, 20, 50, 61], [50, 20, 83, 61]];
    let mut files = Vec::new();
    for (k, r) in cuts.iter().enumerate() {
        let f = d.join(format!("r{k}.hdfb"));
        let region = format!("{},{},{},{}", r[0], r[1], r[2], r[3]);
        let threads = ["1", "2"][k % 2];
        CORAY.ok(&on("render", &g.scene, &g.view, &["--region", &region, "--threads", threads, "-o", s(&f)]));
        files.push(f);
    }
    let png = d.join("m.png");
    let mut args = vec!["merge"];
    args.extend(files.iter().map(|f| s(f)));
    let out = d.join("m.hdfb");
    CORAY.ok(&[args.clone(), vec!["-o", s(&out)]].concat());
    assert_eq!(bytes(&out), bytes(&whole));
    CORAY.ok(&[args.clone(), vec!["-o", s(&png)]].concat());
    CORAY.ok(&["fbconv", s(&whole), s(&d.join("w.png"))]);
    assert_eq!(bytes(&png), bytes(&d.join("w.png")));

    // Refusals, each naming what is wrong.
    CORAY.fails(&["merge", s(&files[0]), s(&files[1]), s(&files[2]), "-o", s(&out)], "a part is missing");
    CORAY.fails(&["merge", s(&files[0]), s(&files[0]), "-o", s(&out)], "overlap");
    // A fragment of another render: the same scene seen with other options.
    let other = d.join("other.hdfb");
    CORAY.ok(&on(
        "render",
        &g.scene,
        &g.view,
        &["--region", "50,20,83,61", "--shadow-offset-scale", "2", "-o", s(&other)],
    ));
    CORAY.fails(
        &["merge", s(&files[0]), s(&files[1]), s(&files[2]), s(&other), "-o", s(&out)],
        "parts of different renders",
    );
    CORAY.fails(&["merge", s(&whole), "-o", s(&out)], "expected a fragment");
    CORAY.fails(&["fbconv", s(&files[0]), s(&d.join("x.png"))], "coray merge");
    CORAY.fails(
        &on("render", &g.scene, &g.view, &["--region", "0,0,84,10", "-o", s(&out)]),
        "must lie inside",
    );
    CORAY.fails(
        &on("render", &g.scene, &g.view, &["--region", "0,0,8,10", "-o", s(&png)]),
        "name a .hdfb output",
    );
    CORAY.fails(&on("render", &g.scene, &g.view, &["--tile", "0/9", "-o", s(&out)]), "fewer than 9 parts");
    CORAY.fails(
        &on("render", &g.scene, &g.view, &["--tile", "0/2", "--deferred", "-o", s(&out)]),
        "work with the direct tracer",
    );
    let bad = d.join("bad.hdfb");
    let mut b = bytes(&files[0]);
    b.truncate(b.len() - 4);
    std::fs::write(&bad, b).unwrap();
    CORAY.fails(&["merge", s(&bad), s(&files[1]), "-o", s(&out)], "bad.hdfb: byte");
}

/// Renders with a checkpoint, killed (SIGKILL) at a random moment, then run again to the end:
/// the image equals the uninterrupted render's, bit for bit.
#[test]
fn checkpoint_resumes_after_sigkill_with_the_same_image() {
    let g = CORAY.gen("dragons", &["--detail", "0.2", "--size", "400x300", "--multisample", "2"]);
    let d = g.dir();
    let whole = d.join("whole.hdfb");
    let t0 = std::time::Instant::now();
    CORAY.ok(&on("render", &g.scene, &g.view, &["-o", s(&whole), "--threads", "2"]));
    let full = t0.elapsed();
    // Kill times spread over the render's own duration (seeded, so a failure repeats).
    let mut rng = coray_testkit::Rng::xorshift(0x5eed);
    // 400x300 in 64-pixel tiles.
    let (tiles, mut partial) = (7 * 5, 0);
    for run in 0..4 {
        let ck = d.join(format!("ck{run}"));
        let out = d.join(format!("out{run}.hdfb"));
        let args =
            on("render", &g.scene, &g.view, &["-o", s(&out), "--checkpoint", s(&ck), "--threads", "2"]);
        let mut child = CORAY.command().args(&args).stderr(std::process::Stdio::null()).spawn().unwrap();
        let wait = full.mul_f32(0.2 + 0.8 * rng.f());
        std::thread::sleep(wait);
        let _ = child.kill(); // SIGKILL on Unix
        let _ = child.wait();
        let kept = std::fs::read_dir(&ck).map(|r| r.count()).unwrap_or(0);
        eprintln!("run {run}: killed after {wait:?} of {full:?}, {kept} tiles kept");
        partial += (kept > 0 && kept < tiles) as u32;
        let log = CORAY.ok(&args);
        assert!(log.contains("already rendered"), "{log}");
        assert_eq!(bytes(&out), bytes(&whole), "run {run}: killed after {wait:?} with {kept} files kept");
    }
    // A checkpointed part (--tile with --checkpoint), run twice: the same fragment as without.
    let (plain, part, ckp) = (d.join("plain.hdfb"), d.join("part.hdfb"), d.join("ckpart"));
    CORAY.ok(&on("render", &g.scene, &g.view, &["--tile", "1/2", "-o", s(&plain)]));
    let args = on("render", &g.scene, &g.view, &["--tile", "1/2", "--checkpoint", s(&ckp), "-o", s(&part)]);
    CORAY.ok(&args);
    assert_eq!(bytes(&part), bytes(&plain));
    let again = CORAY.ok(&args);
    assert!(again.contains("checkpoint") && again.contains("already rendered"), "{again}");
    assert!(!again.contains(": 0 of"), "the second run found no tiles: {again}");
    assert_eq!(bytes(&part), bytes(&plain));
    // At least one kill came while the render was under way (tiles kept, others not).
    assert!(partial > 0, "no run was killed part way");
    // A checkpoint of another render is refused.
    let (ck, x) = (d.join("ck0"), d.join("x.hdfb"));
    let args =
        on("render", &g.scene, &g.view, &["-o", s(&x), "--checkpoint", s(&ck), "--shadow-offset-scale", "3"]);
    CORAY.fails(&args, "holds tiles of another render");
}
