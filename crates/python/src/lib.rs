//! The native module of the `coray` Python package (`coray._coray`): scenes loaded from files or
//! built from arrays, ray queries on numpy arrays, renders and the thesis's tables. The Rust
//! crates do all the work; every query and render runs with the GIL released, on a rayon pool
//! of the threads asked for. The Python layer (python/coray/__init__.py) checks and reshapes the
//! arguments; what arrives here is C-contiguous `float32` rows.

use coray_accel::{Accel, ArrayMesh, Scene as CoreScene};
use coray_formats::scene::LightDef;
use coray_geom::{Affine, Transform, Vec3};
use coray_render::camera::Camera;
use coray_render::direct::{render_region, RenderOptions};
use coray_render::query;
use numpy::{
    IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// A file error as `OSError`, anything about the contents as `ValueError`, both with the
/// message the command line prints (file, place, what was expected).
fn py_err(e: coray_formats::Error) -> PyErr {
    match e {
        coray_formats::Error::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// One rayon pool per thread count asked for, made once: `threads=None` is the global pool
/// (every core, or `RAYON_NUM_THREADS`).
fn in_pool<R: Send>(threads: Option<usize>, f: impl FnOnce() -> R + Send) -> PyResult<R> {
    let Some(n) = threads else { return Ok(f()) };
    if n == 0 {
        return Err(PyValueError::new_err("threads: expected at least 1"));
    }
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let pool = {
        let mut pools = POOLS.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
        match pools.get(&n) {
            Some(p) => p.clone(),
            None => {
                let p = rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(format!("threads={n}: {e}")))?;
                pools.entry(n).or_insert(Arc::new(p)).clone()
            }
        }
    };
    Ok(pool.install(f))
}

/// The rows of a C-contiguous (N, K) array.
fn rows<'a>(a: &'a PyReadonlyArray2<'_, f32>, name: &str, k: usize) -> PyResult<&'a [f32]> {
    if a.shape()[1] != k {
        return Err(PyValueError::new_err(format!("{name}: expected shape (N, {k}), got {:?}", a.shape())));
    }
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name}: expected a C-contiguous array")))
}

/// A loaded or built scene, shared by the queries running on it (a query holds it alive).
#[pyclass(frozen, module = "coray._coray")]
struct NativeScene {
    scene: Arc<CoreScene>,
    /// Per mesh, where each source triangle lies for its face normal (`Mesh::places`), made
    /// on first use.
    places: OnceLock<Vec<Vec<u32>>>,
}

impl NativeScene {
    fn wrap(scene: CoreScene) -> NativeScene {
        NativeScene { scene: Arc::new(scene), places: OnceLock::new() }
    }

    fn places(&self) -> &[Vec<u32>] {
        self.places.get_or_init(|| self.scene.meshes.par_iter().map(|m| m.places()).collect())
    }
}

fn accel_of(name: &str) -> PyResult<Accel> {
    Accel::parse(name).map_err(|e| PyValueError::new_err(format!("accel: {e}")))
}

/// Packs (N, 3) origins and directions with `tmin`, `tmax` (one value or N) into the query
/// rows: origin, tmin, direction, tmax.
fn pack(o: &[f32], d: &[f32], tmin: &[f32], tmax: &[f32]) -> PyResult<Vec<f32>> {
    let n = o.len() / 3;
    for (name, a) in [("tmin", tmin), ("tmax", tmax)] {
        if a.len() != 1 && a.len() != n {
            return Err(PyValueError::new_err(format!("{name}: expected one value or {n}, got {}", a.len())));
        }
    }
    let pick = |a: &[f32], i: usize| if a.len() == 1 { a[0] } else { a[i] };
    let mut out = vec![0f32; 8 * n];
    out.par_chunks_mut(8 * 4096).enumerate().for_each(|(c, chunk)| {
        for (j, r) in chunk.chunks_exact_mut(8).enumerate() {
            let i = c * 4096 + j;
            r[0..3].copy_from_slice(&o[3 * i..3 * i + 3]);
            r[3] = pick(tmin, i);
            r[4..7].copy_from_slice(&d[3 * i..3 * i + 3]);
            r[7] = pick(tmax, i);
        }
    });
    Ok(out)
}

/// The rays of a query call: (N, 8) rows as given, or packed from origins and directions.
fn query_rows<'a>(
    origins: &'a PyReadonlyArray2<'_, f32>,
    directions: Option<&PyReadonlyArray2<'_, f32>>,
    tmin: &PyReadonlyArray1<'_, f32>,
    tmax: &PyReadonlyArray1<'_, f32>,
) -> PyResult<std::borrow::Cow<'a, [f32]>> {
    match directions {
        None => Ok(std::borrow::Cow::Borrowed(rows(origins, "rays", 8)?)),
        Some(d) => {
            let (o, d) = (rows(origins, "origins", 3)?, rows(d, "directions", 3)?);
            if o.len() != d.len() {
                return Err(PyValueError::new_err(format!(
                    "origins and directions: {} and {} rays",
                    o.len() / 3,
                    d.len() / 3
                )));
            }
            fn contiguous<'b>(a: &'b PyReadonlyArray1<'_, f32>, name: &str) -> PyResult<&'b [f32]> {
                a.as_slice()
                    .map_err(|_| PyValueError::new_err(format!("{name}: expected a contiguous array")))
            }
            let (lo, hi) = (contiguous(tmin, "tmin")?, contiguous(tmax, "tmax")?);
            Ok(std::borrow::Cow::Owned(pack(o, d, lo, hi)?))
        }
    }
}

