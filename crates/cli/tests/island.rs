//! `coray gen island` at a small scale: its binary instance table, and one image whatever
//! traces it (stored structures or rebuilt ones, BVHs or grids, direct or deferred).

use coray_formats::instances::{write_instance_table, InstanceRecord, InstanceTable};
use coray_testkit::cli::{on, s, Coray};

const CORAY: Coray = Coray::new(env!("CARGO_BIN_EXE_coray"));

#[test]
fn island_renders_alike_with_rebuilt_structures_grids_and_the_deferred_tracer() {
    let g = CORAY.gen("island", &["--scale", "1e-3", "--size", "64x48", "--multisample", "1"]);
    let d = g.dir();
    let table = InstanceTable::open(&d.join("island.instances")).unwrap();
    assert!(table.len() > 300, "{}", table.len());
    let render = |name: &str, args: &[&str]| {
        let out = d.join(name);
        let mut a = vec!["-o", s(&out)];
        a.extend(args);
        let log = CORAY.ok(&on("render", &g.scene, &g.view, &a));
        (std::fs::read(&out).unwrap(), log)
    };
    let (stored, log) = render("stored.hdfb", &["--memory"]);
    assert!(log.contains("stored BVHs mapped"), "{log}");
    let img = coray_formats::hdfb::read_hdfb(&d.join("stored.hdfb")).unwrap();
    // Sky above, lit ground and plants below: not one colour.
    let px = |x: usize, y: usize| &img.data[3 * (y * 64 + x)..3 * (y * 64 + x) + 3];
    assert_ne!(px(32, 2), px(32, 40), "one colour");
    for (name, args) in [
        ("grid.hdfb", vec!["--accel", "grid"]),
        ("deferred.hdfb", vec!["--deferred", "--accel", "bvh"]),
        ("deferred-grid.hdfb", vec!["--deferred"]),
        ("threads.hdfb", vec!["--threads", "1"]),
    ] {
        assert!(render(name, &args).0 == stored, "{name} differs from the render with stored BVHs");
    }
    // A compact instance BVH (leaves of several instances): the same image.
    let log = CORAY.ok(&["bvh", "--compact", s(&g.scene)]);
    assert!(log.contains("the compact instance BVH over"), "{log}");
    let (compact, log) = render("compact.hdfb", &["--memory"]);
    assert!(log.contains("instance BVH (compact"), "{log}");
    assert!(compact == stored, "the render with a compact instance BVH differs");
    // Mesh BVHs with indexed leaves: the same image, and the memory report names them.
    let log = CORAY.ok(&["bvh", "--indexed", s(&g.scene)]);
    assert!(log.contains("mesh BVH(s) of its") && !log.contains(" 0 mesh BVH(s)"), "{log}");
    let (indexed, log) = render("indexed.hdfb", &["--memory"]);
    assert!(log.contains("mesh BVH indexed leaves") && log.contains("stored BVHs mapped"), "{log}");
    assert!(indexed == stored, "the render with indexed leaves differs");
    for (name, args) in [
        ("indexed-deferred.hdfb", vec!["--deferred", "--accel", "bvh"]),
        ("indexed-1.hdfb", vec!["--threads", "1"]),
    ] {
        assert!(render(name, &args).0 == stored, "{name} differs from the render with stored BVHs");
    }
    // Without the stored BVHs, built at load: the same image.
    for e in std::fs::read_dir(d).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "bvh") {
            std::fs::remove_file(p).unwrap();
        }
    }
    let (rebuilt, log) = render("rebuilt.hdfb", &[]);
    assert!(!log.contains("stored BVHs mapped"), "{log}");
    assert!(rebuilt == stored, "the render with rebuilt BVHs differs");
}

