//! `meshconv`'s pipeline: an imported model becomes an `.object` file plus one blob per mesh.

use crate::build::{build_mesh_grid, clean_mesh, BuiltMesh, CleanMesh, GridStats};
use crate::bvh::{MeshBvh, Width};
use coray_formats::blob::{write_blob, MeshBlob};
use coray_formats::import::ImportedModel;
use coray_formats::object::{write_object, Material, MeshDef, MeshInstanceDef, ObjectDef, TextureDef};
use coray_formats::{Error, Result};
use std::path::Path;

/// Options for the conversion.
#[derive(Clone, Copy, Debug)]
pub struct ConvertOptions {
    /// Target triangles per voxel for the subdivision formula (the thesis's default, 10).
    pub target: f64,
    /// A fixed subdivision for every mesh instead of the formula.
    pub grid: Option<[u32; 3]>,
    /// Also build each mesh's BVH and store it next to its blob (`<stem>-<mesh>.bvh`), so that
    /// scenes load it with a memory map instead of building it.
    pub bvh: bool,
    /// The form those BVHs are stored in (`coray bvh --indexed --quantised`).
    pub form: MeshForm,
}

/// The form of a stored mesh BVH beyond what a build makes: smaller, for slower rays, the same
/// hits bit for bit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MeshForm {
    /// Indexed leaves ([`crate::bvh::leaves`]).
    pub indexed: bool,
    /// Quantised 8-wide nodes ([`MeshBvh::quant8`]).
    pub quantised: bool,
}

impl MeshForm {
    /// Whether `bvh` has (at least) this form (a 4-wide tree has no quantised one).
    pub fn fits(&self, bvh: &MeshBvh) -> bool {
        let quantised = bvh.is_quantised() || bvh.width != crate::bvh::Width::W8;
        (bvh.leaves.is_indexed() || !self.indexed) && (quantised || !self.quantised)
    }

    /// `bvh`, built from `blob`, in this form (`path`: its file, for errors).
    pub fn apply(&self, bvh: MeshBvh, blob: &MeshBlob, path: &Path) -> Result<MeshBvh> {
        let bvh = if self.indexed {
            bvh.indexed_from_blob(blob)
                .map_err(|e| Error::in_file(path, format!("indexing the leaves: {e}")))?
        } else {
            bvh
        };
        Ok(if self.quantised { bvh.quantised() } else { bvh })
    }
}

impl Default for ConvertOptions {
    fn default() -> Self {
        ConvertOptions { target: 10.0, grid: None, bvh: true, form: MeshForm::default() }
    }
}

/// What the conversion did to one mesh.
#[derive(Clone, Debug)]
pub struct ConvertedMesh {
    pub name: String,
    pub blob_file: String,
    pub stats: GridStats,
}

fn sanitize(s: &str) -> String {
    let t: String = s
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' })
        .collect();
    if t.is_empty() {
        "mesh".into()
    } else {
        t
    }
}

