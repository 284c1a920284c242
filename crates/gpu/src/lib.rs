//! The GPU co-processor: the wire protocol's batch kernel as a WGSL compute shader on wgpu
//! (Vulkan, Metal, DX12; in tests and CI, Mesa's software Vulkan driver `llvmpipe`).
//!
//! The task buffer goes to the GPU as it is (the shader reads the protocol's words), with one
//! extra word per ray naming its batch. The GPU can hold a scene's triangles
//! ([`Coprocessor::hold`]: uploaded once into device memory, every mesh one after another), so
//! that version 2 tasks carry only rays. Two buffer slots, so that the host fills one task while
//! the GPU runs the other; results come back through a mapped read-back buffer. Every task is
//! decoded and checked on the host first, so a bad task is refused with the field at fault
//! before any GPU work.
//!
//! WGSL does not require a correctly rounded division, so hits agree with the CPU backend to a
//! tolerance rather than to the bit: the same triangle except where two hits lie within
//! `1e-5` relative of each other, and `t` within `1e-5` relative (see the tests).
//!
//! Device mode ([`device`]) walks whole scenes on the GPU and answers batches of camera rays
//! and shadow rays; `coray_render::bands` drives it (this crate depends on the protocol, not
//! on rendering). Every GPU-visible struct and every constant the shaders share with the host
//! is defined once, in [`layout`]: the constants' WGSL is generated from it, the WGSL structs
//! are checked against it by a naga test, and both kernels share one triangle test
//! (`mt.wgsl`).
//!
//! Tests that need an adapter go through [`opened_or_skip`]: without one they skip locally and
//! fail under `CI=true`.

pub mod device;
pub mod layout;

use coray_coproc::protocol::{decode_results, Bundles, TaskView, RESULT_WORDS};
use coray_coproc::{Completed, CoprocError, Coprocessor};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Instant;

use layout::{BatchParams, WORKGROUP};

/// An opened device.
pub(crate) struct Opened {
    pub adapter_name: String,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub limits: wgpu::Limits,
    pub errors: Arc<std::sync::Mutex<Option<String>>>,
}

/// Opens the first adapter wgpu finds (high performance preferred), with the adapter's own
/// buffer limits, and collects wgpu's asynchronous errors.
pub(crate) fn open_device() -> Result<Opened, GpuError> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
        ..Default::default()
    }))
    .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
    let info = adapter.get_info();
    let adapter_name = format!("{} ({:?})", info.name, info.backend);
    let limits = adapter.limits();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("coray-gpu"),
        required_features: wgpu::Features::empty(),
        required_limits: wgpu::Limits {
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_storage_buffers_per_shader_stage: limits.max_storage_buffers_per_shader_stage.min(16),
            ..wgpu::Limits::downlevel_defaults()
        },
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    }))
    .map_err(|e| GpuError::Device { adapter: adapter_name.clone(), message: e.to_string() })?;
    let errors = Arc::new(std::sync::Mutex::new(None));
    let e2 = errors.clone();
    device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
        if let Ok(mut g) = e2.lock() {
            g.get_or_insert_with(|| e.to_string());
        }
    }));
    Ok(Opened { adapter_name, device, queue, limits, errors })
}

/// How a shader binds one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Binding {
    Read,
    ReadWrite,
    Uniform,
}

/// Compiles `wgsl` and makes a compute pipeline per entry point over one bind group whose
/// bindings 0, 1, ... are `bindings`.
pub(crate) fn build_pipelines(
    device: &wgpu::Device,
    label: &str,
    wgsl: &str,
    bindings: &[Binding],
    entry_points: &[&str],
) -> (wgpu::BindGroupLayout, Vec<wgpu::ComputePipeline>) {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(wgsl.into()),
    });
    let entries: Vec<_> = bindings
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match b {
                    Binding::Read => wgpu::BufferBindingType::Storage { read_only: true },
                    Binding::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                    Binding::Uniform => wgpu::BufferBindingType::Uniform,
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    let layout = device
        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(label), entries: &entries });
    let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipelines = entry_points
        .iter()
        .map(|e| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(e),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(e),
                compilation_options: Default::default(),
                cache: None,
            })
        })
        .collect();
    (layout, pipelines)
}

/// Workgroups for `n` invocations of 64: `(x, y, invocations per row)`, rows of at most 65535
/// workgroups.
pub(crate) fn dispatch_size(n: usize) -> (u32, u32, u32) {
    let groups = (n as u32).div_ceil(WORKGROUP).max(1);
    let gx = groups.min(65535);
    (gx, groups.div_ceil(gx), gx * WORKGROUP)
}