#[pymethods]
impl NativeScene {
    /// Loads a scene file (a `.scene`, or a glTF/pbrt file imported into `NAME.coray/` beside
    /// it and reused while unchanged) with the structures `accel` names.
    #[staticmethod]
    #[pyo3(signature = (path, accel = "bvh"))]
    fn load(py: Python<'_>, path: std::path::PathBuf, accel: &str) -> PyResult<NativeScene> {
        let accel = accel_of(accel)?;
        let s = py.detach(|| {
            let path = if coray_formats::import::SceneFormat::of(&path).is_some() {
                coray_accel::import::cached_import(&path)?.0
            } else {
                path
            };
            CoreScene::load_with(&path, accel)
        });
        Ok(NativeScene::wrap(s.map_err(py_err)?))
    }

    /// A scene of meshes (each `(vertices (V, 3) float32, faces (F, 3) uint32)`, checked by the
    /// caller) and instances (`(mesh, (3, 4) float64 world-from-object rows)`).
    /// `lights` are point lights (position, colour); `None` places two above the scene.
    #[staticmethod]
    #[pyo3(signature = (meshes, instances, lights = None, accel = "bvh"))]
    fn build(
        py: Python<'_>,
        meshes: Vec<(PyReadonlyArray2<'_, f32>, PyReadonlyArray2<'_, u32>)>,
        instances: Vec<(u32, PyReadonlyArray2<'_, f64>)>,
        lights: Option<Vec<([f32; 3], [f32; 3])>>,
        accel: &str,
    ) -> PyResult<NativeScene> {
        let accel = accel_of(accel)?;
        let mut arrays = Vec::with_capacity(meshes.len());
        for (k, (v, f)) in meshes.iter().enumerate() {
            let v = rows(v, &format!("meshes[{k}] vertices"), 3)?;
            if f.shape()[1] != 3 {
                return Err(PyValueError::new_err(format!("meshes[{k}] faces: expected shape (F, 3)")));
            }
            let f =
                f.as_slice().map_err(|_| PyValueError::new_err("faces: expected a C-contiguous array"))?;
            let positions: Vec<Vec3> = v.chunks_exact(3).map(Vec3::from_slice).collect();
            let triangles: Vec<[u32; 3]> = f.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
            arrays.push((positions, triangles));
        }
        let mut placed = Vec::with_capacity(instances.len());
        for (k, (mesh, m)) in instances.iter().enumerate() {
            let m = m
                .as_slice()
                .map_err(|_| PyValueError::new_err("transform: expected a C-contiguous array"))?;
            if m.len() != 12 {
                return Err(PyValueError::new_err(format!("instances[{k}]: expected a (3, 4) transform")));
            }
            let rows = [0, 1, 2].map(|r| [m[4 * r], m[4 * r + 1], m[4 * r + 2], m[4 * r + 3]]);
            placed.push((*mesh, Transform::from_rows(rows)));
        }
        let s = py.detach(|| {
            let views: Vec<ArrayMesh> =
                arrays.iter().map(|(p, t)| ArrayMesh { positions: p, triangles: t }).collect();
            let lights = lights.as_ref().map(|ls| {
                ls.iter()
                    .map(|&(p, c)| {
                        let c = Vec3::new(c[0], c[1], c[2]);
                        LightDef::point(Vec3::new(p[0], p[1], p[2]), c * 0.05, c, c * 0.5)
                    })
                    .collect()
            });
            let mut s = CoreScene::from_arrays(
                Path::new("<arrays>"),
                &views,
                &placed,
                lights.clone().unwrap_or_default(),
                accel,
            )?;
            if lights.is_none() {
                s.lights = default_lights(&s.bounds);
            }
            Ok(s)
        });
        Ok(NativeScene::wrap(s.map_err(py_err)?))
    }

    /// Closest hits: a dict of `tuv` ((N, 3): t, inf on a miss, u, v), `ids` ((N, 2) uint32:
    /// instance and triangle, `u32::MAX` on a miss) and, with `normals`, `normal` (unit geometric
    /// normals in world space, zero on a miss).
    #[pyo3(signature = (origins, directions, tmin, tmax, threads = None, normals = true))]
    #[allow(clippy::too_many_arguments)]
    fn intersect<'py>(
        &self,
        py: Python<'py>,
        origins: PyReadonlyArray2<'py, f32>,
        directions: Option<PyReadonlyArray2<'py, f32>>,
        tmin: PyReadonlyArray1<'py, f32>,
        tmax: PyReadonlyArray1<'py, f32>,
        threads: Option<usize>,
        normals: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rays = query_rows(&origins, directions.as_ref(), &tmin, &tmax)?;
        let (hits, nrm) = py.detach(|| {
            // Made (once) outside the query's pool: a worker of it waiting on another's
            // initialisation could pick up that same query's work and wait on itself.
            let places = normals.then(|| self.places());
            in_pool(threads, || {
                let hits = query::trace_closest(&self.scene, &rays);
                let nrm = places.map(|places| world_normals(&self.scene, places, &hits.ids));
                (hits, nrm)
            })
        })?;
        // The answers as they were traced, without a copy: `tuv` (N, 3) and `ids` (N, 2); the
        // Python layer takes its columns as views.
        let n = hits.tuv.len();
        let d = PyDict::new(py);
        d.set_item("tuv", hits.tuv.into_flattened().into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("ids", hits.ids.into_flattened().into_pyarray(py).reshape([n, 2])?)?;
        if let Some(nrm) = nrm {
            d.set_item("normal", nrm.into_pyarray(py).reshape([n, 3])?)?;
        }
        Ok(d)
    }

    /// Whether anything lies on each ray within its interval: 1 or 0 per ray.
    #[pyo3(signature = (origins, directions, tmin, tmax, threads = None))]
    fn occluded<'py>(
        &self,
        py: Python<'py>,
        origins: PyReadonlyArray2<'py, f32>,
        directions: Option<PyReadonlyArray2<'py, f32>>,
        tmin: PyReadonlyArray1<'py, f32>,
        tmax: PyReadonlyArray1<'py, f32>,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArray1<u8>>> {
        let rays = query_rows(&origins, directions.as_ref(), &tmin, &tmax)?;
        let scene = &*self.scene;
        let (occ, _) = py.detach(|| in_pool(threads, || query::trace_occluded(scene, &rays)))?;
        // 0 or 1 per ray; the Python layer views it as bool.
        Ok(occ.into_pyarray(py))
    }

