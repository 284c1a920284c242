//! The object definition (thesis appendix C.3): materials, meshes with their stored grids, and
//! mesh instances.

use crate::xml::{self, Xml};
use crate::Result;
use coray_geom::{Aabb, Vec3};
use roxmltree::Node;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The largest mesh grid side and voxel count the reader accepts.
pub const MAX_MESH_GRID_SIDE: u32 = 4096;
pub const MAX_MESH_GRID_VOXELS: u64 = 1 << 26;

/// A material. `shininess` (the specular exponent) is an addition to the thesis's format,
/// written as `<shininess exponent="..">`; files without it get [`Material::DEFAULT_SHININESS`].
/// `texture` (version 2) is a base colour image that multiplies the ambient and diffuse
/// colours at each hit's texture coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    pub ambient: Vec3,
    pub diffuse: Vec3,
    pub specular: Vec3,
    pub emission: Vec3,
    pub shininess: f32,
    pub texture: Option<TextureDef>,
}

/// `<texture src>` in a material: an image file (PNG, JPEG, TGA or EXR), `source` as written,
/// `path` resolved relative to the object file.
#[derive(Clone, Debug, PartialEq)]
pub struct TextureDef {
    pub source: String,
    pub path: PathBuf,
}

/// The object format's version: 1 is the thesis's, 2 adds material textures. A file without
/// `version` is version 1.
pub const OBJECT_VERSION: u32 = 2;

impl Material {
    pub const DEFAULT_SHININESS: f32 = 32.0;

    /// A plain grey material.
    pub fn default_named(name: &str) -> Material {
        Material {
            name: name.into(),
            ambient: Vec3::splat(0.2),
            diffuse: Vec3::splat(0.8),
            specular: Vec3::ZERO,
            emission: Vec3::ZERO,
            shininess: Material::DEFAULT_SHININESS,
            texture: None,
        }
    }
}

/// One voxel of a stored mesh grid: the first vertex of its triangles in the blob and the
/// number of vertices (three per triangle).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GridCell {
    pub first: u32,
    pub count: u32,
}

/// A mesh grid as stored: resolution and one cell per voxel, `x` fastest
/// (`index = i + I * (j + J * k)`).
#[derive(Clone, Debug, PartialEq)]
pub struct GridDef {
    pub dims: [u32; 3],
    pub cells: Vec<GridCell>,
}

/// A `<mesh type="grid">`.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshDef {
    pub name: String,
    /// The blob as written in the file, and resolved relative to the object file.
    pub blob_src: String,
    pub blob_path: PathBuf,
    /// Vertices in the blob (three per stored triangle, duplicates across voxels included).
    pub vertices: u32,
    /// The stored BVH (`<bvh src>`, ours): as written, and resolved relative to the object file.
    pub bvh_src: Option<String>,
    pub bvh_path: Option<PathBuf>,
    /// The bounding box; the grid spans exactly this box.
    pub aabb: Aabb,
    /// The bounding sphere (centre, radius), if given.
    pub sphere: Option<(Vec3, f32)>,
    pub grid: GridDef,
    /// The statistics comment meshconv writes (not read back).
    pub stats_comment: Option<String>,
}

/// `<instance mesh material>` inside an object.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshInstanceDef {
    pub mesh: String,
    pub material: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Default)]
pub struct ObjectDef {
    pub name: String,
    pub materials: Vec<Material>,
    pub meshes: Vec<MeshDef>,
    pub instances: Vec<MeshInstanceDef>,
}

/// Reads an object file.
pub fn read_object(path: &Path) -> Result<ObjectDef> {
    xml::read(path, parse_object)
}

/// Parses object XML; `path` names the file in errors and anchors relative paths.
pub fn parse_object(path: &Path, text: &str) -> Result<ObjectDef> {
    xml::with_root(path, text, "object", &["name", "version"], |x, root| {
        let version = x.version(root, OBJECT_VERSION)?;
        let mut obj =
            ObjectDef { name: root.attribute("name").unwrap_or("").to_string(), ..Default::default() };
        for e in x.elements(root)? {
            match e.tag_name().name() {
                "material" => {
                    let m = parse_material(&x, e, version)?;
                    if obj.materials.iter().any(|o| o.name == m.name) {
                        return Err(x.err(e, format!("material \"{}\" is defined twice", m.name)));
                    }
                    obj.materials.push(m);
                }
                "mesh" => {
                    let m = parse_mesh(&x, e)?;
                    if obj.meshes.iter().any(|o| o.name == m.name) {
                        return Err(x.err(e, format!("mesh \"{}\" is defined twice", m.name)));
                    }
                    obj.meshes.push(m);
                }
                "instance" => {
                    x.check_attrs(e, &["mesh", "material"])?;
                    let mesh = x.attr(e, "mesh")?;
                    if !obj.meshes.iter().any(|m| m.name == mesh) {
                        return Err(x.err(
                            e,
                            format!("instance of mesh \"{mesh}\", but no <mesh> before it has that name"),
                        ));
                    }
                    let material = e.attribute("material");
                    if let Some(mat) = material {
                        if !obj.materials.iter().any(|m| m.name == mat) {
                            return Err(x.err(
                                e,
                                format!("instance uses material \"{mat}\", which is not defined before it"),
                            ));
                        }
                    }
                    if let Some(c) = x.elements(e)?.first() {
                        return Err(x.err(*c, "object instances take no transforms (the thesis removed them); place objects in the scene"));
                    }
                    obj.instances
                        .push(MeshInstanceDef { mesh: mesh.into(), material: material.map(Into::into) });
                }
                _ => return Err(x.unknown_element(e, "object", &["material", "mesh", "instance"])),
            }
        }
        Ok(obj)
    })
}

