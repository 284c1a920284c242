//! Every GPU-visible layout, defined once, here: the structs the host writes into (or reads
//! from) device buffers, and the constants the shaders share with the host.
//!
//! The structs are `#[repr(C)]` + [`bytemuck::Pod`], their sizes asserted at compile time.
//! The shaders declare the same structs under the same names with the same members (WGSL has
//! no way to include Rust); a test compiles each shader with naga and fails where a member's
//! name, offset or size, or a struct's size, differs from the Rust one here.
//!
//! The constants are not written in WGSL at all: [`wgsl_prelude`] generates their declarations
//! from the Rust values (the wire protocol's from `coray_coproc::protocol`, the edge tolerance
//! from `coray_geom`, the control word's and the ray bundle's field indices from the
//! protocol's `BatchHeader` and `WireRay`), and the pipelines are built from that prelude, the shared
//! triangle test (`mt.wgsl`) and the kernel, in that order ([`batch_source`], [`device_source`]).

use crate::Binding;
use coray_coproc::protocol::{self, BatchHeader, Program, WireRay};
use std::mem::{offset_of, size_of};

/// The batch kernel's uniform block (`BatchParams` in `batch.wgsl`): 8 words, 32 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BatchParams {
    /// Real rays in the task (invocations past them return at once).
    pub total_rays: u32,
    /// [`Program`] as a number: 0 closest hit, 1 any hit.
    pub program: u32,
    /// Rays per bundle of the task.
    pub rays_per_bundle: u32,
    /// Invocations per row of workgroups (rows of at most 65535 workgroups of [`WORKGROUP`]).
    pub row_stride: u32,
    /// 1 where the task's triangles are the held ones (protocol version 2).
    pub held: u32,
    pub pad0: u32,
    pub pad1: u32,
    pub pad2: u32,
}
const _: () = assert!(size_of::<BatchParams>() == 32);

// The batch kernel reads a task's control words and ray bundles as words, at the field indices
// of the protocol's `BatchHeader` (field `k` is word `k` of the control word) and `WireRay`
// (field `k` of ray `i` of a bundle of `n` rays is word `k * n + i` of the bundle); both are
// `#[repr(C)]`, and a test reads built tasks at these indices against the protocol's decoder.
const _: () = assert!(size_of::<BatchHeader>() == 4 * protocol::BATCH_WORDS);
const _: () = assert!(size_of::<WireRay>() == 4 * protocol::RAY_WORDS);

/// A uniform grid of device mode (`GpuGrid` in `device.wgsl`): 7 vec4, 112 bytes. Entry 0 of
/// the grid buffer is the scene grid, entry `1 + m` mesh `m`'s grid.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuGrid {
    /// xyz: the grid box's minimum (for voxel coordinates).
    pub bmin: [f32; 4],
    /// xyz: the clip box's minimum and maximum.
    pub cmin: [f32; 4],
    pub cmax: [f32; 4],
    /// xyz: the cell size and its reciprocal.
    pub cell: [f32; 4],
    pub inv_cell: [f32; 4],
    /// xyz: the resolution; w: the mesh's first cell in the mesh cell buffer.
    pub dims: [u32; 4],
    /// x: the mesh's first stored triangle.
    pub base: [u32; 4],
}
const _: () = assert!(size_of::<GpuGrid>() == 112);

/// An instance of device mode (`GpuInstance` in `device.wgsl`): 7 vec4, 112 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuInstance {
    /// The rows of `object_from_world`.
    pub m0: [f32; 4],
    pub m1: [f32; 4],
    pub m2: [f32; 4],
    /// xyz: the world box's minimum; w: the mesh index (its bits).
    pub wmin: [f32; 4],
    pub wmax: [f32; 4],
    /// xyz: the scene voxel range, low and high; `rlo` w: 1 if the instance is in the grid.
    pub rlo: [u32; 4],
    pub rhi: [u32; 4],
}
const _: () = assert!(size_of::<GpuInstance>() == 112);

