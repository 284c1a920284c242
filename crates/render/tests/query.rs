//! `coray trace`'s query loop: packets of every size the scene takes give, row by row, the
//! answers of ray-by-ray tracing, for closest hits and occlusion, with rows the tracer must
//! reject (non-finite origin or direction, NaN bounds) and a short final packet.

use coray_accel::Accel;
use coray_render::query::{trace_closest_with, trace_occluded_with};

#[test]
fn packets_of_every_size_answer_as_single_rays() {
    let dir = tempfile::tempdir().unwrap();
    let (mut scene, cam) = coray_testkit::generated::load("dragons", dir.path(), 0.05, (40, 30, 1));
    scene.set_accel(Accel::BVHS);
    let mut rows = coray_render::bench::camera_rays(&cam);
    let n = rows.len() / 8;
    assert!(n > 1000);
    // Damaged rows: a NaN direction, an infinite origin, NaN bounds; and a ray cut short.
    rows[8 * 5 + 4] = f32::NAN;
    rows[8 * 20] = f32::INFINITY;
    rows[8 * 33 + 3] = f32::NAN;
    rows[8 * 47 + 7] = f32::NAN;
    rows[8 * 60 + 7] = 1e-3;
    let rows = &rows[..8 * (n - 3)];
    let single = trace_closest_with(&scene, rows, 1);
    let hits = single.tuv.iter().filter(|v| v[0].is_finite()).count();
    assert!(hits > 100 && hits < n - 100, "{hits} of {n}");
    for r in [5, 20, 33, 47] {
        assert!(single.tuv[r][0].is_infinite() && single.ids[r] == [u32::MAX; 2]);
    }
    let (occ1, _) = trace_occluded_with(&scene, rows, 1);
    for size in [2, 7, 8, 9, 16] {
        let p = trace_closest_with(&scene, rows, size);
        let bits = |v: &[[f32; 3]]| v.iter().map(|x| x.map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(bits(&p.tuv), bits(&single.tuv), "closest, packets of {size}");
        assert_eq!(p.ids, single.ids, "ids, packets of {size}");
        let (occ, _) = trace_occluded_with(&scene, rows, size);
        assert_eq!(occ, occ1, "occlusion, packets of {size}");
    }
}

/// Shadow rays towards the scene's four lights, interleaved as `coray rays --shadow` writes them
/// (directions in several octants, which the occlusion query groups into packets by octant):
/// every answer lands on its own row, the ray-by-ray answer, across chunk boundaries.
#[test]
fn occlusion_of_interleaved_shadow_rays_answers_row_by_row() {
    let dir = tempfile::tempdir().unwrap();
    let (mut scene, cam) = coray_testkit::generated::load("dragons", dir.path(), 0.05, (64, 48, 1));
    scene.set_accel(Accel::BVHS);
    let cam_rows = coray_render::bench::camera_rays(&cam);
    let hits = trace_closest_with(&scene, &cam_rows, 16);
    let rows = coray_render::bench::shadow_rays(&scene, &cam_rows, &hits.tuv);
    let n = rows.len() / 8;
    assert!(n > 2 * 4096, "{n} shadow rays");
    let octants: std::collections::HashSet<u8> = rows
        .chunks_exact(8)
        .map(|r| (r[4] < 0.0) as u8 | ((r[5] < 0.0) as u8) << 1 | ((r[6] < 0.0) as u8) << 2)
        .collect();
    assert!(octants.len() >= 3, "{octants:?}");
    // The reference: each row alone through the scene's one-ray query (no chunks, no grouping).
    let mut ctx = coray_accel::TraceCtx::new(&scene);
    let single: Vec<u8> = rows
        .chunks_exact(8)
        .map(|r| scene.occluded(&coray_render::query::ray_from_row(r), &mut ctx) as u8)
        .collect();
    let blocked = single.iter().filter(|&&o| o != 0).count();
    assert!(blocked > n / 20 && blocked < n - n / 20, "{blocked} of {n} blocked");
    for size in [1, 8, 16] {
        let (occ, _) = trace_occluded_with(&scene, &rows, size);
        assert_eq!(occ, single, "packets of {size}");
    }
}
