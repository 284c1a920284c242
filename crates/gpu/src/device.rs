//! Device mode (`--backend gpu-wavefront`): the scene is uploaded once (the scene grid, the
//! instances, every mesh grid and its triangles), primary rays are generated on the GPU from
//! the camera's numbers ([`GpuCamera`]), both grid tiers are walked and intersected there, and
//! shadow rays get an any-hit kernel. The host shades: `coray_render::bands` drives
//! [`DeviceScene::primary`] and [`DeviceScene::occluded`] band by band (this crate knows
//! nothing of rendering).
//!
//! The GPU-visible structs are [`crate::layout`]'s, which a test checks against the WGSL
//! declarations in `device.wgsl`.

use crate::layout::{self, DeviceParams, GpuCamera, GpuGrid, GpuHit, GpuInstance, GpuRay};
use crate::{build_pipelines, dispatch_size, open_device, Dispatch, GpuError};
use coray_accel::{Hit, Scene};
use coray_coproc::protocol::MISS;
use coray_coproc::CoprocError;
use coray_geom::Ray;
use std::mem::size_of;
use std::sync::atomic::Ordering;
use std::sync::Arc;

fn v4(v: coray_geom::Vec3, w: f32) -> [f32; 4] {
    [v.x, v.y, v.z, w]
}

fn grid(g: &coray_accel::grid::GridGeom, first_cell: u32, first_tri: u32) -> GpuGrid {
    let c = g.clip_bounds();
    GpuGrid {
        bmin: v4(g.bounds.min, 0.0),
        cmin: v4(c.min, 0.0),
        cmax: v4(c.max, 0.0),
        cell: v4(g.cell_size(), 0.0),
        inv_cell: v4(g.inv_cell_size(), 0.0),
        dims: [g.dims[0], g.dims[1], g.dims[2], first_cell],
        base: [first_tri, 0, 0, 0],
    }
}

/// The most rays per dispatch (larger batches are split): a band of at most this many samples
/// is one dispatch of primary rays.
pub const DISPATCH_RAYS: usize = 1 << 20;

/// A scene resident on the GPU.
pub struct DeviceScene {
    adapter: String,
    device: wgpu::Device,
    queue: wgpu::Queue,
    primary: wgpu::ComputePipeline,
    shadow: wgpu::ComputePipeline,
    bind: wgpu::BindGroup,
    params: wgpu::Buffer,
    in_rays: wgpu::Buffer,
    out: wgpu::Buffer,
    readback: wgpu::Buffer,
    errors: Arc<std::sync::Mutex<Option<String>>>,
    /// Bytes uploaded for the scene.
    pub scene_bytes: u64,
}