fn parse_material(x: &Xml, e: Node, version: u32) -> Result<Material> {
    x.check_attrs(e, &["name"])?;
    let mut m = Material {
        name: x.attr(e, "name")?.to_string(),
        ambient: Vec3::ZERO,
        diffuse: Vec3::ZERO,
        specular: Vec3::ZERO,
        emission: Vec3::ZERO,
        shininess: Material::DEFAULT_SHININESS,
        texture: None,
    };
    for c in x.elements(e)? {
        match c.tag_name().name() {
            "color" => {
                let (name, v) = x.color(c)?;
                match name {
                    "ambient" => m.ambient = v,
                    "diffuse" => m.diffuse = v,
                    "specular" => m.specular = v,
                    "emission" => m.emission = v,
                    _ => {
                        return Err(x.err(
                            c,
                            format!(
                            "material color name \"{name}\": expected ambient, diffuse, specular or emission"
                        ),
                        ))
                    }
                }
            }
            "shininess" => {
                x.check_attrs(c, &["exponent"])?;
                let s = x.attr_f32(c, "exponent")?;
                if !(0.0..=10000.0).contains(&s) {
                    return Err(x.err(c, "shininess exponent must be from 0 to 10000"));
                }
                m.shininess = s;
            }
            "texture" => {
                if version < 2 {
                    return Err(
                        x.err(c, "<texture> needs <object version=\"2\"> (version 1 has no textures)")
                    );
                }
                if m.texture.is_some() {
                    return Err(x.err(c, "<texture> given twice"));
                }
                x.check_attrs(c, &["src"])?;
                let source = x.attr(c, "src")?;
                m.texture = Some(TextureDef { source: source.into(), path: xml::resolve(x.path, source) });
            }
            _ => return Err(x.unknown_element(c, "material", &["color", "shininess", "texture"])),
        }
    }
    Ok(m)
}

