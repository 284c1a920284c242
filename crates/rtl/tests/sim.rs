//! The simulated core against the CPU co-processor's scalar reference (or its narrow-format
//! model, for the reduced-precision core): bit-identical results
//! on random tasks (closest hit), the same hit or miss (any hit), refusals naming the rule, and
//! cycle counts that add up. Runs only in builds with the `sim` feature (Verilator).
#![cfg(feature = "sim")]

use coray_coproc::cpu::run_task_parallel;
use coray_coproc::kernel::Level;
use coray_coproc::protocol::{Program, TaskBuilder, WireHit, WireRay};
use coray_rtl::{Model, RunError};
use coray_testkit::Rng;

/// The CPU co-processor's kernel that the core must match bit for bit: the scalar reference, or
/// its narrow-format model for a core built with `CORAY_RTL_NARROW=1`.
fn reference(model: &Model) -> Level {
    if model.caps().frac < 23 {
        Level::Narrow
    } else {
        Level::Scalar
    }
}

/// A batch: triangles around the origin (some degenerate, some coincident), rays aimed at them
/// from outside (some random, some with NaN or a short interval).
fn batch(rng: &mut Rng, rays: usize, tris: usize) -> (Vec<WireRay>, Vec<[f32; 9]>) {
    let mut ts: Vec<[f32; 9]> = (0..tris)
        .map(|_| {
            let c = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let mut t = [0f32; 9];
            for k in 0..9 {
                t[k] = c[k % 3] + rng.range(-0.6, 0.6);
            }
            t
        })
        .collect();
    for j in 0..tris {
        match rng.next_u32() % 12 {
            0 => {
                let (a, b) = (ts[j][0..3].to_vec(), ts[j][3..6].to_vec());
                ts[j][6..9].copy_from_slice(&a);
                ts[j][3..6].copy_from_slice(&b);
            }
            1 if j > 0 => ts[j] = ts[j - 1],
            2 => ts[j] = [0.0; 9],
            _ => {}
        }
    }
    let rs = (0..rays)
        .map(|_| {
            let o = [rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), 3.0 + rng.range(0.0, 1.0)];
            // A point of a random triangle (barycentrics a little beyond its edges), or anywhere.
            let mut target = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            if tris > 0 && rng.next_u32() % 4 != 0 {
                let t = ts[(rng.next_u32() % tris as u32) as usize];
                let bu = rng.range(-0.05, 1.0);
                let bv = rng.range(-0.05, 1.05 - bu);
                for k in 0..3 {
                    target[k] = (1.0 - bu - bv) * t[k] + bu * t[3 + k] + bv * t[6 + k];
                }
            }
            let mut r = WireRay {
                origin: o,
                dir: [target[0] - o[0], target[1] - o[1], target[2] - o[2]],
                tmin: 0.0,
                tmax: f32::INFINITY,
            };
            match rng.next_u32() % 16 {
                0 => r.dir = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)],
                1 => r.dir[0] = f32::NAN,
                2 => r.tmax = rng.range(0.5, 1.0),
                3 => r.tmin = rng.range(0.5, 1.0),
                _ => {}
            }
            r
        })
        .collect();
    (rs, ts)
}

fn task(rng: &mut Rng, program: Program, shapes: &[(usize, usize)], model: &Model) -> Vec<u32> {
    let mut b = TaskBuilder::new(program, model.caps().bundles);
    for &(r, t) in shapes {
        let (rs, ts) = batch(rng, r, t);
        b.push(rs, ts);
    }
    b.encode()
}

fn same(a: &WireHit, b: &WireHit) -> bool {
    a.index == b.index
        && a.t.to_bits() == b.t.to_bits()
        && a.u.to_bits() == b.u.to_bits()
        && a.v.to_bits() == b.v.to_bits()
}

#[test]
fn closest_hits_equal_the_cpu_reference_bit_for_bit() {
    let mut model = Model::new();
    let n = model.caps().pipelines as usize;
    let mut rng = Rng::xorshift(0x1234_5678_9abc_def1);
    // Shapes that exercise the core's corners: one ray (a ray meets itself every cycle), fewer
    // triangles than pipelines, a partial last group, triangles that are all padding but one,
    // empty batches, a full ray buffer.
    let cap = model.caps().ray_capacity as usize;
    let mut shapes =
        vec![(1, 1), (1, 9), (3, n - 1), (5, n + 1), (0, 7), (6, 0), (2, 17), (cap, 3), (40, 64)];
    for _ in 0..12 {
        shapes.push((1 + (rng.next_u32() % 60) as usize, 1 + (rng.next_u32() % 40) as usize));
    }
    let mut hits = 0;
    // Many tiny batches in one task: a bank is reused while the writer still works on it.
    let tiny: Vec<(usize, usize)> =
        (0..40).map(|_| (1 + (rng.next_u32() % 3) as usize, 1 + (rng.next_u32() % 3) as usize)).collect();
    let mut chunks: Vec<&[(usize, usize)]> = shapes.chunks(4).collect();
    chunks.push(&tiny);
    let total: usize = shapes.iter().chain(&tiny).map(|s| s.0).sum();
    for chunk in chunks {
        let words = task(&mut rng, Program::ClosestHit, chunk, &model);
        let want = run_task_parallel(&words, reference(&model)).unwrap().0;
        let got = model.run(&words).unwrap_or_else(|e| panic!("{chunk:?}: {e}"));
        assert_eq!(got.results.len(), want.len());
        for (i, (g, w)) in got.results.iter().zip(&want).enumerate() {
            assert!(same(g, w), "shapes {chunk:?}, ray {i}: rtl {g:?}, cpu {w:?}");
            hits += w.is_hit() as usize;
        }
    }
    assert!(hits * 4 > total, "too few hits ({hits} of {total} rays) to mean anything");
}