    /// Every hit along each ray, nearest first, at most `max_hits` per ray: a dict of
    /// `ray_index`, `t`, `u`, `v`, `prim_id`, `inst_id` (flat, ray by ray) and `count` per ray.
    #[pyo3(signature = (origins, directions, tmin, tmax, max_hits, threads = None))]
    #[allow(clippy::too_many_arguments)]
    fn intersect_all<'py>(
        &self,
        py: Python<'py>,
        origins: PyReadonlyArray2<'py, f32>,
        directions: Option<PyReadonlyArray2<'py, f32>>,
        tmin: PyReadonlyArray1<'py, f32>,
        tmax: PyReadonlyArray1<'py, f32>,
        max_hits: usize,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let rays = query_rows(&origins, directions.as_ref(), &tmin, &tmax)?;
        let scene = &*self.scene;
        let per_ray: Vec<Vec<query::AllHit>> =
            py.detach(|| in_pool(threads, || query::trace_all(scene, &rays, max_hits)))?;
        let d = PyDict::new(py);
        let flat = || per_ray.iter().enumerate().flat_map(|(i, h)| h.iter().map(move |h| (i, h)));
        d.set_item("count", per_ray.iter().map(|h| h.len() as i32).collect::<Vec<i32>>().into_pyarray(py))?;
        d.set_item("ray_index", flat().map(|(i, _)| i as i64).collect::<Vec<i64>>().into_pyarray(py))?;
        d.set_item("t", flat().map(|(_, h)| h.t).collect::<Vec<f32>>().into_pyarray(py))?;
        d.set_item("u", flat().map(|(_, h)| h.u).collect::<Vec<f32>>().into_pyarray(py))?;
        d.set_item("v", flat().map(|(_, h)| h.v).collect::<Vec<f32>>().into_pyarray(py))?;
        d.set_item("prim_id", flat().map(|(_, h)| h.prim as i32).collect::<Vec<i32>>().into_pyarray(py))?;
        d.set_item("inst_id", flat().map(|(_, h)| h.instance as i32).collect::<Vec<i32>>().into_pyarray(py))?;
        Ok(d)
    }

    /// Renders the scene through a camera ([`CameraArgs`]) into (H, W, 3) float32 linear RGB, calling `progress(done_pixels, total)` about ten times
    /// a second from the calling thread. With `region` (x0, y0, x1, y1), only those pixels, the
    /// whole render's bit for bit, into a (y1 - y0, x1 - x0, 3) array.
    #[pyo3(signature = (cam, threads = None, progress = None, region = None))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        cam: CameraArgs,
        threads: Option<usize>,
        progress: Option<Bound<'py, PyAny>>,
        region: Option<[u32; 4]>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (width, height) = (cam.1, cam.2);
        let cam = camera(cam)?;
        let region = region.unwrap_or([0, 0, width, height]);
        let [x0, y0, x1, y1] = region;
        if !(x0 < x1 && y0 < y1 && x1 <= width && y1 <= height) {
            return Err(PyValueError::new_err(format!(
                "region {region:?}: expected x0 < x1 <= {width} and y0 < y1 <= {height}"
            )));
        }
        let scene = &*self.scene;
        let progress: Option<Py<PyAny>> = progress.map(Bound::unbind);
        let total = (x1 - x0) as u64 * (y1 - y0) as u64;
        let done = AtomicU64::new(0);
        let opts = RenderOptions::default();
        let progress: Option<Py<PyAny>> = progress;
        // Set when Python asks to stop (Ctrl-C, an exception from the callback): the tiles not
        // yet started are skipped and the error is raised once the started ones finish.
        let cancel = std::sync::atomic::AtomicBool::new(false);
        let image = py.detach(|| {
            std::thread::scope(|s| {
                let (tx, rx) = std::sync::mpsc::channel::<()>();
                let (done, opts, cam, cancel) = (&done, &opts, &cam, &cancel);
                let worker = s.spawn(move || {
                    let out = in_pool(threads, || {
                        render_region(
                            scene,
                            cam,
                            opts,
                            region,
                            &|_| cancel.load(Ordering::Relaxed),
                            &|px| {
                                done.fetch_add(px, Ordering::Relaxed);
                            },
                            &|_, _| {},
                        )
                    });
                    drop(tx); // wakes the waiting thread at once
                    out
                });
                // The calling thread checks for signals and calls the progress callback, with
                // the GIL, about ten times a second while the render runs on the pool.
                let mut shown = 0u64;
                let mut failed: Option<PyErr> = None;
                while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) =
                    rx.recv_timeout(std::time::Duration::from_millis(100))
                {
                    if failed.is_some() {
                        continue;
                    }
                    let now = done.load(Ordering::Relaxed);
                    failed = Python::attach(|py| {
                        py.check_signals()?;
                        match &progress {
                            Some(cb) if now != shown => cb.bind(py).call1((now, total)).map(|_| ()),
                            _ => Ok(()),
                        }
                    })
                    .err();
                    shown = now;
                    if failed.is_some() {
                        cancel.store(true, Ordering::Relaxed);
                    }
                }
                let out = worker.join().map_err(|_| PyRuntimeError::new_err("the render panicked"))??;
                Ok::<_, PyErr>((out, failed))
            })
        });
        let (out, failed) = image?;
        if let Some(e) = failed {
            return Err(e);
        }
        if let Some(cb) = &progress {
            cb.bind(py).call1((total, total))?;
        }
        let img = out.image;
        Ok(img.data.into_pyarray(py).reshape([img.height as usize, img.width as usize, 3])?.into_any())
    }

    /// The thesis's tables for this scene and camera (as `coray stats --json` writes them): the
    /// direct tracer's phases and the deferred tracer's batches, transfers and phases on the
    /// CPU co-processor. Returns the JSON text and the printed tables.
    #[pyo3(signature = (cam, threads = None, direct = true, task_bytes = 1 << 20))]
    fn stats(
        &self,
        py: Python<'_>,
        cam: CameraArgs,
        threads: Option<usize>,
        direct: bool,
        task_bytes: usize,
    ) -> PyResult<(String, String)> {
        let cam = camera(cam)?;
        if task_bytes < 1024 {
            return Err(PyValueError::new_err("task_bytes: expected at least 1024"));
        }
        let scene = &*self.scene;
        let r = py.detach(|| {
            in_pool(threads, || {
                let dopts = coray_render::deferred::DeferredOptions { task_bytes, ..Default::default() };
                let mut co = coray_coproc::cpu::CpuCoprocessor::new(None);
                coray_render::stats::report(scene, &cam, direct, &dopts, &mut co, 100.0)
            })
        })?;
        let r = r.map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let json = serde_json::to_string(&serde_json::Value::Object(r.json))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok((json, r.text))
    }

    /// The fingerprint of a render of this scene through this camera (as `coray render
    /// --region` records it in fragments).
    fn fingerprint(&self, cam: CameraArgs) -> PyResult<u64> {
        let cam = camera(cam)?;
        Ok(coray_render::direct::fingerprint(&self.scene, &cam, &RenderOptions::default()))
    }

    /// Triangles over all instances (a mesh instanced twice counts twice).
    #[getter]
    fn triangle_count(&self) -> u64 {
        self.scene.triangle_count()
    }

    #[getter]
    fn instance_count(&self) -> usize {
        self.scene.instances.len()
    }

    #[getter]
    fn mesh_count(&self) -> usize {
        self.scene.meshes.len()
    }

    #[getter]
    fn light_count(&self) -> usize {
        self.scene.lights.len()
    }

    /// The world bounds: ((xmin, ymin, zmin), (xmax, ymax, zmax)).
    #[getter]
    fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        (self.scene.bounds.min.to_array(), self.scene.bounds.max.to_array())
    }

    /// The structures traversal uses (`bvh`, `grid` or `grid,bvh`).
    #[getter]
    fn accel(&self) -> String {
        self.scene.accel.name()
    }

    /// How queries trace on this processor: `avx512`, `avx2` or `single`.
    #[getter]
    fn packet_isa(&self) -> &'static str {
        self.scene.packet_isa()
    }

    /// Bytes of the acceleration structures held in memory.
    #[getter]
    fn structure_bytes(&self) -> u64 {
        self.scene.structure_bytes()
    }
}