fn parse_mesh(x: &Xml, e: Node) -> Result<MeshDef> {
    x.check_attrs(e, &["name", "type"])?;
    let name = x.attr(e, "name")?.to_string();
    let ty = x.attr(e, "type")?;
    if ty != "grid" {
        return Err(x.err(e, format!("mesh type \"{ty}\": only type=\"grid\" is known")));
    }
    let mut blob = None;
    let mut bvh = None;
    let (mut aabb_origin, mut aabb_extent, mut sph_origin, mut sph_radius) = (None, None, None, None);
    let mut grid = None;
    for c in x.elements(e)? {
        match c.tag_name().name() {
            "blob" => {
                x.check_attrs(c, &["vertices", "src"])?;
                let v = x.attr_u32(c, "vertices")?;
                if v % 3 != 0 {
                    return Err(x.err(
                        c,
                        format!("blob vertices=\"{v}\" is not a multiple of 3 (three per triangle)"),
                    ));
                }
                blob = Some((v, x.attr(c, "src")?.to_string()));
            }
            "bvh" => {
                x.check_attrs(c, &["src"])?;
                if bvh.is_some() {
                    return Err(x.err(c, format!("mesh \"{name}\" has a second <bvh>")));
                }
                bvh = Some(x.attr(c, "src")?.to_string());
            }
            "bounds" => {
                let ty = x.attr(c, "type")?;
                let rel = x.attr(c, "rel")?;
                match (ty, rel) {
                    ("aabb", "origin") | ("aabb", "extent") | ("sphere", "origin") => {
                        x.check_attrs(c, &["type", "rel", "x", "y", "z"])?;
                        let v = x.attr_vec3(c, ["x", "y", "z"])?;
                        match (ty, rel) {
                            ("aabb", "origin") => aabb_origin = Some(v),
                            ("aabb", "extent") => {
                                if v.x < 0.0 || v.y < 0.0 || v.z < 0.0 {
                                    return Err(x.err(c, "aabb extent must not be negative"));
                                }
                                aabb_extent = Some(v)
                            }
                            _ => sph_origin = Some(v),
                        }
                    }
                    ("sphere", "radius") => {
                        x.check_attrs(c, &["type", "rel", "val"])?;
                        sph_radius = Some(x.attr_f32(c, "val")?);
                    }
                    _ => {
                        return Err(x.err(
                            c,
                            format!("bounds type=\"{ty}\" rel=\"{rel}\": expected aabb origin/extent or sphere origin/radius"),
                        ))
                    }
                }
            }
            "grid" => {
                x.check_attrs(c, &["i", "j", "k"])?;
                let dims = x.grid_dims(c, MAX_MESH_GRID_SIDE, MAX_MESH_GRID_VOXELS)?;
                grid = Some((c, dims));
            }
            _ => return Err(x.unknown_element(c, "mesh", &["blob", "bvh", "bounds", "grid"])),
        }
    }
    let (vertices, blob_src) =
        blob.ok_or_else(|| x.err(e, format!("mesh \"{name}\" needs a <blob vertices src>")))?;
    let origin = aabb_origin
        .ok_or_else(|| x.err(e, format!("mesh \"{name}\" needs <bounds type=\"aabb\" rel=\"origin\">")))?;
    let extent = aabb_extent
        .ok_or_else(|| x.err(e, format!("mesh \"{name}\" needs <bounds type=\"aabb\" rel=\"extent\">")))?;
    let sphere = match (sph_origin, sph_radius) {
        (Some(o), Some(r)) => Some((o, r)),
        (None, None) => None,
        _ => return Err(x.err(e, "a bounding sphere needs both rel=\"origin\" and rel=\"radius\"")),
    };
    let (gnode, dims) = grid.ok_or_else(|| x.err(e, format!("mesh \"{name}\" needs a <grid i j k>")))?;
    let cells = parse_cells(x, gnode, dims, vertices)?;
    Ok(MeshDef {
        name,
        blob_path: xml::resolve(x.path, &blob_src),
        blob_src,
        vertices,
        bvh_path: bvh.as_ref().map(|b| xml::resolve(x.path, b)),
        bvh_src: bvh,
        aabb: Aabb::new(origin, origin + extent),
        sphere,
        grid: GridDef { dims, cells },
        stats_comment: None,
    })
}

/// Parses the `( first count )` pairs of a grid element, which may be split by comments.
fn parse_cells(x: &Xml, g: Node, dims: [u32; 3], vertices: u32) -> Result<Vec<GridCell>> {
    let expected = dims[0] as u64 * dims[1] as u64 * dims[2] as u64;
    let mut cells: Vec<GridCell> = Vec::new();
    for child in g.children() {
        if child.is_element() {
            return Err(x.err(child, "<grid> holds only ( first count ) pairs"));
        }
        if !child.is_text() {
            continue;
        }
        let text = child.text().unwrap_or("");
        let base = child.range().start;
        let bytes = text.as_bytes();
        let mut i = 0usize;
        let skip_ws = |i: &mut usize| {
            while *i < bytes.len() && bytes[*i].is_ascii_whitespace() {
                *i += 1;
            }
        };
        loop {
            skip_ws(&mut i);
            if i >= bytes.len() {
                break;
            }
            let start = i;
            if bytes[i] != b'(' {
                return Err(x.err_at(base + i, "expected '(' starting a ( first count ) pair"));
            }
            i += 1;
            let mut nums = [0u32; 2];
            for (n, slot) in nums.iter_mut().enumerate() {
                skip_ws(&mut i);
                let s = i;
                while i < bytes.len() && bytes[i].is_ascii_digit() {
                    i += 1;
                }
                let what = if n == 0 { "first" } else { "count" };
                *slot = text[s..i].parse().map_err(|_| {
                    x.err_at(
                        base + s,
                        format!("expected the whole number '{what}' in a ( first count ) pair"),
                    )
                })?;
            }
            skip_ws(&mut i);
            if i >= bytes.len() || bytes[i] != b')' {
                return Err(
                    x.err_at(base + i.min(bytes.len()), "expected ')' closing a ( first count ) pair")
                );
            }
            i += 1;
            let cell = GridCell { first: nums[0], count: nums[1] };
            if !cell.count.is_multiple_of(3) {
                return Err(x.err_at(
                    base + start,
                    format!("voxel vertex count {} is not a multiple of 3", cell.count),
                ));
            }
            if cell.first as u64 + cell.count as u64 > vertices as u64 {
                return Err(x.err_at(
                    base + start,
                    format!(
                        "voxel ( {} {} ) reaches past the blob's {} vertices",
                        cell.first, cell.count, vertices
                    ),
                ));
            }
            if cells.len() as u64 >= expected {
                return Err(x.err_at(
                    base + start,
                    format!(
                        "more than the {expected} ( first count ) pairs a {}x{}x{} grid has",
                        dims[0], dims[1], dims[2]
                    ),
                ));
            }
            cells.push(cell);
        }
    }
    if cells.len() as u64 != expected {
        return Err(x.err(
            g,
            format!(
                "a {}x{}x{} grid needs {expected} ( first count ) pairs, found {}",
                dims[0],
                dims[1],
                dims[2],
                cells.len()
            ),
        ));
    }
    Ok(cells)
}