/// Rays that hit every triangle of their batch, nearest first: each later group's hit is worse
/// than the best so far, so a merge that missed an earlier write (the core forwards the last
/// four) would keep a farther hit. One to four rays, so that a ray's answers follow each other
/// one to four cycles apart.
#[test]
fn stacked_hits_keep_the_nearest() {
    let mut model = Model::new();
    let mut b = TaskBuilder::new(Program::ClosestHit, model.caps().bundles);
    for rays in 1..=4usize {
        let rs: Vec<WireRay> = (0..rays)
            .map(|k| WireRay {
                origin: [0.1 + 0.05 * k as f32, 0.2, 5.0],
                dir: [0.0, 0.0, -1.0],
                tmin: 0.0,
                tmax: f32::INFINITY,
            })
            .collect();
        let ts: Vec<[f32; 9]> = (0..40)
            .map(|j| {
                let z = 1.0 - 0.05 * j as f32;
                [-1.0, -1.0, z, 2.0, -1.0, z, -1.0, 2.0, z]
            })
            .collect();
        b.push(rs, ts);
    }
    let words = b.encode();
    let want = run_task_parallel(&words, reference(&model)).unwrap().0;
    let got = model.run(&words).unwrap();
    for (i, (g, w)) in got.results.iter().zip(&want).enumerate() {
        assert!(w.is_hit() && w.index == 0, "ray {i}: the nearest triangle is the first: {w:?}");
        assert!(same(g, w), "ray {i}: rtl {g:?}, cpu {w:?}");
    }
}

/// Rays that start on the triangles' plane hit at t = 0, as +0 or -0 by the vertex order
/// (and the direction): equal as floats, so the first triangle's hit stays, whatever the signs
/// (the core compares integer keys and must count -0 as +0).
#[test]
fn zero_distances_of_either_sign_tie() {
    let mut model = Model::new();
    let mut b = TaskBuilder::new(Program::ClosestHit, model.caps().bundles);
    let tri = [-1.0, -1.0, 0.0, 2.0, -1.0, 0.0, -1.0, 2.0, 0.0];
    // The same triangle with its winding reversed.
    let rev = [tri[0], tri[1], tri[2], tri[6], tri[7], tri[8], tri[3], tri[4], tri[5]];
    let mut signs = [0usize; 2];
    for rays in 1..=4usize {
        for order in 0..4 {
            let rs: Vec<WireRay> = (0..rays)
                .map(|k| WireRay {
                    origin: [0.1 + 0.05 * k as f32, 0.2, 0.0],
                    dir: [0.01 * k as f32, 0.02, if (order + k) % 2 == 0 { -1.0 } else { 1.0 }],
                    tmin: 0.0,
                    tmax: f32::INFINITY,
                })
                .collect();
            let ts: Vec<[f32; 9]> = (0..6).map(|j| if (j + order) % 3 == 0 { rev } else { tri }).collect();
            b.push(rs, ts);
        }
    }
    let words = b.encode();
    let want = run_task_parallel(&words, reference(&model)).unwrap().0;
    let got = model.run(&words).unwrap();
    for (i, (g, w)) in got.results.iter().zip(&want).enumerate() {
        assert!(w.is_hit() && w.t == 0.0 && w.index == 0, "ray {i}: {w:?}");
        assert!(same(g, w), "ray {i}: rtl {g:?}, cpu {w:?}");
    }
    for w in &want {
        signs[w.t.is_sign_negative() as usize] += 1;
    }
    assert!(signs[0] > 0 && signs[1] > 0, "first hits at +0 and -0: {signs:?}");
}