/// One compute dispatch whose results are read back: `invocations` of `pipeline` over `bind`
/// (none for 0), then the first `bytes` of `results` copied into `readback` and mapped.
pub(crate) struct Dispatch<'a> {
    pub label: &'a str,
    pub pipeline: &'a wgpu::ComputePipeline,
    pub bind: &'a wgpu::BindGroup,
    pub invocations: usize,
    pub results: &'a wgpu::Buffer,
    pub readback: &'a wgpu::Buffer,
    pub bytes: u64,
}

impl Dispatch<'_> {
    /// Submits the work: its submission, and the state of the read-back's mapping (0 waiting,
    /// 1 mapped, 2 failed).
    pub(crate) fn submit(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> (wgpu::SubmissionIndex, Arc<AtomicU8>) {
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(self.label) });
        if self.invocations > 0 {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(self.label),
                timestamp_writes: None,
            });
            pass.set_pipeline(self.pipeline);
            pass.set_bind_group(0, self.bind, &[]);
            let (gx, gy, _) = dispatch_size(self.invocations);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        enc.copy_buffer_to_buffer(self.results, 0, self.readback, 0, self.bytes);
        let submission = queue.submit([enc.finish()]);
        let state = Arc::new(AtomicU8::new(0));
        let s2 = state.clone();
        self.readback.slice(0..self.bytes).map_async(wgpu::MapMode::Read, move |r| {
            s2.store(if r.is_ok() { 1 } else { 2 }, Ordering::Release)
        });
        (submission, state)
    }
}

/// Why the GPU backend could not start.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("gpu: no adapter found ({0}); install a Vulkan driver (for a software one: Debian's mesa-vulkan-drivers and libvulkan1)")]
    NoAdapter(String),
    #[error("gpu: the adapter {adapter} refused a device: {message}")]
    Device { adapter: String, message: String },
    #[error("gpu {adapter}: {message}")]
    Run { adapter: String, message: String },
}

/// For tests that need an adapter: what `opened` gave, or where it failed `None`, after saying
/// why on stderr (the test then skips), except under `CI=true` (or `CI=1`), where the driver
/// is installed on purpose: there a missing adapter fails the test.
///
/// ```
/// let Some(gpu) = coray_gpu::opened_or_skip(coray_gpu::GpuCoprocessor::new()) else { return };
/// assert!(!gpu.adapter().is_empty());
/// ```
pub fn opened_or_skip<T>(opened: Result<T, GpuError>) -> Option<T> {
    match opened {
        Ok(t) => Some(t),
        Err(e) if in_ci() => panic!("CI=true, where a GPU driver is installed on purpose, but: {e}"),
        Err(e) => {
            eprintln!("skipped (no GPU; under CI=true this fails): {e}");
            None
        }
    }
}

/// Whether the environment says it is CI (`CI=true` or `CI=1`).
fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