/// Converts `model` into `out` (an `.object` path) and blobs beside it named
/// `<stem>-<mesh>.blob`. `review` sees each built mesh and may ask for another subdivision
/// (`Some(dims)`), as `--interactive` does; `None` accepts it.
pub fn convert_model(
    model: &ImportedModel,
    out: &Path,
    opts: ConvertOptions,
    review: &mut dyn FnMut(&str, &BuiltMesh) -> Option<[u32; 3]>,
) -> Result<Vec<ConvertedMesh>> {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "object".into());
    let dir = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut obj = ObjectDef { name: stem.clone(), ..Default::default() };
    let mut mat_names = std::collections::HashMap::new();
    // Textures are written beside the object, named by their content (`tex-<crc>-<len>.<ext>`):
    // one image that several objects use is one file, which a scene decodes once.
    for m in &model.materials {
        let name = format!("{stem}:{}", m.name);
        mat_names.insert(m.name.clone(), name.clone());
        let texture = match model.textures.iter().find(|(n, _)| n == &m.name) {
            Some((_, t)) => {
                let file = format!("tex-{:08x}-{}.{}", crc32fast::hash(&t.bytes), t.bytes.len(), t.extension);
                let path = dir.join(&file);
                let same = std::fs::read(&path).is_ok_and(|b| b[..] == t.bytes[..]);
                if !same {
                    coray_formats::atomic::write_bytes_atomic(&path, &t.bytes)?;
                }
                Some(TextureDef { path, source: file })
            }
            None => m.texture.clone(),
        };
        obj.materials.push(Material { name, texture, ..m.clone() });
    }
    let mut report = Vec::new();
    let mut used_blobs = std::collections::HashSet::new();
    for mesh in &model.meshes {
        // Texture coordinates are kept only where the mesh's material has a texture to sample.
        let textured = mesh
            .material
            .as_ref()
            .and_then(|m| mat_names.get(m))
            .is_some_and(|name| obj.materials.iter().any(|om| &om.name == name && om.texture.is_some()));
        let texcoords = mesh.texcoords.as_deref().filter(|_| textured);
        let clean: CleanMesh =
            clean_mesh(&mesh.positions, mesh.normals.as_deref(), texcoords, &mesh.triangles);
        let mut built = build_mesh_grid(&clean, opts.target, opts.grid);
        while let Some(d) = review(&mesh.name, &built) {
            built = build_mesh_grid(&clean, opts.target, Some(d));
        }
        let mut blob_file = format!("{stem}-{}.blob", sanitize(&mesh.name));
        let mut n = 2;
        while !used_blobs.insert(blob_file.clone()) {
            blob_file = format!("{stem}-{}.{n}.blob", sanitize(&mesh.name));
            n += 1;
        }
        if built.blob.positions.len() > u32::MAX as usize {
            return Err(Error::in_file(
                out,
                format!("mesh \"{}\" needs more than 2^32 stored vertices; use a coarser grid", mesh.name),
            ));
        }
        write_blob(&dir.join(&blob_file), &built.blob)?;
        let bvh_src = if opts.bvh {
            let src = format!("{}.bvh", blob_file.strip_suffix(".blob").unwrap_or(&blob_file));
            let blob = MeshBlob::open(&dir.join(&blob_file), Some(built.blob.positions.len() as u32))?;
            let path = dir.join(&src);
            opts.form
                .apply(MeshBvh::build_from_blob(&blob, Width::best()), &blob, &path)?
                .save(&path, &blob)?;
            Some(src)
        } else {
            None
        };
        let name = format!("{stem}:{}", mesh.name);
        obj.meshes.push(MeshDef {
            name: name.clone(),
            blob_src: blob_file.clone(),
            blob_path: dir.join(&blob_file),
            vertices: built.blob.positions.len() as u32,
            bvh_path: bvh_src.as_ref().map(|b| dir.join(b)),
            bvh_src,
            aabb: built.bounds,
            sphere: Some(built.sphere),
            grid: built.grid.clone(),
            stats_comment: Some(built.stats.comment()),
        });
        obj.instances.push(MeshInstanceDef {
            mesh: name.clone(),
            material: mesh.material.as_ref().and_then(|m| mat_names.get(m).cloned()),
        });
        report.push(ConvertedMesh { name, blob_file, stats: built.stats });
    }
    write_object(out, &obj)?;
    Ok(report)
}

/// What [`store_bvhs`] did to one mesh.
#[derive(Clone, Debug)]
pub struct StoredBvh {
    pub mesh: String,
    pub file: String,
    /// Whether a stored tree that matched its blob was already there (then nothing was built).
    pub kept: bool,
}

/// Builds and stores the BVH of every mesh of an existing object (converted without them, or
/// whose stored trees no longer match their blobs), next to each blob as meshconv names them,
/// and rewrites the object file to name them where it did not. A stored tree that loads and
/// matches its blob is kept as it is unless `rebuild`, or `form` asks for more than it has
/// (then it is put in that form and stored again, not rebuilt).
pub fn store_bvhs(object: &Path, rebuild: bool, form: MeshForm) -> Result<Vec<StoredBvh>> {
    let mut obj = coray_formats::object::read_object(object)?;
    let dir = object.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let width = Width::best();
    let mut report = Vec::new();
    let mut renamed = false;
    for m in &mut obj.meshes {
        renamed |= m.bvh_src.is_none();
        let blob = MeshBlob::open(&m.blob_path, Some(m.vertices))?;
        let stem = m.blob_src.strip_suffix(".blob").unwrap_or(&m.blob_src);
        let src = m.bvh_src.clone().unwrap_or_else(|| format!("{stem}.bvh"));
        let path = dir.join(&src);
        // A tree kept must load: fit its blob and be of this version.
        let stored = if rebuild { None } else { MeshBvh::load(&path, &blob, width).ok() };
        let kept = stored.as_ref().is_some_and(|b| form.fits(b));
        match stored {
            _ if kept => {}
            Some(b) => form.apply(b, &blob, &path)?.save(&path, &blob)?,
            None => form.apply(MeshBvh::build_from_blob(&blob, width), &blob, &path)?.save(&path, &blob)?,
        }
        m.bvh_path = Some(path);
        m.bvh_src = Some(src.clone());
        report.push(StoredBvh { mesh: m.name.clone(), file: src, kept });
    }
    // Rewritten only when it did not name every tree (the grid statistics comment meshconv
    // wrote is not read back, so a rewritten file lacks it).
    if renamed {
        write_object(object, &obj)?;
    }
    Ok(report)
}
