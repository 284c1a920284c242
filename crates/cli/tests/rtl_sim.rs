//! `--backend rtl-sim`: the FPGA design in cycle-accurate simulation renders a generated scene
//! (primary rays closest hit, shadow rays any hit) to the same image as the CPU co-processor
//! and the direct tracer, bit for bit (the reduced-precision core, `CORAY_RTL_NARROW=1`, to
//! the image of `--backend cpu-narrow`); `coray stats` reports its cycles. Built only with the
//! `rtl-sim` feature (Verilator): `.ci/run` runs it as
//! `cargo test -p coray --features rtl-sim --test rtl_sim`.
#![cfg(feature = "rtl-sim")]

use coray_testkit::cli::{on, s, Coray};

const CORAY: Coray = Coray::new(env!("CARGO_BIN_EXE_coray"));

#[test]
fn rtl_sim_renders_the_cpu_image_and_counts_cycles() {
    let g = CORAY.gen("dragons", &["--detail", "0.03", "--size", "48x36", "--multisample", "0"]);
    let (d, scene, view) = (g.dir(), &g.scene, &g.view);
    let render = |backend: &str, out: &str| {
        let mut args = on("render", scene, view, &["-o"]);
        let path = d.join(out);
        args.push(s(&path));
        if !backend.is_empty() {
            args.extend(["--deferred", "--backend", backend]);
        }
        // Small tasks, so that a render takes several and the ping-pong slots are used.
        args.extend(["--task-bytes", "65536"]);
        let log = CORAY.ok(&args);
        (std::fs::read(&path).unwrap(), log)
    };
    let (rtl, log) = render("rtl-sim", "rtl.hdfb");
    assert!(log.contains("rtl-sim"), "{log}");
    let direct = {
        CORAY.ok(&on("render", scene, view, &["-o", s(&d.join("direct.hdfb"))]));
        std::fs::read(d.join("direct.hdfb")).unwrap()
    };
    if log.contains("narrow format") {
        // The reduced-precision core (CORAY_RTL_NARROW=1) renders its model's image, which
        // differs from the exact one.
        let (narrow, _) = render("cpu-narrow", "narrow.hdfb");
        assert!(rtl == narrow, "rtl-sim (narrow) and cpu-narrow images differ");
        assert!(rtl != direct, "the narrow image equals the exact one: the variant is not in effect");
    } else {
        let (cpu, _) = render("cpu", "cpu.hdfb");
        assert!(rtl == cpu, "rtl-sim and cpu images differ");
        assert!(rtl == direct, "rtl-sim and direct images differ");
    }
    let img = coray_formats::hdfb::read_hdfb(&d.join("rtl.hdfb")).unwrap();
    assert!(img.data.iter().any(|&v| v > 0.0), "black image");

    let json = d.join("stats.json");
    let out = CORAY.ok(&on(
        "stats",
        scene,
        view,
        &["--backend", "rtl-sim", "--no-direct", "--task-bytes", "65536", "--json", s(&json)],
    ));
    assert!(out.contains("co-processor clock cycles") && out.contains("projected tests per second"), "{out}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let c = &v["cycles"];
    let total = c["total"].as_u64().unwrap();
    let per_batch: u64 =
        c["per_batch"].as_array().unwrap().iter().map(|b| b["cycles"].as_u64().unwrap()).sum();
    assert!(per_batch > 0 && per_batch <= total, "{c}");
    let tpc = c["tests_per_cycle"].as_f64().unwrap();
    assert!(tpc > 0.0 && tpc <= 2.0 + 1e-9, "{tpc}");
    assert_eq!(
        c["per_batch"].as_array().unwrap().len() as u64,
        v["batches"]["primary_batches"].as_u64().unwrap() + v["batches"]["shadow_batches"].as_u64().unwrap()
    );
}
