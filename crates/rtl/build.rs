//! With the `sim` feature: compiles the RTL in `rtl/` with Verilator into a C++ model, builds
//! the simulation harness (`rtl/sim/harness.cpp`: the memory model and a C interface) and
//! links both. Without it: nothing (the default build needs no Verilator).
//!
//! `CORAY_RTL_PIPELINES` (default 2) and `CORAY_RTL_RAYS` (default 512) set the core's
//! parameters N and RAY_CAP; `CORAY_RTL_FTZ=1` builds the flush-to-zero variant;
//! `CORAY_RTL_NARROW=1` the reduced-precision variant (`CORAY_NARROW`, 17 fraction bits);
//! `CORAY_RTL_INREG=1` the floating-point units with registered operands (`CORAY_FP_INREG`);
//! `VERILATOR` names the verilator binary.

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    let rtl = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rtl");
    println!("cargo:rerun-if-changed={}", rtl.display());
    println!("cargo:rerun-if-env-changed=CORAY_RTL_PIPELINES");
    println!("cargo:rerun-if-env-changed=CORAY_RTL_RAYS");
    println!("cargo:rerun-if-env-changed=VERILATOR");
    println!("cargo:rerun-if-env-changed=CORAY_RTL_FTZ");
    println!("cargo:rerun-if-env-changed=CORAY_RTL_INREG");
    println!("cargo:rerun-if-env-changed=CORAY_RTL_NARROW");
    if std::env::var_os("CARGO_FEATURE_SIM").is_none() {
        return;
    }
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    let vobj = out.join("vobj");
    let verilator = std::env::var("VERILATOR").unwrap_or_else(|_| "verilator".into());
    let pipelines = std::env::var("CORAY_RTL_PIPELINES").unwrap_or_else(|_| "2".into());
    let rays = std::env::var("CORAY_RTL_RAYS").unwrap_or_else(|_| "512".into());
    let jobs = std::env::var("NUM_JOBS").unwrap_or_else(|_| "2".into());
    let mut cmd = Command::new(&verilator);
    cmd.args(["--cc", "--exe", "-O3", "-Wno-fatal", "--top-module", "coray_core", "-Mdir"])
        .arg(&vobj)
        .arg(format!("-I{}", rtl.display()))
        .arg(format!("-GN={pipelines}"))
        .arg(format!("-GRAY_CAP={rays}"))
        .args(["-CFLAGS", "-O2 -fPIC"]);
    if std::env::var("CORAY_RTL_FTZ").is_ok_and(|v| v == "1") {
        cmd.arg("+define+CORAY_FTZ");
    }
    if std::env::var("CORAY_RTL_NARROW").is_ok_and(|v| v == "1") {
        cmd.arg("+define+CORAY_NARROW");
    }
    if std::env::var("CORAY_RTL_INREG").is_ok_and(|v| v == "1") {
        cmd.arg("+define+CORAY_FP_INREG");
    }
    for f in ["coray_fp.v", "coray_mt.v", "coray_core.v", "sim/harness.cpp"] {
        cmd.arg(rtl.join(f));
    }
    run(&mut cmd, &format!(
        "the rtl-sim feature needs Verilator 5 on PATH (Debian: apt-get install verilator), or VERILATOR=path; running `{verilator}`"
    ));
    // The model, the harness and Verilator's runtime, by the makefile Verilator wrote.
    let objs = ["harness.o", "verilated.o", "verilated_threads.o"];
    let mut make = Command::new("make");
    make.arg("-C").arg(&vobj).args(["-f", "Vcoray_core.mk", "-j", &jobs, "Vcoray_core__ALL.a"]).args(objs);
    run(&mut make, "building the Verilated model (make, a C++ compiler)");
    let mut ar = Command::new("ar");
    ar.arg("rcs").arg(out.join("libcoray_rtl_harness.a"));
    for o in objs {
        ar.arg(vobj.join(o));
    }
    run(&mut ar, "archiving the harness (ar)");
    std::fs::copy(vobj.join("Vcoray_core__ALL.a"), out.join("libcoray_rtl_model.a")).unwrap();
    println!("cargo:rustc-link-search=native={}", out.display());
    println!("cargo:rustc-link-lib=static=coray_rtl_harness");
    println!("cargo:rustc-link-lib=static=coray_rtl_model");
    println!("cargo:rustc-link-lib=dylib=stdc++");
    println!("cargo:rustc-link-lib=dylib=pthread");
}

fn run(cmd: &mut Command, what: &str) {
    match cmd.output() {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "{what}: failed ({})\n{}\n{}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("{what}: {e}"),
    }
}