/// The pinhole camera device mode makes its primary rays from (`GpuCamera` in `device.wgsl`):
/// 20 words, 80 bytes. The ray through sub-sample `(sx, sy)` of pixel `(px, py)` of an image
/// `width x height` with `n = samples_per_side` starts at the camera's origin and has the
/// direction `world_from_camera` applied to `((2 fx - 1) tan_half aspect, (1 - 2 fy) tan_half,
/// -1)`, with `fx = (px + (sx + 0.5) / n) / width`, `fy = (py + (sy + 0.5) / n) / height`, over
/// `[near, inf]`; sample `i` of the image is sub-sample `i mod n^2` (row by row) of pixel
/// `i / n^2` (row by row).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuCamera {
    /// The top three rows of `world_from_camera`.
    pub world_from_camera: [[f32; 4]; 3],
    /// `tan(fov / 2)`.
    pub tan_half: f32,
    /// `width / height`.
    pub aspect: f32,
    pub near: f32,
    pub pad0: f32,
    pub width: u32,
    pub height: u32,
    pub samples_per_side: u32,
    pub pad1: u32,
}
const _: () = assert!(size_of::<GpuCamera>() == 80);

impl GpuCamera {
    /// The camera of an image of `width x height` pixels, `samples_per_side`² samples each.
    pub fn new(
        world_from_camera: &coray_geom::Transform,
        [width, height]: [u32; 2],
        samples_per_side: u32,
        tan_half: f32,
        aspect: f32,
        near: f32,
    ) -> GpuCamera {
        GpuCamera {
            world_from_camera: world_from_camera.rows_f32(),
            tan_half,
            aspect,
            near,
            pad0: 0.0,
            width,
            height,
            samples_per_side,
            pad1: 0,
        }
    }
}

/// Device mode's uniform block (`DeviceParams` in `device.wgsl`): 24 words, 96 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DeviceParams {
    /// For primary rays.
    pub camera: GpuCamera,
    /// Rays in this dispatch.
    pub rays: u32,
    /// Invocations per row of workgroups (rows of at most 65535 workgroups of [`WORKGROUP`]).
    pub row_stride: u32,
    /// The image sample of the dispatch's first primary ray.
    pub first_sample: u32,
    pub pad0: u32,
}
const _: () = assert!(size_of::<DeviceParams>() == 96);

/// A shadow ray for device mode (`GpuRay` in `device.wgsl`): 8 words, 32 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuRay {
    pub origin: [f32; 3],
    pub tmin: f32,
    pub dir: [f32; 3],
    pub tmax: f32,
}
const _: () = assert!(size_of::<GpuRay>() == 32);

/// A hit of device mode (`GpuHit` in `device.wgsl`): 8 words, 32 bytes; `instance` is
/// [`protocol::MISS`] where the ray hit nothing.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub instance: u32,
    /// The triangle's place in its mesh's stored order, and its id.
    pub stored: u32,
    pub prim: u32,
    pub pad0: u32,
    pub pad1: u32,
}
const _: () = assert!(size_of::<GpuHit>() == 32);

/// How the batch kernel binds its buffers, binding 0, 1, ...: the task, each ray's batch, the
/// results, [`BatchParams`], the held triangles and each held mesh's first float.
pub(crate) const BATCH_BINDINGS: [Binding; 6] =
    [Binding::Read, Binding::Read, Binding::ReadWrite, Binding::Uniform, Binding::Read, Binding::Read];

/// How device mode binds its buffers, binding 0, 1, ...: the [`GpuGrid`]s, the
/// [`GpuInstance`]s, the scene grid's cells, the mesh grids' cells, the triangles, their ids,
/// the shadow rays ([`GpuRay`]), the hits ([`GpuHit`]) and [`DeviceParams`].
pub(crate) const DEVICE_BINDINGS: [Binding; 9] = [
    Binding::Read,
    Binding::Read,
    Binding::Read,
    Binding::Read,
    Binding::Read,
    Binding::Read,
    Binding::Read,
    Binding::ReadWrite,
    Binding::Uniform,
];

/// Invocations per workgroup of every kernel (`@workgroup_size(WORKGROUP)`).
pub const WORKGROUP: u32 = 64;

