//! Every SIMD kernel level against the scalar Moller-Trumbore, bit for bit, on random and
//! degenerate rays and triangles, for both programs, through the protocol and the backend; the
//! fast kernel's levels against its scalar level bit for bit, and against the exact kernel and
//! a double-precision Moller-Trumbore within stated tolerances.

use coray_coproc::cpu::{run_task_held, run_task_parallel, CpuCoprocessor};
use coray_coproc::kernel::{run_task, Level};
use coray_coproc::protocol::{Bundles, Program, TaskBuilder, WireHit, WireRay};
use coray_coproc::Coprocessor;
use coray_testkit::Rng;

fn special(rng: &mut Rng) -> f32 {
    [0.0, -0.0, 1.0, f32::NAN, f32::INFINITY, -f32::INFINITY, 1e-30, -1e30, 0.5][(rng.f() * 9.0) as usize % 9]
}

fn random_task(rng: &mut Rng, program: Program, batches: usize) -> TaskBuilder {
    let mut t = TaskBuilder::new(program, Bundles { rays: 8, tris: 1 });
    for b in 0..batches {
        let nr = [1, 7, 8, 9, 16, 17, 40, 3][b % 8];
        let nt = [1, 2, 5, 13, 0, 30, 64, 3][b % 8];
        let rays = (0..nr)
            .map(|i| {
                let mut r = WireRay {
                    origin: [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)],
                    dir: [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)],
                    tmin: if i % 5 == 0 { rng.range(0.0, 1.0) } else { 0.0 },
                    tmax: if i % 3 == 0 { rng.range(0.5, 4.0) } else { f32::INFINITY },
                };
                if i % 11 == 0 {
                    r.dir[(i / 11) % 3] = special(rng);
                }
                if i % 13 == 0 {
                    r.origin[i % 3] = special(rng);
                }
                r
            })
            .collect();
        let tris = (0..nt)
            .map(|j| {
                let mut t = [0f32; 9];
                for v in &mut t {
                    *v = rng.range(-1.5, 1.5);
                }
                match j % 9 {
                    // Degenerate: two equal corners, or a corner at infinity/NaN.
                    1 => t.copy_within(0..3, 3),
                    2 => t[4] = special(rng),
                    // A duplicate of the previous triangle (ties in t).
                    3 if j > 0 => {}
                    _ => {}
                }
                t
            })
            .collect::<Vec<_>>();
        // Duplicate some triangles to force equal t.
        let mut tris = tris;
        if tris.len() > 2 {
            let d = tris[0];
            tris.push(d);
        }
        t.push(rays, tris);
    }
    t
}

fn same(a: &[WireHit], b: &[WireHit]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.index == y.index
                && (x.index == u32::MAX
                    || (x.t.to_bits(), x.u.to_bits(), x.v.to_bits())
                        == (y.t.to_bits(), y.u.to_bits(), y.v.to_bits()))
        })
}

#[test]
fn simd_levels_match_scalar_bit_for_bit() {
    let levels = Level::all_available();
    eprintln!("kernel levels on this machine: {levels:?}");
    let mut rng = Rng::lcg(42);
    let mut hits = 0;
    for round in 0..40 {
        for program in [Program::ClosestHit, Program::AnyHit] {
            let task = random_task(&mut rng, program, 8 + round % 5);
            let w = task.encode();
            let view = coray_coproc::protocol::TaskView::parse(&w).unwrap();
            let (exact, _) = run_task(&view, Level::Scalar);
            let (fast, _) = run_task(&view, Level::FastScalar);
            hits += exact.iter().filter(|h| h.is_hit()).count();
            for &l in &levels {
                // Each kernel's levels against its own scalar level.
                let reference = if l.is_exact() { &exact } else { &fast };
                let (got, _) = run_task(&view, l);
                if program == Program::ClosestHit {
                    assert!(same(reference, &got), "{l:?} differs from scalar in round {round}");
                } else {
                    // Any hit: the same rays hit (which triangle is the first found may differ).
                    let a: Vec<bool> = reference.iter().map(|h| h.is_hit()).collect();
                    let b: Vec<bool> = got.iter().map(|h| h.is_hit()).collect();
                    assert_eq!(a, b, "{l:?} any-hit differs in round {round}");
                }
                let (par, _) = run_task_parallel(&w, l).unwrap();
                assert!(same(&got, &par), "{l:?} parallel run differs");
                // The same task with its triangles held: the same answers.
                let (held, hw) = task.encode_held(1);
                let (h, _) = run_task_held(&hw, l, Some(&held)).unwrap();
                assert!(same(&got, &h), "{l:?} held run differs");
            }
        }
    }
    assert!(hits > 500, "only {hits} hits: the test would mean little");
}