/// Unit geometric normals in world space of the hits (zero on a miss).
fn world_normals(scene: &CoreScene, places: &[Vec<u32>], ids: &[[u32; 2]]) -> Vec<f32> {
    let mut out = vec![0f32; 3 * ids.len()];
    out.par_chunks_mut(3 * 4096).zip(ids.par_chunks(4096)).for_each(|(o, ids)| {
        for (o, &[ii, prim]) in o.chunks_exact_mut(3).zip(ids) {
            let Some(inst) = scene.instances.get(ii as usize) else { continue };
            let mesh = &scene.meshes[inst.mesh as usize];
            let Some(&stored) = places[inst.mesh as usize].get(prim as usize) else { continue };
            let face = mesh.face_normal(stored);
            let n = Affine::apply_normal_with_inverse(&inst.object_from_world, face);
            o.copy_from_slice(&n.normalized().to_array());
        }
    });
    out
}

/// A camera as the Python layer passes it (`coray._camera`): world_from_camera rows (3, 4;
/// looking down -z with +y up), width, height, vertical field of view in degrees, near
/// distance, samples per pixel side.
type CameraArgs = ([[f64; 4]; 3], u32, u32, f32, f32, u32);

/// The pinhole camera of [`CameraArgs`], checked.
fn camera((rows, width, height, fov, near, samples_per_side): CameraArgs) -> PyResult<Camera> {
    if !rows.as_flattened().iter().all(|x| x.is_finite()) {
        return Err(PyValueError::new_err("camera: expected a finite (3, 4) transform"));
    }
    if width == 0 || height == 0 || width > 1 << 15 || height > 1 << 15 {
        return Err(PyValueError::new_err(format!(
            "size {width}x{height}: expected 1 to 32768 pixels a side"
        )));
    }
    if !(fov > 0.0 && fov < 180.0) {
        return Err(PyValueError::new_err(format!(
            "fov {fov}: expected more than 0 and less than 180 degrees"
        )));
    }
    if !(near >= 0.0 && near.is_finite()) {
        return Err(PyValueError::new_err(format!("near {near}: expected a finite distance, 0 or more")));
    }
    if ![1, 2, 4].contains(&samples_per_side) {
        return Err(PyValueError::new_err("spp: expected 1, 4 or 16 samples per pixel"));
    }
    let t = Transform::from_rows(rows);
    if t.inverse().is_none() {
        return Err(PyValueError::new_err("camera: the transform cannot be inverted"));
    }
    Ok(Camera::new(t, width, height, fov, near, samples_per_side))
}