#[test]
fn any_hit_finds_the_same_rays() {
    let mut model = Model::new();
    let mut rng = Rng::xorshift(0xfeed_beef_0bad_f00d);
    // Long triangle lists behind few rays: batches stop early with the next control word queued.
    let shapes = [(1, 30), (17, 40), (64, 5), (9, 0), (33, 100), (2, 300), (1, 200), (3, 250), (1, 9)];
    let words = task(&mut rng, Program::AnyHit, &shapes, &model);
    let want = run_task_parallel(&words, reference(&model)).unwrap().0;
    let got = model.run(&words).unwrap();
    let mut hits = 0;
    for (i, (g, w)) in got.results.iter().zip(&want).enumerate() {
        assert_eq!(g.is_hit(), w.is_hit(), "ray {i}: rtl {g:?}, cpu {w:?}");
        hits += w.is_hit() as usize;
    }
    assert!(hits > 20);
    // Once every ray of a batch hit, the core stops streaming its triangles: fewer tests than
    // closest hit needs.
    let mut b = TaskBuilder::new(Program::ClosestHit, model.caps().bundles);
    let mut rng = Rng::xorshift(0xfeed_beef_0bad_f00d);
    for &(r, t) in &shapes {
        let (rs, ts) = batch(&mut rng, r, t);
        b.push(rs, ts);
    }
    let closest = model.run(&b.encode()).unwrap();
    assert!(got.tests < closest.tests, "any hit {} tests, closest {}", got.tests, closest.tests);
}

#[test]
fn cycles_add_up() {
    let mut model = Model::new();
    let n = model.caps().pipelines as u64;
    let mut rng = Rng::xorshift(42);
    let shapes = [(10usize, 20usize), (100, 3), (1, 50)];
    let words = task(&mut rng, Program::ClosestHit, &shapes, &model);
    let run = model.run(&words).unwrap();
    let c = &run.cycles;
    assert_eq!(c.batches.len(), shapes.len());
    let sum: u64 = c.batches.iter().map(|b| b.total()).sum();
    assert!(sum <= c.phases.total() && c.phases.total() <= c.total, "{c:?}");
    // Every cycle but the few between start and the first read is accounted for; draining and
    // writing overlap the next batch and count only where the core waits for them (the end).
    assert!(c.phases.total() + 4 >= c.total, "{c:?}");
    assert!(c.phases.write >= shapes.last().unwrap().0 as u64, "{c:?}");
    for (b, &(r, t)) in c.batches.iter().zip(&shapes) {
        let (r, t) = (r as u64, t as u64);
        // Each group of N triangles meets every ray, one ray per cycle: a floor on the
        // triangle phase; the rays load and the results leave one per cycle.
        assert!(b.tris >= r * t.div_ceil(n), "{b:?} for {r} rays x {t} triangles");
        assert!(b.rays >= r, "{b:?}");
    }
    assert_eq!(run.tests, shapes.iter().map(|&(r, t)| (r * t) as u64).sum::<u64>());
}

#[test]
fn refusals_name_the_rule() {
    let mut model = Model::new();
    let mut rng = Rng::xorshift(7);
    let good = task(&mut rng, Program::ClosestHit, &[(3, 4), (2, 9)], &model);
    assert!(model.run(&good).is_ok());
    let refused = |m: &mut Model, words: &[u32]| match m.run(words) {
        Err(RunError::Refused { status, batch, .. }) => (status, batch),
        other => panic!("expected a refusal, got {other:?}"),
    };
    let with = |f: &dyn Fn(&mut Vec<u32>)| {
        let mut w = good.clone();
        f(&mut w);
        w
    };
    assert_eq!(refused(&mut model, &with(&|w| w[0] ^= 1)), (1, None));
    assert_eq!(refused(&mut model, &with(&|w| w[1] = 2)), (2, None));
    assert_eq!(refused(&mut model, &with(&|w| w[1] = 1 | (5 << 16))), (3, None));
    assert_eq!(refused(&mut model, &with(&|w| w[5] += 8)), (4, None));
    assert_eq!(refused(&mut model, &[1, 2, 3]), (4, None));
    assert_eq!(refused(&mut model, &with(&|w| w[6] = 8 | (8 << 16))), (5, None));
    assert_eq!(refused(&mut model, &with(&|w| w[2] = 1 << 20)), (6, None));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 8 + 2] += 1)), (7, Some(1)));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 5] = 0)), (8, Some(0)));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 8] = 8)), (9, Some(1)));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 8 + 3] = 1 << 28)), (10, Some(1)));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 8 + 6] = 0)), (11, Some(1)));
    assert_eq!(refused(&mut model, &with(&|w| w[3] += 1)), (12, None));
    assert_eq!(refused(&mut model, &with(&|w| w[4] -= 1)), (13, None));
    assert_eq!(refused(&mut model, &with(&|w| w[8 + 3] += 4)), (15, Some(0)));
    // A batch larger than the ray buffer is refused, not truncated.
    let cap = model.caps().ray_capacity as usize;
    let big = task(&mut rng, Program::ClosestHit, &[(cap + 1, 2)], &model);
    assert_eq!(refused(&mut model, &big), (14, Some(0)));
    // The core is usable after every refusal.
    let again = model.run(&good).unwrap();
    assert_eq!(again.results.len(), 5);
}