impl DeviceScene {
    /// Uploads the scene. Fails with what it needed if a buffer exceeds the device's limits.
    pub fn new(scene: &Scene) -> Result<DeviceScene, GpuError> {
        let o = open_device()?;
        let adapter = o.adapter_name.clone();
        let err = |m: String| GpuError::Run { adapter: adapter.clone(), message: m };
        let sg = scene.grid.as_ref().ok_or_else(|| err("the scene has no instances".into()))?;
        // Grids: the scene's, then each mesh's.
        let mut grids = vec![grid(&sg.geom, 0, 0)];
        let mut mesh_cells: Vec<[u32; 2]> = Vec::new();
        let mut tris: Vec<f32> = Vec::new();
        let mut prims: Vec<u32> = Vec::new();
        for m in &scene.meshes {
            grids.push(grid(&m.grid, mesh_cells.len() as u32, (tris.len() / 9) as u32));
            mesh_cells.extend(m.cells.iter().map(|c| [c.first, c.count]));
            tris.extend(m.blob.positions().iter().flatten());
            prims.extend_from_slice(m.blob.prim_ids());
        }
        let instances: Vec<GpuInstance> = scene
            .instances
            .iter()
            .enumerate()
            .map(|(ii, inst)| {
                let m = inst.object_from_world.rows;
                let (lo, hi, flag) = match sg.ranges[ii] {
                    Some((lo, hi)) => (lo, hi, 1),
                    None => ([0; 3], [0; 3], 0),
                };
                let [m0, m1, m2] = m;
                GpuInstance {
                    m0,
                    m1,
                    m2,
                    wmin: v4(sg.boxes[ii].min, f32::from_bits(inst.mesh)),
                    wmax: v4(sg.boxes[ii].max, 0.0),
                    rlo: [lo[0], lo[1], lo[2], flag],
                    rhi: [hi[0], hi[1], hi[2], 0],
                }
            })
            .collect();
        let nv = sg.offsets.len() as u32;
        let mut scene_cells: Vec<u32> = sg.offsets.iter().map(|&x| x + nv).collect();
        scene_cells.extend_from_slice(&sg.items);
        let limit = o.limits.max_storage_buffer_binding_size.min(o.limits.max_buffer_size);
        let device = o.device;
        let mk = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| -> Result<wgpu::Buffer, GpuError> {
            if bytes.len() as u64 > limit {
                return Err(err(format!(
                    "the {label} need {} bytes; the device allows {limit} per buffer",
                    bytes.len()
                )));
            }
            let b = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (bytes.len() as u64).max(16).next_multiple_of(4),
                usage: usage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            o.queue.write_buffer(&b, 0, bytes);
            Ok(b)
        };
        use wgpu::BufferUsages as U;
        let b_grids = mk("grids", bytemuck::cast_slice(&grids), U::STORAGE)?;
        let b_inst = mk("instances", bytemuck::cast_slice(&instances), U::STORAGE)?;
        let b_scells = mk("scene grid cells", bytemuck::cast_slice(&scene_cells), U::STORAGE)?;
        let b_mcells = mk("mesh grid cells", bytemuck::cast_slice(&mesh_cells), U::STORAGE)?;
        let b_tris = mk("triangles", bytemuck::cast_slice(&tris), U::STORAGE)?;
        let b_prims = mk("triangle ids", bytemuck::cast_slice(&prims), U::STORAGE)?;
        let scene_bytes = [
            grids.len() * size_of::<GpuGrid>(),
            instances.len() * size_of::<GpuInstance>(),
            scene_cells.len() * 4,
            mesh_cells.len() * 8,
            tris.len() * 4,
            prims.len() * 4,
        ]
        .iter()
        .sum::<usize>() as u64;
        let buf = |label: &str, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let (ray_bytes, hit_bytes) = (size_of::<GpuRay>() as u64, size_of::<GpuHit>() as u64);
        let in_rays = buf("shadow rays", ray_bytes * DISPATCH_RAYS as u64, U::STORAGE | U::COPY_DST);
        let out = buf("hits", hit_bytes * DISPATCH_RAYS as u64, U::STORAGE | U::COPY_SRC);
        let readback = buf("hits read back", hit_bytes * DISPATCH_RAYS as u64, U::MAP_READ | U::COPY_DST);
        let params = buf("params", size_of::<DeviceParams>() as u64, U::UNIFORM | U::COPY_DST);
        let (layout, mut pipes) = build_pipelines(
            &device,
            "device.wgsl",
            &layout::device_source(),
            &layout::DEVICE_BINDINGS,
            &["primary", "shadow"],
        );
        let shadow = pipes.pop().expect("two pipelines");
        let primary = pipes.pop().expect("two pipelines");
        let all = [&b_grids, &b_inst, &b_scells, &b_mcells, &b_tris, &b_prims, &in_rays, &out, &params];
        let bind_entries: Vec<_> = all
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("device"),
            layout: &layout,
            entries: &bind_entries,
        });
        let _ = device.poll(wgpu::PollType::wait_indefinitely());
        if let Some(e) = o.errors.lock().ok().and_then(|mut g| g.take()) {
            return Err(err(format!("setting up device mode: {e}")));
        }
        Ok(DeviceScene {
            adapter: o.adapter_name,
            device,
            queue: o.queue,
            primary,
            shadow,
            bind,
            params,
            in_rays,
            out,
            readback,
            errors: o.errors,
            scene_bytes,
        })
    }

    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    fn fail(&self, m: String) -> CoprocError {
        CoprocError::Failed { backend: format!("gpu-wavefront {}", self.adapter), task: 0, message: m }
    }

    /// Runs one dispatch of `n` rays and reads back their `n` hits.
    fn run(
        &self,
        pipeline: &wgpu::ComputePipeline,
        params: DeviceParams,
        n: usize,
    ) -> Result<Vec<GpuHit>, CoprocError> {
        self.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&params));
        debug_assert_eq!(params.row_stride, dispatch_size(n).2);
        let bytes = (size_of::<GpuHit>() * n.max(1)) as u64;
        let (sub, state) = Dispatch {
            label: "device",
            pipeline,
            bind: &self.bind,
            invocations: n,
            results: &self.out,
            readback: &self.readback,
            bytes,
        }
        .submit(&self.device, &self.queue);
        self.device
            .poll(wgpu::PollType::Wait { submission_index: Some(sub), timeout: None })
            .map_err(|e| self.fail(format!("waiting for the GPU: {e}")))?;
        if let Some(e) = self.errors.lock().ok().and_then(|mut g| g.take()) {
            return Err(self.fail(format!("the GPU reported: {e}")));
        }
        if state.load(Ordering::Acquire) != 1 {
            return Err(self.fail("reading the hits back failed (device lost?)".into()));
        }
        let out = {
            let view = self
                .readback
                .slice(0..bytes)
                .get_mapped_range()
                .map_err(|e| self.fail(format!("mapping the hits: {e}")))?;
            bytemuck::cast_slice::<u8, GpuHit>(&view)[..n].to_vec()
        };
        self.readback.unmap();
        Ok(out)
    }

    /// The closest hits of the camera rays of image samples `first_sample..first_sample +
    /// count` (sample order as [`GpuCamera`] describes; made on the GPU), in dispatches of at
    /// most [`DISPATCH_RAYS`].
    pub fn primary(
        &self,
        camera: &GpuCamera,
        first_sample: u64,
        count: usize,
    ) -> Result<Vec<Option<Hit>>, CoprocError> {
        let mut out = Vec::with_capacity(count);
        let mut done = 0usize;
        while done < count {
            let n = (count - done).min(DISPATCH_RAYS);
            let p = DeviceParams {
                camera: *camera,
                rays: n as u32,
                row_stride: dispatch_size(n).2,
                first_sample: (first_sample + done as u64) as u32,
                pad0: 0,
            };
            out.extend(self.run(&self.primary, p, n)?.into_iter().map(decode));
            done += n;
        }
        Ok(out)
    }

    /// Whether each ray meets anything within its interval.
    pub fn occluded(&self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError> {
        let mut out = Vec::with_capacity(rays.len());
        for chunk in rays.chunks(DISPATCH_RAYS) {
            let data: Vec<GpuRay> = chunk
                .iter()
                .map(|r| GpuRay {
                    origin: r.origin.to_array(),
                    tmin: r.tmin,
                    dir: r.dir.to_array(),
                    tmax: r.tmax,
                })
                .collect();
            self.queue.write_buffer(&self.in_rays, 0, bytemuck::cast_slice(&data));
            let p = DeviceParams {
                rays: chunk.len() as u32,
                row_stride: dispatch_size(chunk.len()).2,
                ..Default::default()
            };
            out.extend(self.run(&self.shadow, p, chunk.len())?.into_iter().map(|h| h.instance != MISS));
        }
        Ok(out)
    }
}

fn decode(h: GpuHit) -> Option<Hit> {
    (h.instance != MISS).then_some(Hit {
        t: h.t,
        u: h.u,
        v: h.v,
        instance: h.instance,
        stored: h.stored,
        prim: h.prim,
    })
}
