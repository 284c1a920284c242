//! Device mode (`--backend gpu-wavefront`): the scene is uploaded once (the scene grid, the
//! instances, every mesh grid and its triangles), primary rays are generated on the GPU from
//! the camera, both grid tiers are walked and intersected there, and shadow rays get an
//! any-hit kernel. The host only shades, with the same terms and order as the direct tracer
//! (the band loop of `coray_render::deferred::render_bands`).
//!
//! GPU-visible structs are `#[repr(C)]` + `Pod`; their sizes are asserted here and match the
//! WGSL declarations in `device.wgsl` (a test compiles the shader and checks the layout by
//! rendering).

use crate::{build_pipelines, dispatch_size, open_device, Binding, GpuError};
use coray_accel::{Hit, Scene};
use coray_coproc::CoprocError;
use coray_formats::hdfb::FloatImage;
use coray_geom::Ray;
use coray_render::camera::Camera;
use coray_render::direct::RenderOptions;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

pub const DEVICE_WGSL: &str = include_str!("device.wgsl");

/// `Grid` in device.wgsl: 7 vec4 = 112 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuGrid {
    pub bmin: [f32; 4],
    pub cmin: [f32; 4],
    pub cmax: [f32; 4],
    pub cell: [f32; 4],
    pub inv_cell: [f32; 4],
    pub dims: [u32; 4],
    pub base: [u32; 4],
}
const _: () = assert!(std::mem::size_of::<GpuGrid>() == 112);

/// `Instance` in device.wgsl: 7 vec4 = 112 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuInstance {
    pub m: [[f32; 4]; 3],
    pub wmin: [f32; 4],
    pub wmax: [f32; 4],
    pub rlo: [u32; 4],
    pub rhi: [u32; 4],
}
const _: () = assert!(std::mem::size_of::<GpuInstance>() == 112);

/// `Params` in device.wgsl: 6 vec4 = 96 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuParams {
    pub cam: [[f32; 4]; 3],
    pub view: [f32; 4],
    pub size: [u32; 4],
    pub count: [u32; 4],
}
const _: () = assert!(std::mem::size_of::<GpuParams>() == 96);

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

/// Rays per dispatch.
const CHUNK: usize = 1 << 20;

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
                let m = inst.object_from_world.rows_f32();
                let (lo, hi, flag) = match sg.ranges[ii] {
                    Some((lo, hi)) => (lo, hi, 1),
                    None => ([0; 3], [0; 3], 0),
                };
                GpuInstance {
                    m,
                    wmin: v4(inst.world_bounds.min, f32::from_bits(inst.mesh)),
                    wmax: v4(inst.world_bounds.max, 0.0),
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
            grids.len() * 112,
            instances.len() * 112,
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
        let in_rays = buf("shadow rays", 32 * CHUNK as u64, U::STORAGE | U::COPY_DST);
        let out = buf("hits", 32 * CHUNK as u64, U::STORAGE | U::COPY_SRC);
        let readback = buf("hits read back", 32 * CHUNK as u64, U::MAP_READ | U::COPY_DST);
        let params = buf("params", 96, U::UNIFORM | U::COPY_DST);
        let mut bindings = vec![Binding::Read; 7];
        bindings.extend([Binding::ReadWrite, Binding::Uniform]);
        let (layout, mut pipes) =
            build_pipelines(&device, "device.wgsl", DEVICE_WGSL, &bindings, &["primary", "shadow"]);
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

    /// Runs one dispatch of `n` rays and reads back `n` hits (8 words each).
    fn run(
        &self,
        pipeline: &wgpu::ComputePipeline,
        params: GpuParams,
        n: usize,
    ) -> Result<Vec<[u32; 8]>, CoprocError> {
        self.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&params));
        let mut enc =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("device") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("device"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &self.bind, &[]);
            let (gx, gy, stride) = dispatch_size(n);
            debug_assert_eq!(params.count[1], stride);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        let bytes = (32 * n as u64).max(32);
        enc.copy_buffer_to_buffer(&self.out, 0, &self.readback, 0, bytes);
        let sub = self.queue.submit([enc.finish()]);
        let state = Arc::new(AtomicU8::new(0));
        let s2 = state.clone();
        self.readback.slice(0..bytes).map_async(wgpu::MapMode::Read, move |r| {
            s2.store(if r.is_ok() { 1 } else { 2 }, Ordering::Release)
        });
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
            let w: &[u32] = bytemuck::cast_slice(&view);
            w[..8 * n].chunks_exact(8).map(|c| <[u32; 8]>::try_from(c).expect("8 words")).collect()
        };
        self.readback.unmap();
        Ok(out)
    }

    /// Primary hits for `count` samples starting at sample `first` of the image.
    pub fn primary(&self, cam: &Camera, first: u64, count: usize) -> Result<Vec<Option<Hit>>, CoprocError> {
        let (tan_half, aspect, near) = cam.params();
        let rows = cam.world_from_camera.rows_f32();
        let mut out = Vec::with_capacity(count);
        let mut done = 0usize;
        while done < count {
            let n = (count - done).min(CHUNK);
            let p = GpuParams {
                cam: rows,
                view: [tan_half, aspect, near, 0.0],
                size: [cam.width, cam.height, cam.samples_per_side, (first + done as u64) as u32],
                count: [n as u32, dispatch_size(n).2, 0, 0],
            };
            out.extend(self.run(&self.primary, p, n)?.into_iter().map(decode));
            done += n;
        }
        Ok(out)
    }

    /// Whether each ray (origin, tmin, direction, tmax) meets anything.
    pub fn occluded(&self, rays: &[Ray]) -> Result<Vec<bool>, CoprocError> {
        let mut out = Vec::with_capacity(rays.len());
        for chunk in rays.chunks(CHUNK) {
            let data: Vec<[f32; 8]> = chunk
                .iter()
                .map(|r| [r.origin.x, r.origin.y, r.origin.z, r.tmin, r.dir.x, r.dir.y, r.dir.z, r.tmax])
                .collect();
            self.queue.write_buffer(&self.in_rays, 0, bytemuck::cast_slice(&data));
            let p = GpuParams {
                count: [chunk.len() as u32, dispatch_size(chunk.len()).2, 0, 0],
                ..Default::default()
            };
            out.extend(self.run(&self.shadow, p, chunk.len())?.into_iter().map(|h| h[3] != u32::MAX));
        }
        Ok(out)
    }
}

fn decode(h: [u32; 8]) -> Option<Hit> {
    (h[3] != u32::MAX).then(|| Hit {
        t: f32::from_bits(h[0]),
        u: f32::from_bits(h[1]),
        v: f32::from_bits(h[2]),
        instance: h[3],
        stored: h[4],
        prim: h[5],
    })
}

/// Renders in device mode: primary rays and traversal on the GPU, shading on the host.
pub fn render(
    dev: &DeviceScene,
    scene: &Scene,
    cam: &Camera,
    opts: &RenderOptions,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<FloatImage, CoprocError> {
    coray_render::deferred::render_bands(
        scene,
        cam,
        opts,
        CHUNK,
        &mut |rays, first| dev.primary(cam, first, rays.len()),
        &mut |rays| dev.occluded(rays),
        progress,
    )
}
