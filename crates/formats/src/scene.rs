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

/// `<instances source>`: a binary instance table ([`crate::instances`]) of placements of the
/// scene's resources, which follow the `<instance>` elements in the scene's instance order.
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceTableDef {
    /// As written in the file.
    pub source: String,
    /// Resolved relative to the scene file.
    pub path: PathBuf,
    /// Line of the element, for messages.
    pub line: u32,
}

/// What kind of light a `<light>` is, and where it shines from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    /// A point light (the thesis's only kind): shines from `position` in every direction.
    Point { position: Vec3 },
    /// A spot light at `position` shining along `direction`: at full strength within
    /// `inner_degrees` of it, falling off smoothly (pbrt's smoothstep of the cosine) to nothing at
    /// `outer_degrees`.
    Spot { position: Vec3, direction: Vec3, inner_degrees: f32, outer_degrees: f32 },
    /// A light infinitely far away whose light travels along `direction` (a sun).
    Directional { direction: Vec3 },
    /// A constant environment: its diffuse colour lights every surface from all around, without
    /// shadows, and is what rays that hit nothing see.
    Environment,
}

/// `<light>`: a light of one of the [`LightKind`]s, with its ambient, diffuse and specular
/// colours.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightDef {
    pub kind: LightKind,
    pub ambient: Vec3,
    pub diffuse: Vec3,
    pub specular: Vec3,
}

impl LightDef {
    /// A point light at `position`.
    pub fn point(position: Vec3, ambient: Vec3, diffuse: Vec3, specular: Vec3) -> LightDef {
        LightDef { kind: LightKind::Point { position }, ambient, diffuse, specular }
    }

    /// Its place, for the kinds that have one.
    pub fn position(&self) -> Option<Vec3> {
        match self.kind {
            LightKind::Point { position } | LightKind::Spot { position, .. } => Some(position),
            LightKind::Directional { .. } | LightKind::Environment => None,
        }
    }

    /// The `type` attribute naming its kind.
    pub fn type_name(&self) -> &'static str {
        match self.kind {
            LightKind::Point { .. } => "point",
            LightKind::Spot { .. } => "spot",
            LightKind::Directional { .. } => "directional",
            LightKind::Environment => "environment",
        }
    }
}

/// The scene format's version: 1 is the thesis's (point lights only), 2 adds `<light type>`
/// (spot, directional and environment lights), 3 adds `<instances source>` (binary instance
/// tables). A file without `version` is version 1.
pub const SCENE_VERSION: u32 = 3;

#[derive(Clone, Debug, PartialEq, Default)]
pub struct SceneDef {
    /// The scene grid's resolution; `None` lets the loader choose.
    pub grid: Option<[u32; 3]>,
    pub resources: Vec<ResourceDef>,
    pub instances: Vec<InstanceDef>,
    /// Instance tables, whose instances come after the `<instance>` elements', table by table.
    pub instance_tables: Vec<InstanceTableDef>,
    pub lights: Vec<LightDef>,
}

/// Reads a scene file.
pub fn read_scene(path: &Path) -> Result<SceneDef> {
    xml::read(path, parse_scene)
}

/// Parses scene XML; `path` names the file in errors and anchors relative paths.
pub fn parse_scene(path: &Path, text: &str) -> Result<SceneDef> {
    xml::with_root(path, text, "scene", &["version"], |x, root| {
        let version = x.version(root, SCENE_VERSION)?;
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
                        line: x.line(e),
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
                    let line = x.line(e);
                    scene.instances.push(InstanceDef { rsrc: rsrc.into(), transform, line });
                }
                "instances" => {
                    x.check_attrs(e, &["source"])?;
                    if version < 3 {
                        return Err(x.err(e, "<instances> needs <scene version=\"3\"> (binary instance tables came in version 3)"));
                    }
                    let source = x.attr(e, "source")?;
                    scene.instance_tables.push(InstanceTableDef {
                        source: source.into(),
                        path: xml::resolve(path, source),
                        line: x.line(e),
                    });
                }
                "light" => scene.lights.push(parse_light(&x, e, version)?),
                _ => {
                    return Err(x.unknown_element(
                        e,
                        "scene",
                        &["grid", "resource", "instance", "instances", "light"],
                    ))
                }
            }
        }
        Ok(scene)
    })
}