/// A constant the shaders share with the host.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    U32(u32),
    F32(f32),
}

/// The word index of a field at byte offset `offset`.
const fn word(offset: usize) -> Value {
    Value::U32((offset / 4) as u32)
}

/// Every constant of the prelude: its WGSL name and its value, from the Rust definitions.
pub fn constants() -> Vec<(&'static str, Value)> {
    use Value::{F32, U32};
    vec![
        ("WORKGROUP", U32(WORKGROUP)),
        ("HEADER_WORDS", U32(protocol::HEADER_WORDS as u32)),
        ("BATCH_WORDS", U32(protocol::BATCH_WORDS as u32)),
        ("RAY_WORDS", U32(protocol::RAY_WORDS as u32)),
        ("TRI_WORDS", U32(protocol::TRI_WORDS as u32)),
        ("MISS", U32(protocol::MISS)),
        ("PROGRAM_ANY_HIT", U32(Program::AnyHit as u32)),
        ("EDGE_EPS", F32(coray_geom::EDGE_EPS)),
        ("BATCH_RAY_OFFSET", word(offset_of!(BatchHeader, ray_offset))),
        ("BATCH_TRI_OFFSET", word(offset_of!(BatchHeader, tri_offset))),
        ("BATCH_TRI_COUNT", word(offset_of!(BatchHeader, tri_count))),
        ("BATCH_RESULT_OFFSET", word(offset_of!(BatchHeader, result_offset))),
        ("BATCH_MESH", word(offset_of!(BatchHeader, mesh))),
        ("RAY_ORIGIN", word(offset_of!(WireRay, origin))),
        ("RAY_DIR", word(offset_of!(WireRay, dir))),
        ("RAY_TMIN", word(offset_of!(WireRay, tmin))),
        ("RAY_TMAX", word(offset_of!(WireRay, tmax))),
    ]
}

/// The WGSL declarations of [`constants`], one `const` a line.
pub fn wgsl_prelude() -> String {
    let mut s = String::from("// Generated from the Rust definitions (coray_gpu::layout::constants).\n");
    for (name, value) in constants() {
        let v = match value {
            // Rust prints the shortest decimal that reads back as the same f32.
            Value::F32(x) => format!("f32 = {x:?}f"),
            Value::U32(x) => format!("u32 = {x}u"),
        };
        s.push_str(&format!("const {name}: {v};\n"));
    }
    s
}

/// The shared triangle test of both kernels.
pub const MT_WGSL: &str = include_str!("mt.wgsl");
/// The batch kernel as written (without the prelude and the triangle test).
pub const BATCH_WGSL: &str = include_str!("batch.wgsl");
/// Device mode's kernels as written (without the prelude and the triangle test).
pub const DEVICE_WGSL: &str = include_str!("device.wgsl");

fn compose(kernel: &str) -> String {
    [wgsl_prelude().as_str(), MT_WGSL, kernel].concat()
}

/// The batch kernel's whole source, as its pipeline is built from it.
pub fn batch_source() -> String {
    compose(BATCH_WGSL)
}

/// Device mode's whole source, as its pipelines are built from it.
pub fn device_source() -> String {
    compose(DEVICE_WGSL)
}

#[cfg(test)]
mod tests {
    use super::*;
    use coray_coproc::protocol::{Bundles, TaskBuilder, TaskView};

    /// A Rust struct's name, size and members `(name, offset, size)`. The pattern makes the
    /// compiler refuse a list that leaves a field out.
    macro_rules! rust_layout {
        ($t:ident { $($f:ident),* $(,)? }) => {{
            let z = <$t as bytemuck::Zeroable>::zeroed();
            let $t { $($f: _),* } = z;
            (
                stringify!($t),
                size_of::<$t>() as u32,
                vec![$((stringify!($f).to_string(), offset_of!($t, $f) as u32, std::mem::size_of_val(&z.$f) as u32)),*],
            )
        }};
    }