/// Moller-Trumbore in double precision, without the edge tolerance: `(t, u, v, |det| / (|d|
/// |e1| |e2|))`, the last a measure of how well conditioned the test is.
fn mt64(o: [f32; 3], d: [f32; 3], t: &[f32]) -> Option<(f64, f64, f64, f64)> {
    let v = |i: usize| [t[i] as f64, t[i + 1] as f64, t[i + 2] as f64];
    let (a, b, c) = (v(0), v(3), v(6));
    let sub = |x: [f64; 3], y: [f64; 3]| [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let cross = |x: [f64; 3], y: [f64; 3]| {
        [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]
    };
    let dot = |x: [f64; 3], y: [f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
    let norm = |x: [f64; 3]| dot(x, x).sqrt();
    let (o, d) = (o.map(|x| x as f64), d.map(|x| x as f64));
    let (e1, e2) = (sub(b, a), sub(c, a));
    let p = cross(d, e2);
    let det = dot(e1, p);
    let s = sub(o, a);
    let q = cross(s, e1);
    let (u, w, tt) = (dot(s, p) / det, dot(d, q) / det, dot(e2, q) / det);
    let cond = det.abs() / (norm(d) * norm(e1) * norm(e2));
    (u.is_finite() && w.is_finite() && tt.is_finite()).then_some((tt, u, w, cond))
}

/// The fast kernel against the exact one and against double precision, on random tasks: the
/// same triangle wins except where double precision puts the ray within 1e-4 (barycentric) of
/// an edge or of its interval's end, or two candidates within 1e-4 (relative) in `t`; and where
/// the test is well conditioned (`|det| >= 1e-3 |d| |e1| |e2|`) `t`, `u`, `v` are within 1e-5
/// (relative in `t`) of double precision, as close as the exact kernel's are.
#[test]
fn fast_kernel_agrees_with_the_exact_one_within_rounding() {
    let mut rng = Rng::lcg(2024);
    let (mut rays, mut hits, mut differ, mut checked) = (0, 0, 0, 0);
    for round in 0..40 {
        let w = random_task(&mut rng, Program::ClosestHit, 8 + round % 5).encode();
        let view = coray_coproc::protocol::TaskView::parse(&w).unwrap();
        let (exact, _) = run_task(&view, Level::Scalar);
        let (fast, _) = run_task(&view, Level::FastScalar);
        for b in 0..view.batch_count {
            let h = view.batch(b);
            let tris = view.tris(&h);
            for i in 0..h.ray_count as usize {
                let r = view.ray(&h, i);
                let (e, f) = (exact[h.result_offset as usize + i], fast[h.result_offset as usize + i]);
                rays += 1;
                hits += f.is_hit() as usize;
                let tri = |j: u32| &tris[9 * j as usize..9 * j as usize + 9];
                let near_bound = |j: u32| {
                    mt64(r.origin, r.dir, tri(j)).is_none_or(|(t, u, v, _)| {
                        let m = 1e-4;
                        u.abs() < m
                            || v.abs() < m
                            || (1.0 - u - v).abs() < m
                            || (t - r.tmin as f64).abs() < m * (1.0 + t.abs())
                            || (t - r.tmax as f64).abs() < m * (1.0 + t.abs())
                    })
                };
                if e.index != f.index {
                    differ += 1;
                    let excused = match (e.is_hit(), f.is_hit()) {
                        (true, true) => {
                            let (te, tf) =
                                (mt64(r.origin, r.dir, tri(e.index)), mt64(r.origin, r.dir, tri(f.index)));
                            near_bound(e.index)
                                || near_bound(f.index)
                                || matches!((te, tf), (Some(a), Some(b)) if (a.0 - b.0).abs() < 1e-4 * (1.0 + a.0.abs()))
                        }
                        (true, false) => near_bound(e.index),
                        (false, true) => near_bound(f.index),
                        (false, false) => unreachable!(),
                    };
                    assert!(
                        excused,
                        "round {round} batch {b} ray {i}: exact {e:?} fast {f:?}, not near a boundary"
                    );
                    continue;
                }
                if !f.is_hit() {
                    continue;
                }
                assert!(f.t >= r.tmin && f.t <= r.tmax, "t {} outside [{}, {}]", f.t, r.tmin, r.tmax);
                if let Some((t, u, v, cond)) = mt64(r.origin, r.dir, tri(f.index)) {
                    if cond >= 1e-3 {
                        checked += 1;
                        let tol = |x: f32, want: f64, scale: f64| (x as f64 - want).abs() <= 1e-5 * scale;
                        assert!(
                            tol(f.t, t, 1.0 + t.abs()) && tol(f.u, u, 1.0) && tol(f.v, v, 1.0),
                            "fast {f:?} against double ({t}, {u}, {v}); exact {e:?}"
                        );
                    }
                }
            }
        }
    }
    eprintln!("{rays} rays, {hits} fast hits, {differ} differ from the exact kernel (all near a boundary), {checked} checked against double");
    assert!(hits > 500 && checked > 300, "{hits} hits, {checked} checked: the test would mean little");
    assert!(differ * 100 < rays, "{differ} of {rays} rays differ");
}

#[test]
fn closest_hit_agrees_with_intersect_triangle() {
    // The kernel's closest hit equals the lowest-index minimum of geom's Moller-Trumbore.
    let mut rng = Rng::lcg(7);
    let w = random_task(&mut rng, Program::ClosestHit, 16).encode();
    let view = coray_coproc::protocol::TaskView::parse(&w).unwrap();
    let (res, _) = run_task(&view, Level::best());
    for b in 0..view.batch_count {
        let h = view.batch(b);
        let tris = view.tris(&h);
        for i in 0..h.ray_count as usize {
            let r = view.ray(&h, i);
            let ray = coray_geom::Ray::with_interval(r.origin.into(), r.dir.into(), r.tmin, r.tmax);
            let mut best: Option<(f32, usize)> = None;
            for (j, t) in tris.chunks_exact(9).enumerate() {
                let v = |k: usize| coray_geom::Vec3::new(t[3 * k], t[3 * k + 1], t[3 * k + 2]);
                if let Some(hit) = coray_geom::intersect_triangle(&ray, v(0), v(1), v(2)) {
                    if best.is_none_or(|(bt, _)| hit.t < bt) {
                        best = Some((hit.t, j));
                    }
                }
            }
            let got = res[h.result_offset as usize + i];
            assert_eq!(best.map(|b| b.1 as u32).unwrap_or(u32::MAX), got.index);
        }
    }
}

#[test]
fn backend_runs_tasks_in_flight_and_reports_bad_ones() {
    let mut co = CpuCoprocessor::new(None);
    assert!(co.slots() >= 2);
    let mut rng = Rng::lcg(3);
    let a = random_task(&mut rng, Program::ClosestHit, 5).encode();
    let b = random_task(&mut rng, Program::AnyHit, 5).encode();
    co.start(1, a.clone()).unwrap();
    co.start(2, b).unwrap();
    assert!(co.start(3, a.clone()).is_err(), "a third task must wait for a slot");
    let first = co.wait().unwrap();
    assert_eq!(first.id, 1);
    assert_eq!(first.buffer, a);
    assert!(first.tests > 0 && first.bytes_in == 4 * a.len() as u64);
    assert_eq!(co.wait().unwrap().id, 2);
    let mut bad = a.clone();
    bad[2] = 9999;
    co.start(4, bad).unwrap();
    let e = co.wait().unwrap_err().to_string();
    assert!(e.contains("task 4") && e.contains("batch control words"), "{e}");
    assert!(co.wait().is_err());
    // Version 2: refused until the triangles are held, then answered as the version 1 task.
    let t = random_task(&mut rng, Program::ClosestHit, 6);
    let (held, hw) = t.encode_held(0);
    co.start(5, hw.clone()).unwrap();
    let e = co.wait().unwrap_err().to_string();
    assert!(e.contains("task 5") && e.contains("holds no triangles"), "{e}");
    assert!(co.held().is_none() && co.hold(held.clone()));
    assert!(co.held().is_some());
    co.start(6, t.encode()).unwrap();
    co.start(7, hw).unwrap();
    let (a, b) = (co.wait().unwrap(), co.wait().unwrap());
    assert!(same(&a.results, &b.results) && a.results.iter().any(|h| h.is_hit()));
    assert!(b.bytes_in < a.bytes_in);
    // Not while tasks are in flight.
    co.start(8, a.buffer).unwrap();
    assert!(!co.hold(held));
    co.wait().unwrap();
}

#[test]
fn decoder_refuses_or_runs_mutated_tasks() {
    // A deterministic fuzz pass over the decoder: mutated tasks are refused with an error or
    // decoded and run (by the exact and the fast kernel), never a panic.
    let mut rng = Rng::lcg(99);
    let good = random_task(&mut rng, Program::ClosestHit, 6).encode();
    let mut edits = Rng::xorshift(0x1234_5678);
    let mut next = || edits.next_u64();
    let mut accepted = 0;
    for _ in 0..20000 {
        let mut w = good.clone();
        for _ in 0..1 + next() % 3 {
            let i = (next() as usize) % w.len();
            match next() % 4 {
                0 => w[i] ^= 1 << (next() % 32),
                1 => w[i] = next() as u32,
                2 => w.truncate(i.max(1)),
                _ => w[i] = [0, 1, u32::MAX, 0x7fff_ffff][(next() % 4) as usize],
            }
        }
        if let Ok(view) = coray_coproc::protocol::TaskView::parse(&w) {
            accepted += 1;
            let _ = run_task(&view, Level::best());
            let _ = run_task(&view, Level::best_fast().unwrap_or(Level::FastScalar));
        }
    }
    assert!(accepted > 100, "only {accepted} mutations decoded: the run part was barely exercised");
}
