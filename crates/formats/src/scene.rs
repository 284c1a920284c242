//! The scene definition (thesis appendix C.2).

use crate::transform_chain::TransformChain;
use crate::xml;
use crate::Result;
use coray_geom::Vec3;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The largest scene grid side and voxel count the reader accepts.
pub const MAX_SCENE_GRID_SIDE: u32 = 1024;
pub const MAX_SCENE_GRID_VOXELS: u64 = 1 << 24;

/// `<resource rel="object" id source>`: an object file the scene uses.
#[derive(Clone, Debug, PartialEq)]
pub struct ResourceDef {
    pub rel: String,
    pub id: String,
    /// As written in the file.
    pub source: String,
    /// Resolved relative to the scene file.
    pub path: PathBuf,
    /// Line of the element, for messages.
    pub line: u32,
}

/// `<instance rsrc>`: a placement of an object, `world_from_object` given by its chain.
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceDef {
    pub rsrc: String,
    pub transform: TransformChain,
    /// Line of the element, for messages.
    pub line: u32,
}

/// `<light>`: a point light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightDef {
    pub position: Vec3,
    pub ambient: Vec3,
    pub diffuse: Vec3,
    pub specular: Vec3,
}

#[derive(Clone, Debug, PartialEq, Default)]
pub struct SceneDef {
    /// The scene grid's resolution; `None` lets the loader choose.
    pub grid: Option<[u32; 3]>,
    pub resources: Vec<ResourceDef>,
    pub instances: Vec<InstanceDef>,
    pub lights: Vec<LightDef>,
}

/// Reads a scene file.
pub fn read_scene(path: &Path) -> Result<SceneDef> {
    xml::read(path, parse_scene)
}

/// Parses scene XML; `path` names the file in errors and anchors relative paths.
pub fn parse_scene(path: &Path, text: &str) -> Result<SceneDef> {
    xml::with_root(path, text, "scene", &[], |x, root| {
        let mut scene = SceneDef::default();
        for e in x.elements(root)? {
            match e.tag_name().name() {
                "grid" => {
                    if scene.grid.is_some() {
                        return Err(x.err(e, "<grid> appears more than once in <scene>"));
                    }
                    x.check_attrs(e, &["i", "j", "k"])?;
                    scene.grid = Some(x.grid_dims(e, MAX_SCENE_GRID_SIDE, MAX_SCENE_GRID_VOXELS)?);
                }
                "resource" => {
                    x.check_attrs(e, &["rel", "id", "source"])?;
                    let rel = x.attr(e, "rel")?;
                    if rel != "object" {
                        return Err(x.err(e, format!("resource rel=\"{rel}\": only rel=\"object\" is known")));
                    }
                    let id = x.attr(e, "id")?;
                    if scene.resources.iter().any(|r| r.id == id) {
                        return Err(x.err(e, format!("resource id \"{id}\" is defined twice")));
                    }
                    let source = x.attr(e, "source")?;
                    scene.resources.push(ResourceDef {
                        rel: rel.into(),
                        id: id.into(),
                        source: source.into(),
                        path: xml::resolve(path, source),
                        line: x.doc.text_pos_at(e.range().start).row,
                    });
                }
                "instance" => {
                    x.check_attrs(e, &["rsrc"])?;
                    let rsrc = x.attr(e, "rsrc")?;
                    if !scene.resources.iter().any(|r| r.id == rsrc) {
                        return Err(x.err(
                            e,
                            format!("instance of \"{rsrc}\", but no <resource> before it has that id"),
                        ));
                    }
                    let (transform, _) = x.transform_chain(e, &[])?;
                    let line = x.doc.text_pos_at(e.range().start).row;
                    scene.instances.push(InstanceDef { rsrc: rsrc.into(), transform, line });
                }
                "light" => {
                    x.check_attrs(e, &[])?;
                    let mut position = None;
                    let (mut ambient, mut diffuse, mut specular) = (None, None, None);
                    for c in x.elements(e)? {
                        match c.tag_name().name() {
                            "position" => {
                                x.check_attrs(c, &["x", "y", "z"])?;
                                position = Some(x.attr_vec3(c, ["x", "y", "z"])?);
                            }
                            "color" => {
                                let (name, v) = x.color(c)?;
                                let slot = match name {
                                    "ambient" => &mut ambient,
                                    "diffuse" => &mut diffuse,
                                    "specular" => &mut specular,
                                    _ => {
                                        return Err(x.err(
                                            c,
                                            format!(
                                        "light color name \"{name}\": expected ambient, diffuse or specular"
                                    ),
                                        ))
                                    }
                                };
                                if slot.is_some() {
                                    return Err(x.err(c, format!("light color \"{name}\" given twice")));
                                }
                                *slot = Some(v);
                            }
                            _ => return Err(x.unknown_element(c, "light", &["position", "color"])),
                        }
                    }
                    let position = position.ok_or_else(|| x.err(e, "<light> needs a <position x y z>"))?;
                    scene.lights.push(LightDef {
                        position,
                        ambient: ambient.unwrap_or(Vec3::ZERO),
                        diffuse: diffuse.unwrap_or(Vec3::ZERO),
                        specular: specular.unwrap_or(Vec3::ZERO),
                    });
                }
                _ => return Err(x.unknown_element(e, "scene", &["grid", "resource", "instance", "light"])),
            }
        }
        Ok(scene)
    })
}

pub fn scene_to_string(s: &SceneDef) -> String {
    let mut o = String::from("<?xml version=\"1.0\" ?>\n<scene>\n  <!-- SETTINGS -->\n");
    if let Some(g) = s.grid {
        let _ = writeln!(o, "  <grid i=\"{}\" j=\"{}\" k=\"{}\" />", g[0], g[1], g[2]);
    }
    o.push_str("  <!-- RESOURCES -->\n");
    for r in &s.resources {
        let _ = writeln!(
            o,
            "  <resource rel=\"{}\" id=\"{}\" source=\"{}\" />",
            xml::escape(&r.rel),
            xml::escape(&r.id),
            xml::escape(&r.source)
        );
    }
    o.push_str("  <!-- INSTANCES -->\n");
    for i in &s.instances {
        let _ = writeln!(o, "  <instance rsrc=\"{}\">", xml::escape(&i.rsrc));
        xml::write_chain(&mut o, &i.transform, "    ");
        o.push_str("  </instance>\n");
    }
    o.push_str("  <!-- LIGHTS -->\n");
    for l in &s.lights {
        o.push_str("  <light>\n");
        let _ = writeln!(
            o,
            "    <position x=\"{}\" y=\"{}\" z=\"{}\" />",
            l.position.x, l.position.y, l.position.z
        );
        for (n, c) in [("ambient", l.ambient), ("diffuse", l.diffuse), ("specular", l.specular)] {
            let _ = writeln!(o, "    <color name=\"{n}\" r=\"{}\" g=\"{}\" b=\"{}\" />", c.x, c.y, c.z);
        }
        o.push_str("  </light>\n");
    }
    o.push_str("</scene>\n");
    o
}

pub fn write_scene(path: &Path, s: &SceneDef) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, scene_to_string(s).as_bytes())
}