    /// Members `(name, offset, size)` in bytes.
    type Members = Vec<(String, u32, u32)>;
    /// A struct's name, size and members.
    type Layout = (&'static str, u32, Members);

    fn rust_layouts() -> Vec<Layout> {
        vec![
            rust_layout!(BatchParams {
                total_rays,
                program,
                rays_per_bundle,
                row_stride,
                held,
                pad0,
                pad1,
                pad2
            }),
            rust_layout!(GpuGrid { bmin, cmin, cmax, cell, inv_cell, dims, base }),
            rust_layout!(GpuInstance { m0, m1, m2, wmin, wmax, rlo, rhi }),
            rust_layout!(GpuCamera {
                world_from_camera,
                tan_half,
                aspect,
                near,
                pad0,
                width,
                height,
                samples_per_side,
                pad1
            }),
            rust_layout!(DeviceParams { camera, rays, row_stride, first_sample, pad0 }),
            rust_layout!(GpuRay { origin, tmin, dir, tmax }),
            rust_layout!(GpuHit { t, u, v, instance, stored, prim, pad0, pad1 }),
        ]
    }

    /// Parses and validates a shader as wgpu would.
    fn module(name: &str, source: &str) -> naga::Module {
        let module = naga::front::wgsl::parse_str(source)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name} does not validate: {e:?}"));
        module
    }