struct Slot {
    capacity_words: u64,
    capacity_rays: u64,
    task: wgpu::Buffer,
    ray_batch: wgpu::Buffer,
    results: wgpu::Buffer,
    readback: wgpu::Buffer,
    params: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

struct Pending {
    id: u64,
    slot: usize,
    rays: usize,
    words: Vec<u32>,
    tests: u64,
    started: Instant,
    /// 0 waiting, 1 mapped, 2 failed.
    state: Arc<AtomicU8>,
    submission: wgpu::SubmissionIndex,
}

/// The wgpu batch co-processor.
pub struct GpuCoprocessor {
    adapter_name: String,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    slots: Vec<Option<Slot>>,
    free: Vec<usize>,
    pending: VecDeque<Pending>,
    max_binding: u64,
    /// Errors wgpu reported asynchronously (validation, out of memory, device lost).
    errors: Arc<std::sync::Mutex<Option<String>>>,
    /// The triangles held, and their device buffers: every mesh's floats one after another,
    /// and each mesh's first float (16-byte placeholders while nothing is held).
    held: Option<coray_coproc::protocol::Held>,
    held_tris: wgpu::Buffer,
    held_base: wgpu::Buffer,
}

impl GpuCoprocessor {
    /// Opens the first adapter wgpu finds (high performance preferred) and builds the pipeline.
    pub fn new() -> Result<GpuCoprocessor, GpuError> {
        let Opened { adapter_name, device, queue, limits, errors } = open_device()?;
        let (layout, mut pipelines) = build_pipelines(
            &device,
            "batch.wgsl",
            &layout::batch_source(),
            &layout::BATCH_BINDINGS,
            &["main"],
        );
        let pipeline = pipelines.remove(0);
        let _ = device.poll(wgpu::PollType::wait_indefinitely());
        if let Some(e) = errors.lock().ok().and_then(|mut g| g.take()) {
            return Err(GpuError::Device {
                adapter: adapter_name,
                message: format!("building the batch kernel: {e}"),
            });
        }
        let max_binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let placeholder = |label| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: 16,
                usage: wgpu::BufferUsages::STORAGE,
                mapped_at_creation: false,
            })
        };
        let (held_tris, held_base) = (placeholder("coray-gpu held"), placeholder("coray-gpu held bases"));
        Ok(GpuCoprocessor {
            adapter_name,
            device,
            queue,
            pipeline,
            layout,
            slots: vec![None, None],
            free: vec![1, 0],
            pending: VecDeque::new(),
            max_binding,
            errors,
            held: None,
            held_tris,
            held_base,
        })
    }

    /// The adapter's name and API.
    pub fn adapter(&self) -> &str {
        &self.adapter_name
    }

    fn make_slot(&self, words: u64, rays: u64) -> Slot {
        let buf = |size: u64, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("coray-gpu"),
                size: size.max(16),
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let task = buf(4 * words, U::STORAGE | U::COPY_DST);
        let ray_batch = buf(4 * rays, U::STORAGE | U::COPY_DST);
        let results = buf(16 * rays, U::STORAGE | U::COPY_SRC);
        let readback = buf(16 * rays, U::MAP_READ | U::COPY_DST);
        let params = buf(std::mem::size_of::<BatchParams>() as u64, U::UNIFORM | U::COPY_DST);
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("coray-gpu"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: task.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: ray_batch.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: results.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: self.held_tris.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 5, resource: self.held_base.as_entire_binding() },
            ],
        });
        Slot { capacity_words: words, capacity_rays: rays, task, ray_batch, results, readback, params, bind }
    }

    fn finish(&mut self, p: Pending) -> Result<Completed, CoprocError> {
        let fail = |m: String| CoprocError::Failed { backend: "gpu".into(), task: p.id, message: m };
        if p.state.load(Ordering::Acquire) != 1 {
            self.free.push(p.slot);
            return Err(fail("reading the results back from the GPU failed (device lost?)".into()));
        }
        let slot = self.slots[p.slot].as_ref().expect("slot in use");
        let results = match slot.readback.slice(0..(16 * p.rays.max(1)) as u64).get_mapped_range() {
            Ok(view) => {
                let words: &[u32] = bytemuck::cast_slice(&view);
                decode_results(&words[..RESULT_WORDS * p.rays], p.rays).map_err(|e| fail(e.to_string()))
            }
            Err(e) => Err(fail(format!("mapping the results: {e}"))),
        };
        if results.is_ok() {
            slot.readback.unmap();
        }
        if let Some(e) = self.errors.lock().ok().and_then(|mut g| g.take()) {
            self.free.push(p.slot);
            return Err(fail(format!("the GPU reported: {e}")));
        }
        let results = match results {
            Ok(r) => r,
            Err(e) => {
                self.free.push(p.slot);
                return Err(e);
            }
        };
        self.free.push(p.slot);
        Ok(Completed {
            id: p.id,
            bytes_in: 4 * p.words.len() as u64 + 4 * p.rays as u64,
            bytes_out: 16 * p.rays as u64,
            results,
            buffer: p.words,
            tests: p.tests,
            busy_seconds: p.started.elapsed().as_secs_f64(),
            cycles: None,
        })
    }
}

impl Coprocessor for GpuCoprocessor {
    fn name(&self) -> String {
        format!("gpu {}", self.adapter_name)
    }

    fn bundles(&self) -> Bundles {
        Bundles { rays: 8, tris: 1 }
    }

    fn slots(&self) -> usize {
        2
    }

    fn max_task_bytes(&self) -> usize {
        self.max_binding.min(1 << 30) as usize
    }