/// Two white point lights for a scene built without any: above the scene in front of it
/// (+z) and above it to the left, each at twice the scene's radius.
fn default_lights(b: &coray_geom::Aabb) -> Vec<LightDef> {
    let (c, r) = (b.center(), 0.5 * b.extent().length().max(1e-6));
    let light = |p: Vec3| LightDef::point(p, Vec3::splat(0.05), Vec3::splat(0.6), Vec3::splat(0.3));
    vec![light(c + Vec3::new(0.5 * r, 1.5 * r, 2.0 * r)), light(c + Vec3::new(-2.0 * r, 1.0 * r, 0.5 * r))]
}

/// A view file's camera, as [`CameraArgs`].
#[pyfunction]
fn read_view(path: std::path::PathBuf) -> PyResult<CameraArgs> {
    let v = coray_formats::view::read_view(&path).map_err(py_err)?;
    let cam = Camera::from_view(&v);
    Ok((cam.world_from_camera.rows(), v.width, v.height, v.fov, v.near, v.samples_per_side()))
}

/// Writes an (H, W, 3) float32 image by the path's extension (.hdfb, .png, .tga, .exr; 8-bit
/// ones scaled by the largest value, as `coray render` writes them), atomically.
#[pyfunction]
fn write_image(py: Python<'_>, path: std::path::PathBuf, image: PyReadonlyArray3<'_, f32>) -> PyResult<()> {
    use coray_formats::image::{OutputKind, ToneMap};
    if OutputKind::from_path(&path).is_none() {
        return Err(PyValueError::new_err(format!(
            "{}: unknown output extension: expected .hdfb, .png, .tga or .exr",
            path.display()
        )));
    }
    let &[h, w, 3] = image.shape() else {
        return Err(PyValueError::new_err(format!(
            "image: expected shape (H, W, 3), got {:?}",
            image.shape()
        )));
    };
    let data =
        image.as_slice().map_err(|_| PyValueError::new_err("image: expected a C-contiguous array"))?.to_vec();
    let img = coray_formats::hdfb::FloatImage { width: w as u32, height: h as u32, channels: 3, data };
    py.detach(|| coray_formats::image::write_image(&path, &img, ToneMap::ScaleToMax)).map_err(py_err)
}

#[pymodule]
fn _coray(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeScene>()?;
    m.add_function(wrap_pyfunction!(read_view, m)?)?;
    m.add_function(wrap_pyfunction!(write_image, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