#[test]
fn bad_instance_tables_name_the_file_and_the_record() {
    let g = CORAY.gen("island", &["--scale", "1e-4", "--size", "16x12", "--multisample", "0"]);
    let table = g.dir().join("island.instances");
    let t = InstanceTable::open(&table).unwrap();
    let good: Vec<InstanceRecord> = (0..t.len()).map(|i| t.record(i)).collect();
    drop(t);
    let resources = std::fs::read_to_string(&g.scene).unwrap().matches("<resource ").count();
    let render = on("render", &g.scene, &g.view, &["-o", "x.hdfb"]);
    let mut bad = good.clone();
    bad[3].resource = resources as u32;
    write_instance_table(&table, &bad).unwrap();
    CORAY.fails(
        &render,
        &format!("island.instances: byte {}: record 3: resource index {resources}", 40 + 3 * 52),
    );
    let mut bad = good.clone();
    bad[1].rows[1] = [0.0; 4];
    write_instance_table(&table, &bad).unwrap();
    CORAY.fails(&render, "record 1: its transform cannot be inverted");
    let mut bad = good.clone();
    bad[2].rows[0][3] = f32::NAN;
    write_instance_table(&table, &bad).unwrap();
    CORAY.fails(&render, "record 2: its transform has a value that is not finite");
    // A scale too small for f32's inverse.
    let mut bad = good.clone();
    bad[0].rows = [[1e-39, 0.0, 0.0, 0.0], [0.0, 1e-39, 0.0, 0.0], [0.0, 0.0, 1e-39, 0.0]];
    write_instance_table(&table, &bad).unwrap();
    CORAY.fails(&render, "record 0: its transform or its inverse is beyond f32's range");
    // Many records (converted in blocks on several threads): a bad one in a late block is the
    // one named.
    let mut many: Vec<InstanceRecord> = (0..150_000).map(|i| good[i % good.len()]).collect();
    many[140_001].resource = 1000;
    write_instance_table(&table, &many).unwrap();
    CORAY.fails(&render, &format!("byte {}: record 140001: resource index 1000", 40 + 140_001 * 52));
    // Cut short: the header's count and the file's size disagree.
    let bytes = std::fs::read(&table).unwrap();
    std::fs::write(&table, &bytes[..bytes.len() - 10]).unwrap();
    CORAY.fails(&render, "island.instances: byte 16: the header counts");
    // The scene's line is named too, and an old scene version refuses the element.
    let text = std::fs::read_to_string(&g.scene).unwrap();
    std::fs::write(&g.scene, text.replace("<scene version=\"3\">", "<scene version=\"2\">")).unwrap();
    CORAY.fails(&render, "<instances> needs <scene version=\"3\">");
}

/// `coray gen --compact --indexed` stores the compact instance BVH and indexed mesh BVHs (the
/// island's at once; a small scene's after it is written), which a render maps; with
/// `--quantised` too, their nodes quantised (where trees are 8-wide), for the same image.
#[test]
fn gen_compact_indexed_stores_a_compact_instance_bvh_and_indexed_leaves_and_quantised_nodes() {
    for (name, args) in [
        (
            "island",
            vec!["--scale", "1e-4", "--size", "16x12", "--multisample", "0", "--compact", "--indexed"],
        ),
        (
            "dragons",
            vec!["--detail", "0.05", "--size", "16x12", "--multisample", "0", "--compact", "--indexed"],
        ),
    ] {
        let g = CORAY.gen(name, &args);
        let out = g.dir().join("x.hdfb");
        let log = CORAY.ok(&on("render", &g.scene, &g.view, &["-o", s(&out), "--memory"]));
        assert!(log.contains("the stored instance BVH mapped"), "{name}: {log}");
        assert!(log.contains("instance BVH (compact"), "{name}: {log}");
        assert!(
            log.contains("mesh BVH indexed leaves") && !log.contains("mesh BVH triangle blocks"),
            "{name}: {log}"
        );
        // With --quantised too (8-wide trees): the same image, from quantised nodes.
        let q = CORAY.gen(name, &[args.as_slice(), &["--quantised"]].concat());
        let qout = q.dir().join("x.hdfb");
        let log = CORAY.ok(&on("render", &q.scene, &q.view, &["-o", s(&qout), "--memory"]));
        let eight = coray_accel::bvh::Width::best() == coray_accel::bvh::Width::W8;
        assert_eq!(log.contains("mesh BVH 8-wide quantised nodes"), eight, "{name}: {log}");
        assert_eq!(log.contains("mesh BVH 8-wide nodes"), !eight, "{name}: {log}");
        assert!(
            std::fs::read(&out).unwrap() == std::fs::read(&qout).unwrap(),
            "{name}: quantised image differs"
        );
    }
}
