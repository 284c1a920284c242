//! What the deferred tracer did and measured: the thesis's table 3, tasks, host phases.

use coray_coproc::protocol::Program;
use coray_coproc::BatchCycles;

/// One batch as sent (after any split to fit the buffer). A render records hundreds of
/// thousands, so the rarely present cycle counts are boxed (24 bytes a record, not 64).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BatchRecord {
    pub program: Program,
    pub wave: u32,
    pub rays: u32,
    pub tris: u32,
    /// Its clock cycles by phase, from a cycle-accurate co-processor (the RTL simulation).
    pub cycles: Option<Box<BatchCycles>>,
}

/// One task as sent and returned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskRecord {
    pub program: Program,
    pub batches: u32,
    pub rays: u32,
    pub tris: u32,
    pub bytes_in: u64,
    pub bytes_out: u64,
    pub tests: u64,
    pub busy_seconds: f64,
    /// Clock cycles from start to done and by phase, from a cycle-accurate co-processor.
    pub cycles: Option<(u64, BatchCycles)>,
}

/// What the deferred tracer did: the thesis's table 3 and more.
#[derive(Clone, Debug, Default)]
pub struct DeferredStats {
    pub batches: Vec<BatchRecord>,
    pub tasks: Vec<TaskRecord>,
    /// Waves per program (the most over passes).
    pub waves: [u32; 2],
    /// Distinct (mesh, voxel) batches of primary rays before any split, summed over passes and waves.
    pub primary_voxels: u64,
    /// Host time walking rays, building and decoding tasks, and waiting for the co-processor.
    pub host_seconds: f64,
    pub wait_seconds: f64,
    /// Mesh voxels and scene voxels the host walked through.
    pub mesh_voxels: u64,
    pub scene_voxels: u64,
    /// Largest batch in bytes (control word, rays, triangles), before any split.
    pub largest_batch_bytes: u64,
    /// Bytes of triangles the co-processor held for the tasks (0: every task carried its
    /// batches' triangles).
    pub held_bytes: u64,
    /// The batch unit: `"voxel"`, or `"treelet"` where the scene's meshes are cut into treelets.
    pub unit: &'static str,
    /// Host threads (lanes) that traced bands at once; the host and wait times are their sums.
    pub lanes: u32,
    /// Where the host time went (summed over lanes like `host_seconds`).
    pub host_phases: HostPhases,
}

/// The host's time by step of a wave, in seconds (the parts of
/// [`DeferredStats::host_seconds`]; what is left is bookkeeping between them).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HostPhases {
    /// Walking rays to the voxel they wait on next (with the first wave's ray setup), merging
    /// the answers of the last wave into them.
    pub walk: f64,
    /// Sorting a wave's requests by (mesh, voxel).
    pub sort: f64,
    /// Cutting batches and packing them into tasks.
    pub plan: f64,
    /// Encoding tasks (copying rays and triangles into the buffers).
    pub encode: f64,
    /// Taking in the answers of returned tasks.
    pub merge: f64,
}

impl HostPhases {
    /// The steps as `(key, label, seconds)`, in the order the tables and the JSON give them.
    pub fn steps(&self) -> [(&'static str, &'static str, f64); 5] {
        [
            ("walk", "walking rays, merging answers", self.walk),
            ("sort", "sorting requests", self.sort),
            ("plan", "cutting batches, planning tasks", self.plan),
            ("encode", "encoding tasks", self.encode),
            ("merge", "taking in results", self.merge),
        ]
    }

    fn add(&mut self, o: &HostPhases) {
        self.walk += o.walk;
        self.sort += o.sort;
        self.plan += o.plan;
        self.encode += o.encode;
        self.merge += o.merge;
    }
}

impl DeferredStats {
    /// Adds another lane's statistics (its batches and tasks after these).
    pub fn absorb(&mut self, o: DeferredStats) {
        if self.batches.is_empty() {
            self.batches = o.batches;
        } else {
            self.batches.extend(o.batches);
        }
        self.tasks.extend(o.tasks);
        for k in 0..2 {
            self.waves[k] = self.waves[k].max(o.waves[k]);
        }
        self.primary_voxels += o.primary_voxels;
        self.host_seconds += o.host_seconds;
        self.wait_seconds += o.wait_seconds;
        self.mesh_voxels += o.mesh_voxels;
        self.scene_voxels += o.scene_voxels;
        self.largest_batch_bytes = self.largest_batch_bytes.max(o.largest_batch_bytes);
        self.held_bytes = self.held_bytes.max(o.held_bytes);
        if self.unit.is_empty() {
            self.unit = o.unit;
        }
        self.lanes += o.lanes;
        self.host_phases.add(&o.host_phases);
    }
}