/// A `<light>` element of a version-`version` scene file.
fn parse_light(x: &xml::Xml, e: roxmltree::Node, version: u32) -> Result<LightDef> {
    x.check_attrs(e, &["type"])?;
    let ty = e.attribute("type").unwrap_or("point");
    if !["point", "spot", "directional", "environment"].contains(&ty) {
        return Err(
            x.err(e, format!("light type \"{ty}\": expected point, spot, directional or environment"))
        );
    }
    if e.attribute("type").is_some() && version < 2 {
        return Err(x.err(e, "<light type> needs <scene version=\"2\"> (version 1 has point lights only)"));
    }
    let (mut position, mut direction, mut cone) = (None, None, None);
    let (mut ambient, mut diffuse, mut specular) = (None, None, None);
    for c in x.elements(e)? {
        let tag = c.tag_name().name();
        let (wanted, slot) = match tag {
            "position" => (ty == "point" || ty == "spot", &mut position),
            "direction" => (ty == "spot" || ty == "directional", &mut direction),
            "cone" => {
                if ty != "spot" {
                    return Err(x.err(c, format!("<cone> is for spot lights, not a {ty} light")));
                }
                if cone.is_some() {
                    return Err(x.err(c, "<cone> given twice"));
                }
                x.check_attrs(c, &["inner", "outer"])?;
                let (inner, outer) = (x.attr_f32(c, "inner")?, x.attr_f32(c, "outer")?);
                if !(0.0 <= inner && inner <= outer && outer > 0.0 && outer < 180.0) {
                    return Err(x.err(
                        c,
                        format!("cone inner=\"{inner}\" outer=\"{outer}\": expected 0 <= inner <= outer, 0 < outer < 180 degrees"),
                    ));
                }
                cone = Some((inner, outer));
                continue;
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
                            format!("light color name \"{name}\": expected ambient, diffuse or specular"),
                        ))
                    }
                };
                if slot.is_some() {
                    return Err(x.err(c, format!("light color \"{name}\" given twice")));
                }
                *slot = Some(v);
                continue;
            }
            _ => return Err(x.unknown_element(c, "light", &["position", "direction", "cone", "color"])),
        };
        if !wanted {
            return Err(x.err(c, format!("<{tag}> is not for a {ty} light")));
        }
        if slot.is_some() {
            return Err(x.err(c, format!("<{tag}> given twice")));
        }
        x.check_attrs(c, &["x", "y", "z"])?;
        *slot = Some(x.attr_vec3(c, ["x", "y", "z"])?);
    }
    let needs = |v: Option<Vec3>, what: &str| {
        v.ok_or_else(|| x.err(e, format!("a {ty} light needs a <{what} x y z>")))
    };
    let dir_of = |v: Option<Vec3>| {
        let d = needs(v, "direction")?;
        if d.length() == 0.0 || !d.length().is_finite() {
            return Err(x.err(e, format!("a {ty} light's <direction> must be a non-zero vector")));
        }
        Ok(d)
    };
    let kind = match ty {
        "point" => LightKind::Point { position: needs(position, "position")? },
        "spot" => {
            let (inner_degrees, outer_degrees) =
                cone.ok_or_else(|| x.err(e, "a spot light needs a <cone inner outer> (degrees)"))?;
            LightKind::Spot {
                position: needs(position, "position")?,
                direction: dir_of(direction)?,
                inner_degrees,
                outer_degrees,
            }
        }
        "directional" => LightKind::Directional { direction: dir_of(direction)? },
        _ => LightKind::Environment,
    };
    Ok(LightDef {
        kind,
        ambient: ambient.unwrap_or(Vec3::ZERO),
        diffuse: diffuse.unwrap_or(Vec3::ZERO),
        specular: specular.unwrap_or(Vec3::ZERO),
    })
}

pub fn scene_to_string(s: &SceneDef) -> String {
    // The oldest version that holds it, so that older readers still read what they can.
    let version = if !s.instance_tables.is_empty() {
        3
    } else if s.lights.iter().any(|l| !matches!(l.kind, LightKind::Point { .. })) {
        2
    } else {
        1
    };
    let mut o = if version == 1 {
        String::from("<?xml version=\"1.0\" ?>\n<scene>\n  <!-- SETTINGS -->\n")
    } else {
        format!("<?xml version=\"1.0\" ?>\n<scene version=\"{version}\">\n  <!-- SETTINGS -->\n")
    };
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
    for t in &s.instance_tables {
        let _ = writeln!(o, "  <instances source=\"{}\" />", xml::escape(&t.source));
    }
    o.push_str("  <!-- LIGHTS -->\n");
    let v3 = |o: &mut String, tag: &str, v: Vec3| {
        let _ = writeln!(o, "    <{tag} x=\"{}\" y=\"{}\" z=\"{}\" />", v.x, v.y, v.z);
    };
    for l in &s.lights {
        match l.kind {
            LightKind::Point { .. } => o.push_str("  <light>\n"),
            _ => {
                let _ = writeln!(o, "  <light type=\"{}\">", l.type_name());
            }
        }
        match l.kind {
            LightKind::Point { position } => v3(&mut o, "position", position),
            LightKind::Spot { position, direction, inner_degrees, outer_degrees } => {
                v3(&mut o, "position", position);
                v3(&mut o, "direction", direction);
                let _ = writeln!(o, "    <cone inner=\"{inner_degrees}\" outer=\"{outer_degrees}\" />");
            }
            LightKind::Directional { direction } => v3(&mut o, "direction", direction),
            LightKind::Environment => {}
        }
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