    fn start(&mut self, id: u64, words: Vec<u32>) -> Result<(), CoprocError> {
        let name = self.name();
        let view = TaskView::parse_held(&words, self.held.as_ref())
            .map_err(|source| CoprocError::Protocol { backend: name.clone(), task: id, source })?;
        let Some(slot_index) = self.free.pop() else {
            return Err(CoprocError::Busy { backend: name, slots: 2 });
        };
        let rays = view.total_rays as u64;
        if 4 * words.len() as u64 > self.max_binding || 16 * rays > self.max_binding {
            self.free.push(slot_index);
            return Err(CoprocError::Failed {
                backend: name,
                task: id,
                message: format!(
                    "the task needs a {}-byte buffer; the device allows {} bytes per binding",
                    4 * words.len().max(4 * rays as usize),
                    self.max_binding
                ),
            });
        }
        let mut ray_batch = Vec::with_capacity(rays as usize);
        let mut tests = 0u64;
        for b in 0..view.batch_count {
            let h = view.batch(b);
            ray_batch.extend(std::iter::repeat_n(b, h.ray_count as usize));
            tests += h.ray_count as u64 * h.tri_count as u64;
        }
        let fits = self.slots[slot_index]
            .as_ref()
            .is_some_and(|s| s.capacity_words >= words.len() as u64 && s.capacity_rays >= rays);
        if !fits {
            let w = (words.len() as u64).next_power_of_two().min(self.max_binding / 4);
            let r = rays.next_power_of_two().max(64).min(self.max_binding / 16);
            self.slots[slot_index] = Some(self.make_slot(w, r));
        }
        let slot = self.slots[slot_index].as_ref().expect("slot made");
        let stride = dispatch_size(rays as usize).2;
        let params = BatchParams {
            total_rays: rays as u32,
            program: view.program as u32,
            rays_per_bundle: view.bundles.rays,
            row_stride: stride,
            held: view.held.is_some() as u32,
            ..Default::default()
        };
        self.queue.write_buffer(&slot.task, 0, bytemuck::cast_slice(&words));
        if !ray_batch.is_empty() {
            self.queue.write_buffer(&slot.ray_batch, 0, bytemuck::cast_slice(&ray_batch));
        }
        self.queue.write_buffer(&slot.params, 0, bytemuck::bytes_of(&params));
        let (submission, state) = Dispatch {
            label: "coray-gpu batch",
            pipeline: &self.pipeline,
            bind: &slot.bind,
            invocations: rays as usize,
            results: &slot.results,
            readback: &slot.readback,
            bytes: (16 * rays).max(16),
        }
        .submit(&self.device, &self.queue);
        self.pending.push_back(Pending {
            id,
            slot: slot_index,
            rays: rays as usize,
            words,
            tests,
            started: Instant::now(),
            state,
            submission,
        });
        Ok(())
    }

    fn poll(&mut self) -> Result<Option<Completed>, CoprocError> {
        let _ = self.device.poll(wgpu::PollType::Poll);
        match self.pending.front() {
            Some(p) if p.state.load(Ordering::Acquire) != 0 => {
                let p = self.pending.pop_front().expect("front exists");
                self.finish(p).map(Some)
            }
            _ => Ok(None),
        }
    }

    fn wait(&mut self) -> Result<Completed, CoprocError> {
        let Some(p) = self.pending.pop_front() else {
            return Err(CoprocError::Idle { backend: self.name() });
        };
        if let Err(e) = self
            .device
            .poll(wgpu::PollType::Wait { submission_index: Some(p.submission.clone()), timeout: None })
        {
            self.free.push(p.slot);
            let reported = self.errors.lock().ok().and_then(|mut g| g.take()).unwrap_or_default();
            return Err(CoprocError::Failed {
                backend: self.name(),
                task: p.id,
                message: format!("waiting for the GPU: {e} {reported}"),
            });
        }
        self.finish(p)
    }

    /// Uploads the triangles into device memory (one buffer, every mesh after the last),
    /// unless they would not fit one binding; the slots' bind groups are made again.
    fn hold(&mut self, held: coray_coproc::protocol::Held) -> bool {
        if !self.pending.is_empty() {
            return false;
        }
        let floats = held.bytes() / 4;
        if 4 * floats.max(4) > self.max_binding || floats > u32::MAX as u64 {
            return false;
        }
        let mut all: Vec<f32> = Vec::with_capacity(floats as usize);
        let mut base: Vec<u32> = Vec::with_capacity(held.len());
        for m in 0..held.len() as u32 {
            base.push(all.len() as u32);
            all.extend_from_slice(held.mesh(m).unwrap_or(&[]));
        }
        all.resize(all.len().max(4), 0.0);
        base.resize(base.len().max(4), 0);
        use wgpu::util::DeviceExt;
        let mk = |label, contents: &[u8]| {
            self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE,
            })
        };
        self.held_tris = mk("coray-gpu held", bytemuck::cast_slice(&all));
        self.held_base = mk("coray-gpu held bases", bytemuck::cast_slice(&base));
        self.held = Some(held);
        // Bind groups name the held buffers: make each slot again when next used.
        self.slots = vec![None, None];
        true
    }

    fn held(&self) -> Option<&coray_coproc::protocol::Held> {
        self.held.as_ref()
    }

    fn in_flight(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dispatch_covers_every_invocation() {
        for n in [0usize, 1, 63, 64, 65, 65535 * 64, 65535 * 64 + 1, 10_000_000] {
            let (gx, gy, stride) = dispatch_size(n);
            assert!(gx <= 65535 && gy >= 1 && stride == gx * WORKGROUP);
            assert!((gx as u64) * (gy as u64) * WORKGROUP as u64 >= n as u64, "{n}");
        }
    }
}