    /// The struct `name` of `module`: its size and members `(name, offset, size)`.
    fn wgsl_layout(module: &naga::Module, name: &str) -> Option<(u32, Members)> {
        let (_, ty) = module.types.iter().find(|(_, t)| t.name.as_deref() == Some(name))?;
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            panic!("{name} is not a struct in WGSL");
        };
        let members = members
            .iter()
            .map(|m| {
                let size = module.types[m.ty].inner.size(module.to_ctx());
                (m.name.clone().unwrap_or_default(), m.offset, size)
            })
            .collect();
        Some((*span, members))
    }

    /// Each GPU-visible struct is declared in the shader that uses it with the Rust struct's
    /// members, offsets and sizes, and each struct the shaders declare under a Rust struct's
    /// name is the same.
    #[test]
    fn wgsl_structs_match_the_rust_ones() {
        let shaders =
            [("batch", module("batch", &batch_source())), ("device", module("device", &device_source()))];
        for (name, size, members) in rust_layouts() {
            let found: Vec<_> =
                shaders.iter().filter_map(|(s, m)| wgsl_layout(m, name).map(|l| (*s, l))).collect();
            assert!(!found.is_empty(), "{name} is declared in no shader");
            for (shader, (span, wgsl)) in found {
                assert_eq!(
                    wgsl, members,
                    "{name} in {shader}.wgsl: WGSL members (name, offset, size) on the left, Rust's on the right"
                );
                assert_eq!(span, size, "{name} in {shader}.wgsl: WGSL size {span}, Rust size {size}");
            }
        }
    }

    /// Each shader's buffers are bound in group 0 at bindings 0, 1, ... as the Rust side makes
    /// the bind group layout.
    #[test]
    fn wgsl_bindings_match_the_rust_ones() {
        for (shader, source, rust) in [
            ("batch", batch_source(), &BATCH_BINDINGS[..]),
            ("device", device_source(), &DEVICE_BINDINGS[..]),
        ] {
            let m = module(shader, &source);
            let mut wgsl: Vec<(u32, Binding)> = m
                .global_variables
                .iter()
                .filter_map(|(_, g)| {
                    let b = g.binding.as_ref()?;
                    assert_eq!(b.group, 0, "{shader}: {:?} is not in group 0", g.name);
                    let kind = match g.space {
                        naga::AddressSpace::Uniform => Binding::Uniform,
                        naga::AddressSpace::Storage { access }
                            if access.contains(naga::StorageAccess::STORE) =>
                        {
                            Binding::ReadWrite
                        }
                        naga::AddressSpace::Storage { .. } => Binding::Read,
                        s => panic!("{shader}: {:?} is bound in {s:?}", g.name),
                    };
                    Some((b.binding, kind))
                })
                .collect();
            wgsl.sort_by_key(|b| b.0);
            let rust: Vec<(u32, Binding)> = rust.iter().enumerate().map(|(i, &b)| (i as u32, b)).collect();
            assert_eq!(wgsl, rust, "{shader}: WGSL bindings on the left, Rust's on the right");
        }
    }

    /// The shaders see every prelude constant with the Rust value, to the bit.
    #[test]
    fn wgsl_constants_have_the_rust_values() {
        for (shader, source) in [("batch", batch_source()), ("device", device_source())] {
            let m = module(shader, &source);
            for (name, value) in constants() {
                let (_, c) = m
                    .constants
                    .iter()
                    .find(|(_, c)| c.name.as_deref() == Some(name))
                    .unwrap_or_else(|| panic!("{shader}: no constant {name}"));
                let got = match m.global_expressions[c.init] {
                    naga::Expression::Literal(naga::Literal::U32(x)) => Value::U32(x),
                    naga::Expression::Literal(naga::Literal::F32(x)) => Value::F32(x),
                    ref e => panic!("{shader}: {name} is {e:?}"),
                };
                let same = match (got, value) {
                    (Value::F32(a), Value::F32(b)) => a.to_bits() == b.to_bits(),
                    (a, b) => a == b,
                };
                assert!(same, "{shader}: {name} is {got:?} in WGSL, {value:?} in Rust");
            }
        }
    }

    /// The control words and ray bundles of built tasks, read at the prelude's field indices,
    /// are what the protocol's decoder reads.
    #[test]
    fn task_offsets_read_what_the_protocol_decodes() {
        let index = |name: &str| match constants().into_iter().find(|c| c.0 == name) {
            Some((_, Value::U32(k))) => k as usize,
            c => panic!("{name}: {c:?}"),
        };
        let rb = 4usize;
        // Triangle bundles of 4, so that no two fields of the control words are equal throughout.
        let mut t = TaskBuilder::new(Program::ClosestHit, Bundles { rays: rb as u32, tris: 4 });
        let mut x = 0.0f32;
        let mut next = || {
            x += 1.0;
            x
        };
        for (nr, nt) in [(3, 2), (9, 1), (1, 5)] {
            let rays = (0..nr)
                .map(|_| WireRay {
                    origin: [next(), next(), next()],
                    dir: [next(), next(), next()],
                    tmin: next(),
                    tmax: next(),
                })
                .collect();
            let tris = (0..nt).map(|_| [next(); 9]).collect();
            t.push(rays, tris);
        }
        let (held, held_words) = t.encode_held(1);
        for (words, held) in [(t.encode(), None), (held_words, Some(&held))] {
            let view = TaskView::parse_held(&words, held).unwrap();
            assert_eq!(view.batch_count, 3);
            for b in 0..view.batch_count {
                let h = view.batch(b);
                let control =
                    |name| words[protocol::HEADER_WORDS + protocol::BATCH_WORDS * b as usize + index(name)];
                let read = [
                    control("BATCH_RAY_OFFSET"),
                    control("BATCH_TRI_OFFSET"),
                    control("BATCH_TRI_COUNT"),
                    control("BATCH_RESULT_OFFSET"),
                    control("BATCH_MESH"),
                ];
                let want = [h.ray_offset, h.tri_offset, h.tri_count, h.result_offset, h.mesh];
                assert_eq!(read, want, "batch {b} (held: {})", held.is_some());
                for i in 0..h.ray_count as usize {
                    let bundle = h.ray_offset as usize + (i / rb) * rb * protocol::RAY_WORDS;
                    let field = |name, k| f32::from_bits(words[bundle + (index(name) + k) * rb + i % rb]);
                    let vec = |name| [field(name, 0), field(name, 1), field(name, 2)];
                    let r = WireRay {
                        origin: vec("RAY_ORIGIN"),
                        dir: vec("RAY_DIR"),
                        tmin: field("RAY_TMIN", 0),
                        tmax: field("RAY_TMAX", 0),
                    };
                    assert_eq!(r, view.ray(&h, i), "batch {b} ray {i}");
                }
            }
        }
    }
}