pub fn object_to_string(o: &ObjectDef) -> String {
    let mut s = String::with_capacity(1024 + o.meshes.iter().map(|m| m.grid.cells.len() * 20).sum::<usize>());
    // Version 1 where it is enough, so that thesis-era readers still read what they can.
    let version = if o.materials.iter().any(|m| m.texture.is_some()) {
        format!(" version=\"{OBJECT_VERSION}\"")
    } else {
        String::new()
    };
    let _ = writeln!(
        s,
        "<?xml version=\"1.0\"?>\n<object name=\"{}\"{version}>\n  <!-- MATERIALS -->",
        xml::escape(&o.name)
    );
    for m in &o.materials {
        let _ = writeln!(s, "  <material name=\"{}\">", xml::escape(&m.name));
        for (n, c) in [
            ("ambient", m.ambient),
            ("diffuse", m.diffuse),
            ("specular", m.specular),
            ("emission", m.emission),
        ] {
            let _ = writeln!(s, "    <color name=\"{n}\" r=\"{}\" g=\"{}\" b=\"{}\" />", c.x, c.y, c.z);
        }
        let _ = writeln!(s, "    <shininess exponent=\"{}\" />", m.shininess);
        if let Some(t) = &m.texture {
            let _ = writeln!(s, "    <texture src=\"{}\" />", xml::escape(&t.source));
        }
        s.push_str("  </material>\n");
    }
    s.push_str("  <!-- MESHES -->\n");
    for m in &o.meshes {
        let _ = writeln!(s, "  <mesh name=\"{}\" type=\"grid\">", xml::escape(&m.name));
        if let Some(c) = &m.stats_comment {
            let _ = writeln!(s, "    <!-- {} -->", c.replace("--", "- -"));
        }
        let _ = writeln!(s, "    <blob vertices=\"{}\" src=\"{}\" />", m.vertices, xml::escape(&m.blob_src));
        if let Some(b) = &m.bvh_src {
            let _ = writeln!(s, "    <bvh src=\"{}\" />", xml::escape(b));
        }
        let (mn, ex) = (m.aabb.min, m.aabb.extent());
        let _ = writeln!(
            s,
            "    <bounds type=\"aabb\" rel=\"origin\" x=\"{}\" y=\"{}\" z=\"{}\" />",
            mn.x, mn.y, mn.z
        );
        let _ = writeln!(
            s,
            "    <bounds type=\"aabb\" rel=\"extent\" x=\"{}\" y=\"{}\" z=\"{}\" />",
            ex.x, ex.y, ex.z
        );
        if let Some((c, r)) = m.sphere {
            let _ = writeln!(
                s,
                "    <bounds type=\"sphere\" rel=\"origin\" x=\"{}\" y=\"{}\" z=\"{}\" />",
                c.x, c.y, c.z
            );
            let _ = writeln!(s, "    <bounds type=\"sphere\" rel=\"radius\" val=\"{r}\" />");
        }
        let d = m.grid.dims;
        let _ = writeln!(s, "    <grid i=\"{}\" j=\"{}\" k=\"{}\">", d[0], d[1], d[2]);
        for row in m.grid.cells.chunks(6) {
            s.push_str("     ");
            for c in row {
                let _ = write!(s, " ( {} {} )", c.first, c.count);
            }
            s.push('\n');
        }
        s.push_str("    </grid>\n  </mesh>\n");
    }
    s.push_str("  <!-- INSTANCES -->\n");
    for i in &o.instances {
        match &i.material {
            Some(mat) => {
                let _ = writeln!(
                    s,
                    "  <instance mesh=\"{}\" material=\"{}\" />",
                    xml::escape(&i.mesh),
                    xml::escape(mat)
                );
            }
            None => {
                let _ = writeln!(s, "  <instance mesh=\"{}\" />", xml::escape(&i.mesh));
            }
        }
    }
    s.push_str("</object> <!-- EOF -->\n");
    s
}

pub fn write_object(path: &Path, o: &ObjectDef) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, object_to_string(o).as_bytes())
}
