//! pbrt-v4 scene files (`.pbrt`, gzipped too), read by a parser of ours written from the
//! format's documentation (<https://pbrt.org/fileformat-v4>).
//!
//! What is read: `Include` and `Import`; `AttributeBegin/End` (and the old
//! `TransformBegin/End`); the transform directives (`Identity`, `Translate`, `Scale`, `Rotate`,
//! `LookAt`, `Transform`, `ConcatTransform`, `CoordinateSystem`, `CoordSysTransform`,
//! `ActiveTransform`); `ObjectBegin/End` and `ObjectInstance` as our objects and instances
//! (never flattened); the shapes `trianglemesh`, `plymesh` (ASCII or binary, gzipped too) and
//! `bilinearmesh` (two triangles per patch); `Camera "perspective"`, `Film`'s resolution and
//! `Sampler`'s pixel samples; `LightSource` `point`, `spot` (with its cone), `distant` (a
//! directional light) and `infinite` (a constant environment light: its `L`, or its image's
//! average); `AreaLightSource "diffuse"` as emission; materials' base reflectance where it is
//! a constant or an image texture (the image itself on shapes with `uv` coordinates, PLY's
//! `u v` too; its average colour on shapes without).
//!
//! Shapes outside an object definition go into one object, `world`, baked into world space;
//! those inside one into that object, in the space `ObjectInstance` places. Shapes of one
//! material in one object are one mesh. Unsupported shapes and directives are counted and listed
//! by name with their first file and line, and the rest is read.
//!
//! pbrt's camera space is left-handed (`+z` forward, `+y` up, `+x` to the image's right); the
//! camera is returned in ours (`-z` forward), so that the image is pbrt's, not its mirror.
//!
//! Every error names the file and line. Input is bounded: each file by [`MAX_PBRT_BYTES`], all
//! files read (an `Include` counted each time) by [`MAX_TOTAL_BYTES`], includes nest at most
//! [`MAX_INCLUDE_DEPTH`] deep, and a file that includes itself, directly or not, is an error.

use super::scene::{FovAxis, ImportedCamera, ImportedScene};
use super::{ply, read_maybe_gz, ImportedMesh, ImportedModel};
use crate::object::{Material, TextureDef};
use crate::scene::{LightDef, LightKind};
use crate::{Error, Result};
use coray_geom::{Aabb, Transform, Vec3};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The largest pbrt file (or PLY file, decompressed) read.
pub const MAX_PBRT_BYTES: u64 = 1 << 34;
/// The most bytes read over all files of one scene, each `Include` counted again.
pub const MAX_TOTAL_BYTES: u64 = 1 << 36;
/// How deep `Include` nests.
pub const MAX_INCLUDE_DEPTH: usize = 64;
/// The most vertices one mesh holds before the next of its material starts.
const MESH_VERTICES: usize = 1 << 30;

/// Reads a pbrt-v4 scene and the files it includes.
pub fn read_pbrt(path: &Path) -> Result<ImportedScene> {
    let bytes = read_maybe_gz(path, MAX_PBRT_BYTES)?;
    parse_pbrt(path, &bytes)
}

/// [`read_pbrt`] on the main file's bytes; `path` names it in errors, and its folder is where
/// included and referenced files are looked for (as pbrt does).
pub fn parse_pbrt(path: &Path, bytes: &[u8]) -> Result<ImportedScene> {
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut b = Builder::new(dir, bytes.len() as u64);
    b.file(path, bytes, 0)?;
    b.finish(path)
}

// ---- Tokens ----------------------------------------------------------------------------

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Word(String),
    Str(String),
    Num(f64),
    Open,
    Close,
}

struct Lexer<'a> {
    b: &'a [u8],
    i: usize,
    line: u32,
    peeked: Option<(Tok, u32)>,
}

impl<'a> Lexer<'a> {
    fn new(b: &'a [u8]) -> Lexer<'a> {
        Lexer { b, i: 0, line: 1, peeked: None }
    }

    fn peek(&mut self) -> std::result::Result<Option<&(Tok, u32)>, (u32, String)> {
        if self.peeked.is_none() {
            self.peeked = self.lex()?;
        }
        Ok(self.peeked.as_ref())
    }

    fn next(&mut self) -> std::result::Result<Option<(Tok, u32)>, (u32, String)> {
        match self.peeked.take() {
            Some(t) => Ok(Some(t)),
            None => self.lex(),
        }
    }

    fn lex(&mut self) -> std::result::Result<Option<(Tok, u32)>, (u32, String)> {
        let b = self.b;
        loop {
            match b.get(self.i) {
                None => return Ok(None),
                Some(b'\n') => {
                    self.line += 1;
                    self.i += 1;
                }
                Some(c) if c.is_ascii_whitespace() => self.i += 1,
                Some(b'#') => {
                    while self.i < b.len() && b[self.i] != b'\n' {
                        self.i += 1;
                    }
                }
                Some(_) => break,
            }
        }
        let line = self.line;
        let start = self.i;
        let tok = match b[start] {
            b'[' => {
                self.i += 1;
                Tok::Open
            }
            b']' => {
                self.i += 1;
                Tok::Close
            }
            b'"' => {
                let mut s = Vec::new();
                self.i += 1;
                loop {
                    match b.get(self.i) {
                        None | Some(b'\n') => {
                            return Err((line, "a string that does not end on its line".into()))
                        }
                        Some(b'"') => break,
                        Some(b'\\') => {
                            let e = b
                                .get(self.i + 1)
                                .copied()
                                .ok_or((line, "a string that does not end".into()))?;
                            s.push(match e {
                                b'n' => b'\n',
                                b't' => b'\t',
                                b'r' => b'\r',
                                b'b' => 8,
                                b'f' => 12,
                                other => other,
                            });
                            self.i += 2;
                        }
                        Some(&c) => {
                            s.push(c);
                            self.i += 1;
                        }
                    }
                }
                self.i += 1;
                Tok::Str(String::from_utf8(s).map_err(|_| (line, "a string that is not UTF-8".to_string()))?)
            }
            _ => {
                while self.i < b.len() && !b[self.i].is_ascii_whitespace() && !b"[]\"#".contains(&b[self.i]) {
                    self.i += 1;
                }
                let text = std::str::from_utf8(&b[start..self.i])
                    .map_err(|_| (line, "bytes that are not text".to_string()))?;
                let c = text.as_bytes()[0];
                if c.is_ascii_digit() || c == b'-' || c == b'+' || c == b'.' {
                    match text.parse::<f64>() {
                        Ok(v) if v.is_finite() => Tok::Num(v),
                        _ => return Err((line, format!("\"{}\": expected a finite number", clip(text)))),
                    }
                } else if text.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'_') {
                    Tok::Word(text.to_owned())
                } else {
                    return Err((
                        line,
                        format!("\"{}\": expected a directive, a number, a string or a bracket", clip(text)),
                    ));
                }
            }
        };
        Ok(Some((tok, line)))
    }
}

/// A token's text, shortened for a message.
fn clip(s: &str) -> String {
    if s.len() <= 40 {
        s.to_owned()
    } else {
        format!(
            "{}...",
            &s[..s.char_indices().take_while(|(i, _)| *i < 40).last().map_or(0, |(i, c)| i + c.len_utf8())]
        )
    }
}

// ---- Directives' arguments ------------------------------------------------------------

/// A parameter's values.
#[derive(Clone, Debug)]
enum Val {
    Nums(Vec<f64>),
    Strs(Vec<String>),
    Bools(Vec<bool>),
}

/// One argument of a directive: a bare value or a bracketed list.
#[derive(Clone, Debug)]
enum Arg {
    Num(f64),
    Str(String),
    Bool(bool),
    List(Val),
}

#[derive(Clone, Debug)]
struct Param {
    ty: String,
    name: String,
    val: Val,
}

/// A directive's parameter list, with the place it came from.
struct Params<'p> {
    list: Vec<Param>,
    at: &'p str,
}

const PARAM_TYPES: &[&str] = &[
    "integer",
    "float",
    "point2",
    "vector2",
    "point3",
    "vector3",
    "normal",
    "normal3",
    "point",
    "vector",
    "color",
    "rgb",
    "spectrum",
    "blackbody",
    "bool",
    "string",
    "texture",
];

impl<'p> Params<'p> {
    fn from_args(args: Vec<Arg>, at: &'p str) -> std::result::Result<Params<'p>, String> {
        let mut list = Vec::new();
        let mut it = args.into_iter();
        while let Some(decl) = it.next() {
            let Arg::Str(decl) = decl else {
                return Err("expected a parameter's \"type name\" string".into());
            };
            let mut words = decl.split_whitespace();
            let (Some(ty), Some(name), None) = (words.next(), words.next(), words.next()) else {
                return Err(format!("parameter \"{}\": expected \"type name\"", clip(&decl)));
            };
            if !PARAM_TYPES.contains(&ty) {
                return Err(format!("parameter \"{}\": unknown type \"{}\"", clip(&decl), clip(ty)));
            }
            let val = match it.next() {
                Some(Arg::Num(v)) => Val::Nums(vec![v]),
                Some(Arg::Str(s)) => Val::Strs(vec![s]),
                Some(Arg::Bool(b)) => Val::Bools(vec![b]),
                Some(Arg::List(v)) => v,
                None => return Err(format!("parameter \"{}\" has no value", clip(&decl))),
            };
            let val = match (ty, val) {
                ("bool", Val::Strs(s)) => Val::Bools(
                    s.iter()
                        .map(|s| match s.as_str() {
                            "true" => Ok(true),
                            "false" => Ok(false),
                            _ => Err(format!("parameter \"{decl}\": expected true or false")),
                        })
                        .collect::<std::result::Result<_, _>>()?,
                ),
                ("bool", v @ Val::Bools(_)) => v,
                ("string" | "texture", v @ Val::Strs(_)) => v,
                ("spectrum", v @ (Val::Strs(_) | Val::Nums(_))) => v,
                ("bool" | "string" | "texture" | "spectrum", _) => {
                    return Err(format!(
                        "parameter \"{decl}\": expected {}",
                        if ty == "bool" { "a bool" } else { "strings" }
                    ))
                }
                (_, v @ Val::Nums(_)) => v,
                (_, Val::Strs(s)) if s.is_empty() => Val::Nums(Vec::new()),
                (_, _) => return Err(format!("parameter \"{decl}\": expected numbers")),
            };
            list.push(Param { ty: ty.to_owned(), name: name.to_owned(), val });
        }
        Ok(Params { list, at })
    }

    fn get(&self, name: &str) -> Option<&Param> {
        self.list.iter().rev().find(|p| p.name == name)
    }

    fn nums(&self, name: &str) -> Option<&[f64]> {
        match self.get(name) {
            Some(Param { val: Val::Nums(v), .. }) => Some(v),
            _ => None,
        }
    }

    fn float(&self, name: &str, default: f64) -> f64 {
        self.nums(name).and_then(|v| v.first().copied()).unwrap_or(default)
    }

    fn string(&self, name: &str) -> Option<&str> {
        match self.get(name) {
            Some(Param { val: Val::Strs(v), .. }) => v.first().map(String::as_str),
            _ => None,
        }
    }

    fn point3(&self, name: &str, default: Vec3) -> std::result::Result<Vec3, String> {
        match self.nums(name) {
            None => Ok(default),
            Some([x, y, z]) => Ok(Vec3::new(*x as f32, *y as f32, *z as f32)),
            Some(v) => Err(format!("{}: \"{name}\" has {} values, expected 3", self.at, v.len())),
        }
    }

    /// Triples of numbers as points (or normals).
    fn points(&self, name: &str) -> std::result::Result<Option<Vec<Vec3>>, String> {
        let Some(v) = self.nums(name) else { return Ok(None) };
        if v.len() % 3 != 0 {
            return Err(format!("{}: \"{name}\" has {} values, not a multiple of 3", self.at, v.len()));
        }
        Ok(Some(v.chunks_exact(3).map(|c| Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32)).collect()))
    }

    /// Integers below `bound`, in groups of `group`.
    fn indices(
        &self,
        name: &str,
        group: usize,
        bound: usize,
    ) -> std::result::Result<Option<Vec<u32>>, String> {
        let Some(v) = self.nums(name) else { return Ok(None) };
        if v.len() % group != 0 {
            return Err(format!("{}: \"{name}\" has {} values, not a multiple of {group}", self.at, v.len()));
        }
        v.iter()
            .enumerate()
            .map(|(k, &x)| {
                if x.fract() == 0.0 && x >= 0.0 && x < bound as f64 {
                    Ok(x as u32)
                } else {
                    Err(format!("{}: \"{name}\"[{k}] = {x}: expected a vertex index below {bound}", self.at))
                }
            })
            .collect::<std::result::Result<Vec<u32>, String>>()
            .map(Some)
    }
}

// ---- The scene as it is read ----------------------------------------------------------

/// What `AttributeBegin` saves.
#[derive(Clone)]
struct Attrs {
    ctm: Transform,
    /// Transform directives apply (false after `ActiveTransform EndTime`: only the start
    /// transform is kept).
    active: bool,
    material: usize,
    area: Option<Vec3>,
}

/// A material as read: ours, or pbrt's `interface` (no surface: its shapes are left out).
#[derive(Clone, Debug, PartialEq)]
enum Surface {
    Shown(Material),
    /// A material whose reflectance is an image texture: as shown where a shape has texture
    /// coordinates (its colour the texture's scale, the texture in `texture`), and where it
    /// has none (the image's average colour).
    Textured {
        with: Material,
        without: Material,
    },
    Interface,
}

/// A texture, as far as a base colour goes.
#[derive(Clone, Debug)]
enum Texture {
    Colour(Vec3),
    /// An image: its average colour times its scale, the file and the scale.
    Image {
        average: Vec3,
        file: PathBuf,
        scale: f32,
    },
    Unknown,
}

#[derive(Default)]
struct ObjectBuild {
    name: String,
    /// Per final material: its meshes (a new one once one is full).
    meshes: BTreeMap<usize, Vec<ImportedMesh>>,
}

/// Something read but not shown: how often and where first.
#[derive(Default)]
struct Seen {
    count: u64,
    first: String,
}

struct Builder {
    dir: PathBuf,
    total: u64,
    stack: Vec<Attrs>,
    attrs: Attrs,
    /// Which stack entries `ObjectBegin` pushed (so that `AttributeEnd` cannot close it).
    object_marks: Vec<usize>,
    named_coords: HashMap<String, Transform>,
    surfaces: Vec<Surface>,
    named_materials: HashMap<String, usize>,
    textures: HashMap<String, Texture>,
    /// (surface, emission bits) -> index in `finals`.
    /// (surface, emission bits, textured) -> index in `finals`.
    final_of: HashMap<(usize, Option<[u32; 3]>, bool), usize>,
    finals: Vec<Material>,
    world: ObjectBuild,
    objects: Vec<ObjectBuild>,
    object_ids: HashMap<String, usize>,
    current: Option<usize>,
    instances: Vec<(usize, Transform)>,
    camera: Option<ImportedCamera>,
    resolution: Option<(u32, u32)>,
    samples: Option<u32>,
    world_begun: bool,
    lights: Vec<LightDef>,
    /// Read but not shown, by what it is.
    skipped: BTreeMap<String, Seen>,
    /// Files being read, outermost first (for `Include` cycles).
    open: Vec<PathBuf>,
    image_averages: HashMap<PathBuf, Option<Vec3>>,
    /// Every file read besides the main one.
    sources: std::collections::BTreeSet<PathBuf>,
}

fn grey(v: f32) -> Vec3 {
    Vec3::splat(v)
}

fn diffuse(colour: Vec3) -> Material {
    Material {
        name: String::new(),
        ambient: colour,
        diffuse: colour,
        specular: Vec3::ZERO,
        emission: Vec3::ZERO,
        shininess: Material::DEFAULT_SHININESS,
        texture: None,
    }
}

/// The extension of an image file a scene can decode as a texture: PNG, JPEG or OpenEXR by
/// its first bytes, TGA by its name; `None` for others.
fn texture_format(path: &Path) -> Option<&'static str> {
    use std::io::Read;
    let mut head = [0u8; 16];
    let n = std::fs::File::open(path).ok()?.read(&mut head).ok()?;
    match image::guess_format(&head[..n]) {
        Ok(image::ImageFormat::Png) => Some("png"),
        Ok(image::ImageFormat::Jpeg) => Some("jpg"),
        Ok(image::ImageFormat::OpenExr) => Some("exr"),
        _ if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("tga")) => Some("tga"),
        _ => None,
    }
}

/// An image file's bytes as a texture meshconv can write beside the object, where a scene can
/// decode it ([`crate::texture::file_within_limits`]).
fn image_file(path: &Path) -> Option<super::ImportedTexture> {
    let extension = texture_format(path)?;
    let bytes = crate::error::read_limited(path, crate::texture::MAX_TEXTURE_BYTES).ok()?;
    crate::texture::file_within_limits(path)
        .then(|| super::ImportedTexture { bytes: bytes.into(), extension })
}

/// A light's colour scaled so that its largest component is 1 (our lights have no falloff and
/// pbrt's intensities are physical).
fn light_colour(c: Vec3) -> Vec3 {
    let m = c.max_elem();
    if m > 0.0 && m.is_finite() {
        c * (1.0 / m)
    } else {
        Vec3::ONE
    }
}

fn lightdef(kind: LightKind, colour: Vec3) -> LightDef {
    LightDef { kind, ambient: colour * 0.05, diffuse: colour, specular: colour }
}

/// The top three rows of the matrix a `Transform`/`ConcatTransform` gives (16 numbers, pbrt's
/// column-major order), or why it is not affine.
fn matrix(v: &[f64]) -> std::result::Result<Transform, String> {
    if v.len() != 16 {
        return Err(format!("{} values, expected 16", v.len()));
    }
    // m[row][col] = v[col * 4 + row].
    let m = |r: usize, c: usize| v[c * 4 + r];
    let w = m(3, 3);
    let tiny = 1e-9 * (0..16).map(|k| v[k].abs()).fold(1.0, f64::max);
    if m(3, 0).abs() > tiny || m(3, 1).abs() > tiny || m(3, 2).abs() > tiny || w.abs() <= tiny {
        return Err(
            "a projective matrix (its last row is not 0 0 0 w): only affine transforms are read".into()
        );
    }
    Ok(Transform::from_rows(std::array::from_fn(|r| std::array::from_fn(|c| m(r, c) / w))))
}

/// pbrt's `LookAt` as a camera-from-world transform.
fn look_at(v: &[f64]) -> std::result::Result<Transform, String> {
    let p = |k: usize| [v[k], v[k + 1], v[k + 2]];
    let (eye, look, up) = (p(0), p(3), p(6));
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    };
    let norm = |a: [f64; 3]| {
        let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        (l > 0.0 && l.is_finite()).then(|| [a[0] / l, a[1] / l, a[2] / l])
    };
    let dir = norm(sub(look, eye)).ok_or("the eye and the point looked at are the same")?;
    let right = norm(cross(norm(up).ok_or("a zero up vector")?, dir))
        .filter(|r| r.iter().all(|x| x.is_finite()))
        .ok_or("the up vector is parallel to the viewing direction")?;
    let new_up = cross(dir, right);
    let world_from_camera =
        Transform::from_rows(std::array::from_fn(|r| [right[r], new_up[r], dir[r], eye[r]]));
    world_from_camera.inverse().ok_or_else(|| "a singular LookAt".into())
}

impl Builder {
    fn new(dir: PathBuf, first: u64) -> Builder {
        let default = Surface::Shown(diffuse(grey(0.5)));
        Builder {
            dir,
            total: first,
            stack: Vec::new(),
            attrs: Attrs { ctm: Transform::IDENTITY, active: true, material: 0, area: None },
            object_marks: Vec::new(),
            named_coords: HashMap::new(),
            surfaces: vec![default],
            named_materials: HashMap::new(),
            textures: HashMap::new(),
            final_of: HashMap::new(),
            finals: Vec::new(),
            world: ObjectBuild { name: "world".into(), ..Default::default() },
            objects: Vec::new(),
            object_ids: HashMap::new(),
            current: None,
            instances: Vec::new(),
            camera: None,
            resolution: None,
            samples: None,
            world_begun: false,
            lights: Vec::new(),
            skipped: BTreeMap::new(),
            open: Vec::new(),
            image_averages: HashMap::new(),
            sources: Default::default(),
        }
    }

    fn skip(&mut self, what: String, at: &str) {
        let s = self.skipped.entry(what).or_default();
        if s.count == 0 {
            s.first = at.to_owned();
        }
        s.count += 1;
    }

    /// A file named in the scene: relative names from the main file's folder (pbrt's search
    /// directory), else from the folder of the file that names it.
    fn resolve(&self, name: &str, from: &Path) -> PathBuf {
        let p = Path::new(name);
        if p.is_absolute() {
            return p.to_path_buf();
        }
        let main = self.dir.join(p);
        if main.exists() {
            return main;
        }
        from.parent().map(|d| d.join(p)).filter(|q| q.exists()).unwrap_or(main)
    }

    fn file(&mut self, path: &Path, bytes: &[u8], depth: usize) -> Result<()> {
        self.open.push(std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()));
        let mut lx = Lexer::new(bytes);
        let err = |line: u32, m: String| Error::at_line(path, line, 1, m);
        loop {
            let tok = lx.next().map_err(|(l, m)| err(l, m))?;
            let Some((tok, line)) = tok else { break };
            let Tok::Word(name) = tok else {
                return Err(err(line, format!("expected a directive, found {}", describe(&tok))));
            };
            if name == "ActiveTransform" {
                // Its argument is a bare word. Only the start transform is kept: after
                // `EndTime` transform directives change nothing.
                self.attrs.active = match lx.next().map_err(|(l, m)| err(l, m))? {
                    Some((Tok::Word(w), _)) if w == "StartTime" || w == "All" => true,
                    Some((Tok::Word(w), _)) if w == "EndTime" => false,
                    _ => return Err(err(line, "ActiveTransform: expected StartTime, EndTime or All".into())),
                };
                continue;
            }
            // Its arguments: everything up to the next directive.
            let mut args = Vec::new();
            loop {
                match lx.peek().map_err(|(l, m)| err(l, m))? {
                    None => break,
                    Some((Tok::Word(w), _)) if w != "true" && w != "false" => break,
                    _ => {}
                }
                let (t, l) = lx.next().map_err(|(l, m)| err(l, m))?.expect("peeked");
                args.push(match t {
                    Tok::Num(v) => Arg::Num(v),
                    Tok::Str(s) => Arg::Str(s),
                    Tok::Word(w) => Arg::Bool(w == "true"),
                    Tok::Close => return Err(err(l, "a ] without its [".into())),
                    Tok::Open => Arg::List(list(&mut lx, l).map_err(|(l, m)| err(l, m))?),
                });
            }
            let at = format!("{}:{line}", path.display());
            self.directive(&name, args, &at, path, depth).map_err(|e| match e {
                Step::Msg(m) => err(line, format!("{name}: {m}")),
                Step::Err(e) => e,
            })?;
        }
        self.open.pop();
        Ok(())
    }

    fn include(&mut self, name: &str, from: &Path, depth: usize) -> std::result::Result<(), Step> {
        let file = self.resolve(name, from);
        if depth + 1 > MAX_INCLUDE_DEPTH {
            return Err(Step::Msg(format!("\"{name}\": includes nest more than {MAX_INCLUDE_DEPTH} deep")));
        }
        let canon = std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone());
        if self.open.contains(&canon) {
            return Err(Step::Msg(format!("\"{name}\" includes itself (through {} files)", self.open.len())));
        }
        self.sources.insert(file.clone());
        let bytes =
            read_maybe_gz(&file, MAX_PBRT_BYTES).map_err(|e| Step::Msg(format!("\"{name}\": {e}")))?;
        self.total += bytes.len() as u64;
        if self.total > MAX_TOTAL_BYTES {
            return Err(Step::Msg(format!("the scene's files come to more than {MAX_TOTAL_BYTES} bytes")));
        }
        self.file(&file, &bytes, depth + 1).map_err(Step::Err)
    }

    fn directive(
        &mut self,
        name: &str,
        args: Vec<Arg>,
        at: &str,
        path: &Path,
        depth: usize,
    ) -> std::result::Result<(), Step> {
        let nums = |args: &[Arg], n: usize| -> std::result::Result<Vec<f64>, Step> {
            let v: Vec<f64> = match args {
                [Arg::List(Val::Nums(v))] => v.clone(),
                _ => args
                    .iter()
                    .map(|a| match a {
                        Arg::Num(v) => Ok(*v),
                        _ => Err(Step::Msg(format!("expected {n} numbers"))),
                    })
                    .collect::<std::result::Result<_, _>>()?,
            };
            if v.len() != n {
                return Err(Step::Msg(format!("{} numbers, expected {n}", v.len())));
            }
            Ok(v)
        };
        // The leading string arguments and the parameter list after them.
        let split = |args: Vec<Arg>, n: usize| -> std::result::Result<(Vec<String>, Vec<Arg>), Step> {
            let mut it = args.into_iter();
            let mut names = Vec::new();
            for k in 0..n {
                match it.next() {
                    Some(Arg::Str(s)) => names.push(s),
                    _ => {
                        return Err(Step::Msg(format!(
                            "expected {n} quoted names first (argument {} is not)",
                            k + 1
                        )))
                    }
                }
            }
            Ok((names, it.collect()))
        };
        let params = |args: Vec<Arg>| Params::from_args(args, at).map_err(Step::Msg);
        match name {
            "Identity" => self.transform(|_| Transform::IDENTITY),
            "Translate" => {
                let v = nums(&args, 3)?;
                let t = Transform::from_rows([
                    [1.0, 0.0, 0.0, v[0]],
                    [0.0, 1.0, 0.0, v[1]],
                    [0.0, 0.0, 1.0, v[2]],
                ]);
                self.transform(|c| c * t);
            }
            "Scale" => {
                let v = nums(&args, 3)?;
                let t = Transform::from_rows([
                    [v[0], 0.0, 0.0, 0.0],
                    [0.0, v[1], 0.0, 0.0],
                    [0.0, 0.0, v[2], 0.0],
                ]);
                self.transform(|c| c * t);
            }
            "Rotate" => {
                let v = nums(&args, 4)?;
                let r = Transform::rotate(Vec3::new(v[1] as f32, v[2] as f32, v[3] as f32), v[0])
                    .ok_or_else(|| Step::Msg("a zero rotation axis".into()))?;
                self.transform(|c| c * r);
            }
            "LookAt" => {
                let t = look_at(&nums(&args, 9)?).map_err(Step::Msg)?;
                self.transform(|c| c * t);
            }
            "Transform" | "ConcatTransform" => {
                let m = matrix(&nums(&args, 16)?).map_err(Step::Msg)?;
                if name == "Transform" {
                    self.transform(|_| m);
                } else {
                    self.transform(|c| c * m);
                }
            }
            "CoordinateSystem" | "CoordSysTransform" => {
                let (names, _) = split(args, 1)?;
                if name == "CoordinateSystem" {
                    self.named_coords.insert(names[0].clone(), self.attrs.ctm);
                } else if let Some(t) = self.named_coords.get(&names[0]).copied() {
                    self.transform(|_| t);
                } else {
                    self.skip(
                        format!(
                            "CoordSysTransform to the unknown \"{}\" (the transform is kept)",
                            clip(&names[0])
                        ),
                        at,
                    );
                }
            }
            "TransformTimes" => {}
            "ReverseOrientation" => {} // Shading is two-sided: orientation changes nothing.
            "WorldBegin" => {
                self.world_begun = true;
                self.attrs.ctm = Transform::IDENTITY;
                self.named_coords.insert("world".into(), Transform::IDENTITY);
            }
            "WorldEnd" => {}
            "AttributeBegin" | "TransformBegin" => {
                self.stack.push(self.attrs.clone());
                if name == "TransformBegin" {
                    self.skip("TransformBegin/End (deprecated; read as saving the transform)".into(), at);
                }
            }
            "AttributeEnd" | "TransformEnd" => {
                if self.object_marks.last() == Some(&self.stack.len()) || self.stack.is_empty() {
                    self.skip(format!("{name} without its Begin (ignored, as pbrt does)"), at);
                } else {
                    let saved = self.stack.pop().expect("checked");
                    if name == "TransformEnd" {
                        self.attrs.ctm = saved.ctm;
                        self.attrs.active = saved.active;
                    } else {
                        self.attrs = saved;
                    }
                }
            }
            "Include" | "Import" => {
                let (names, _) = split(args, 1)?;
                self.include(&names[0], path, depth)?;
            }
            "Camera" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                self.camera_directive(&names[0], &p, at)?;
            }
            "Film" => {
                let (_, rest) = split(args, 1)?;
                let p = params(rest)?;
                let dim = |k: &str, d: f64| -> std::result::Result<u32, Step> {
                    let v = p.float(k, d);
                    if v.fract() == 0.0 && (1.0..=65536.0).contains(&v) {
                        Ok(v as u32)
                    } else {
                        Err(Step::Msg(format!("\"{k}\" {v}: expected 1 to 65536 pixels")))
                    }
                };
                self.resolution = Some((dim("xresolution", 1280.0)?, dim("yresolution", 720.0)?));
                if p.get("cropwindow").is_some() || p.get("pixelbounds").is_some() {
                    self.skip("Film \"cropwindow\"/\"pixelbounds\" (the whole image is rendered)".into(), at);
                }
            }
            "Sampler" => {
                let (_, rest) = split(args, 1)?;
                let p = params(rest)?;
                let n = p.float("pixelsamples", 16.0);
                if !(1.0..=1e9).contains(&n) {
                    return Err(Step::Msg(format!("\"pixelsamples\" {n}: expected a positive count")));
                }
                self.samples = Some(n as u32);
            }
            "Integrator" | "Accelerator" | "PixelFilter" | "ColorSpace" | "Option" | "MakeNamedMedium"
            | "MediumInterface" | "Attribute" => {
                self.skip(format!("{name} (no effect on what coray renders)"), at);
            }
            "Material" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                let s = self.material(&names[0], &p, at);
                self.surfaces.push(s);
                self.attrs.material = self.surfaces.len() - 1;
            }
            "MakeNamedMaterial" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                let ty = p.string("type").unwrap_or("diffuse").to_owned();
                let s = self.material(&ty, &p, at);
                self.surfaces.push(s);
                self.named_materials.insert(names[0].clone(), self.surfaces.len() - 1);
            }
            "NamedMaterial" => {
                let (names, _) = split(args, 1)?;
                match self.named_materials.get(&names[0]) {
                    Some(&k) => self.attrs.material = k,
                    None => {
                        self.skip(
                            "NamedMaterial of an undefined name (the default material is used)".into(),
                            at,
                        );
                        self.attrs.material = 0;
                    }
                }
            }
            "Texture" => {
                let (names, rest) = split(args, 3)?;
                let p = params(rest)?;
                let t = self.texture(&names[2], &p, at, path);
                self.textures.insert(names[0].clone(), t);
            }
            "LightSource" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                self.light(&names[0], &p, at, path)?;
            }
            "AreaLightSource" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                if names[0] != "diffuse" {
                    self.skip(format!("AreaLightSource \"{}\" (read as \"diffuse\")", clip(&names[0])), at);
                }
                let l = self.spectrum(&p, "L", Vec3::ONE, at) * p.float("scale", 1.0) as f32;
                self.attrs.area = Some(light_colour(l));
                self.skip("area lights (shown as emission; they light nothing)".into(), at);
            }
            "Shape" => {
                let (names, rest) = split(args, 1)?;
                let p = params(rest)?;
                if !self.world_begun {
                    return Err(Step::Msg("a shape before WorldBegin".into()));
                }
                self.shape(&names[0], &p, at, path)?;
            }
            "ObjectBegin" => {
                let (names, _) = split(args, 1)?;
                if self.current.is_some() {
                    return Err(Step::Msg("ObjectBegin inside another object's definition".into()));
                }
                if self.object_ids.contains_key(&names[0]) {
                    return Err(Step::Msg(format!("object \"{}\" is defined twice", clip(&names[0]))));
                }
                self.stack.push(self.attrs.clone());
                self.object_marks.push(self.stack.len());
                self.objects.push(ObjectBuild { name: names[0].clone(), ..Default::default() });
                self.object_ids.insert(names[0].clone(), self.objects.len() - 1);
                self.current = Some(self.objects.len() - 1);
            }
            "ObjectEnd" => {
                if self.current.take().is_none() {
                    return Err(Step::Msg("ObjectEnd outside an object's definition".into()));
                }
                while self.stack.len() > *self.object_marks.last().expect("pushed by ObjectBegin") {
                    self.stack.pop();
                }
                self.object_marks.pop();
                self.attrs = self.stack.pop().expect("pushed by ObjectBegin");
            }
            "ObjectInstance" => {
                let (names, _) = split(args, 1)?;
                if self.current.is_some() {
                    return Err(Step::Msg("ObjectInstance inside an object's definition".into()));
                }
                let Some(&k) = self.object_ids.get(&names[0]) else {
                    return Err(Step::Msg(format!("object \"{}\" is not defined", clip(&names[0]))));
                };
                self.instances.push((k, self.attrs.ctm));
            }
            _ => {
                self.skip(format!("unknown directive {name}"), at);
            }
        }
        Ok(())
    }

    fn transform(&mut self, f: impl FnOnce(Transform) -> Transform) {
        if self.attrs.active {
            self.attrs.ctm = f(self.attrs.ctm);
        }
    }

    fn camera_directive(&mut self, ty: &str, p: &Params, at: &str) -> std::result::Result<(), Step> {
        if self.world_begun {
            return Err(Step::Msg("Camera after WorldBegin".into()));
        }
        if ty != "perspective" {
            self.skip(format!("Camera \"{}\" (shown as a perspective camera)", clip(ty)), at);
        }
        if p.float("lensradius", 0.0) > 0.0 {
            self.skip("Camera \"lensradius\" (no depth of field: a pinhole)".into(), at);
        }
        if p.get("screenwindow").is_some() || p.get("frameaspectratio").is_some() {
            self.skip("Camera \"screenwindow\"/\"frameaspectratio\" (the film's aspect is used)".into(), at);
        }
        let camera_from_world = self.attrs.ctm;
        let world_from_pbrt = camera_from_world
            .inverse()
            .ok_or_else(|| Step::Msg("the camera transform is singular".into()))?;
        self.named_coords.insert("camera".into(), world_from_pbrt);
        let fov = p.float("fov", 90.0);
        if !(fov > 0.0 && fov < 180.0) {
            return Err(Step::Msg(format!("\"fov\" {fov}: expected between 0 and 180 degrees")));
        }
        self.camera = Some(ImportedCamera {
            name: "camera".into(),
            // pbrt looks down +z, we down -z; x and y agree.
            world_from_camera: world_from_pbrt * Transform::scale(Vec3::new(1.0, 1.0, -1.0)),
            fov_degrees: fov as f32,
            fov_axis: FovAxis::Shorter,
            aspect: None,
            znear: 0.0,
        });
        Ok(())
    }

    /// A spectrum parameter as RGB: `rgb`, `blackbody` (approximated), `spectrum` (the average
    /// of its samples; a named one grey), or a constant texture.
    fn spectrum(&mut self, p: &Params, name: &str, default: Vec3, at: &str) -> Vec3 {
        let Some(param) = p.get(name) else { return default };
        let v = match (param.ty.as_str(), &param.val) {
            ("rgb" | "color", Val::Nums(v)) if v.len() == 3 => {
                Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
            }
            ("float", Val::Nums(v)) if v.len() == 1 => grey(v[0] as f32),
            ("blackbody", Val::Nums(v)) if v.len() == 1 => blackbody(v[0]),
            ("spectrum", Val::Nums(v)) if v.len() >= 2 && v.len() % 2 == 0 => {
                grey((v.iter().skip(1).step_by(2).sum::<f64>() / (v.len() / 2) as f64) as f32)
            }
            ("spectrum", Val::Strs(s)) if !s.is_empty() => {
                let named = s[0].as_str();
                match metal(named) {
                    Some(c) => c,
                    None => {
                        self.skip(format!("spectrum \"{}\" (grey 0.5 used)", clip(named)), at);
                        grey(0.5)
                    }
                }
            }
            ("texture", Val::Strs(s)) if !s.is_empty() => match self.textures.get(&s[0]) {
                Some(Texture::Colour(c)) => *c,
                Some(Texture::Image { average, .. }) => *average,
                Some(Texture::Unknown) => grey(0.5),
                None => {
                    self.skip("a texture that is not defined (grey 0.5 used)".into(), at);
                    grey(0.5)
                }
            },
            (ty, _) => {
                self.skip(
                    format!("parameter \"{ty} {name}\" with values that are not a colour (default used)"),
                    at,
                );
                default
            }
        };
        if v.is_finite() {
            v
        } else {
            default
        }
    }

    fn material(&mut self, ty: &str, p: &Params, at: &str) -> Surface {
        let roughness = |p: &Params| {
            let r = p.float("roughness", p.float("uroughness", 0.0)).clamp(0.0, 1.0);
            let alpha = if p
                .get("remaproughness")
                .is_some_and(|q| matches!(&q.val, Val::Bools(b) if b == &[false]))
            {
                r
            } else {
                r.sqrt()
            }
            .max(0.05) as f32;
            (2.0 / (alpha * alpha) - 2.0).clamp(1.0, 1e4)
        };
        if p.get("displacement").is_some() || p.get("normalmap").is_some() {
            self.skip("displacement and normal maps".into(), at);
        }
        let m = match ty {
            "diffuse" => diffuse(self.spectrum(p, "reflectance", grey(0.5), at)),
            "diffusetransmission" => diffuse(self.spectrum(p, "reflectance", grey(0.25), at)),
            "coateddiffuse" => Material {
                specular: grey(0.04),
                shininess: roughness(p),
                ..diffuse(self.spectrum(p, "reflectance", grey(0.5), at))
            },
            "conductor" | "coatedconductor" => {
                let eta = if ty == "conductor" { "eta" } else { "conductor.eta" };
                let f0 = match p.get("reflectance") {
                    Some(_) => self.spectrum(p, "reflectance", grey(0.9), at),
                    None => match p.get(eta).map(|q| &q.val) {
                        Some(Val::Strs(s)) if !s.is_empty() => metal(&s[0]).unwrap_or(grey(0.9)),
                        _ => metal("metal-Cu-eta").expect("known"),
                    },
                };
                self.skip("conductors (shown as a Phong highlight of their colour)".into(), at);
                Material { diffuse: f0 * 0.1, specular: f0, shininess: roughness(p), ..diffuse(f0 * 0.1) }
            }
            "dielectric" | "thindielectric" => {
                self.skip("glass (dielectric: shown opaque, with a white highlight)".into(), at);
                Material { specular: Vec3::ONE, shininess: 1000.0, ..diffuse(grey(0.05)) }
            }
            "interface" | "" | "none" => return Surface::Interface,
            "mix" => {
                self.skip("Material \"mix\" (the first of its materials is shown)".into(), at);
                let first = match p.get("materials").map(|q| &q.val) {
                    Some(Val::Strs(s)) if !s.is_empty() => self.named_materials.get(&s[0]).copied(),
                    _ => None,
                };
                return first.map(|k| self.surfaces[k].clone()).unwrap_or(Surface::Shown(diffuse(grey(0.5))));
            }
            other => {
                self.skip(format!("Material \"{}\" (shown by its reflectance, or grey)", clip(other)), at);
                diffuse(self.spectrum(p, "reflectance", grey(0.5), at))
            }
        };
        // A reflectance given by an image texture: the image itself where a shape has texture
        // coordinates (as pbrt samples it), its average elsewhere.
        let image = match p.get("reflectance").map(|q| (&q.ty, &q.val)) {
            Some((ty, Val::Strs(s))) if ty == "texture" && !s.is_empty() => match self.textures.get(&s[0]) {
                Some(Texture::Image { file, scale, average }) if m.diffuse == *average => {
                    Some((file.clone(), *scale))
                }
                _ => None,
            },
            _ => None,
        };
        match image {
            Some((file, scale)) => {
                // The colours `material` took from the average, from the scale instead.
                let with = Material {
                    ambient: grey(scale),
                    diffuse: grey(scale),
                    texture: Some(TextureDef { source: file.display().to_string(), path: file }),
                    ..m.clone()
                };
                Surface::Textured { with, without: m }
            }
            None => Surface::Shown(m),
        }
    }

    fn texture(&mut self, class: &str, p: &Params, at: &str, from: &Path) -> Texture {
        match class {
            "constant" => Texture::Colour(self.spectrum(p, "value", grey(1.0), at)),
            "scale" => {
                let k = p.float("scale", 1.0) as f32;
                // A scaled image stays an image (pbrt's exports wrap their image maps so).
                let image = match p.get("tex").map(|q| (&q.ty, &q.val)) {
                    Some((ty, Val::Strs(s))) if ty == "texture" && !s.is_empty() => {
                        match self.textures.get(&s[0]) {
                            Some(Texture::Image { average, file, scale }) => Some(Texture::Image {
                                average: *average * k,
                                file: file.clone(),
                                scale: scale * k,
                            }),
                            _ => None,
                        }
                    }
                    _ => None,
                };
                image.unwrap_or_else(|| Texture::Colour(self.spectrum(p, "tex", grey(1.0), at) * k))
            }
            "imagemap" => {
                let Some(name) = p.string("filename") else {
                    self.skip("Texture \"imagemap\" without a filename".into(), at);
                    return Texture::Unknown;
                };
                let file = self.resolve(name, from);
                let avg = self.image_average(&file);
                let scale = p.float("scale", 1.0) as f32;
                match avg {
                    // Shown as an image only where a scene can decode its file; else by its average.
                    Some(c)
                        if texture_format(&file).is_some() && crate::texture::file_within_limits(&file) =>
                    {
                        Texture::Image { average: c * scale, file, scale }
                    }
                    Some(c) => {
                        self.skip(
                            "image textures scenes do not decode (not PNG, JPEG, TGA or EXR, or beyond 16384 a side or 1 GiB: shown as their average colour)".into(),
                            at,
                        );
                        Texture::Colour(c * scale)
                    }
                    None => {
                        self.skip(
                            format!(
                                "image textures that cannot be read here (\"{}\"; grey 0.5 used)",
                                clip(name)
                            ),
                            at,
                        );
                        Texture::Unknown
                    }
                }
            }
            other => {
                self.skip(format!("Texture \"{}\" (grey 0.5 used)", clip(other)), at);
                Texture::Unknown
            }
        }
    }

    /// The average colour of an image file (PNG, TGA or EXR), if it reads.
    fn image_average(&mut self, file: &Path) -> Option<Vec3> {
        if let Some(c) = self.image_averages.get(file) {
            return *c;
        }
        self.sources.insert(file.to_path_buf());
        let avg = (|| {
            let mut reader = image::ImageReader::open(file).ok()?.with_guessed_format().ok()?;
            let mut limits = image::Limits::default();
            limits.max_alloc = Some(1 << 30);
            reader.limits(limits);
            let img = reader.decode().ok()?;
            // 8- and 16-bit images are sRGB-encoded (pbrt's default encoding for them), float
            // ones linear: the average is of linear values, as textures are sampled.
            let srgb = !matches!(img.color(), image::ColorType::Rgb32F | image::ColorType::Rgba32F);
            let img = img.to_rgb32f();
            let n = (img.width() as f64 * img.height() as f64).max(1.0);
            let mut s = [0f64; 3];
            let decode = |c: f32| {
                if !srgb {
                    c as f64
                } else if c <= 0.04045 {
                    c as f64 / 12.92
                } else {
                    ((c as f64 + 0.055) / 1.055).powf(2.4)
                }
            };
            for px in img.pixels() {
                for (acc, &c) in s.iter_mut().zip(&px.0) {
                    *acc += decode(c);
                }
            }
            let c = Vec3::new((s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32);
            c.is_finite().then_some(c)
        })();
        self.image_averages.insert(file.to_path_buf(), avg);
        avg
    }

    fn light(&mut self, ty: &str, p: &Params, at: &str, from_file: &Path) -> std::result::Result<(), Step> {
        let ctm = self.attrs.ctm;
        let origin = |p: &Params, name: &str, d: Vec3| p.point3(name, d).map_err(Step::Msg);
        let (from, to) = (origin(p, "from", Vec3::ZERO)?, origin(p, "to", Vec3::new(0.0, 0.0, 1.0))?);
        let light = match ty {
            "point" | "goniometric" | "projection" => {
                if ty != "point" {
                    self.skip(format!("LightSource \"{ty}\" (shown as a point light)"), at);
                }
                let colour = light_colour(self.spectrum(p, "I", Vec3::ONE, at));
                lightdef(LightKind::Point { position: ctm.apply_point(from) }, colour)
            }
            "spot" => {
                let colour = light_colour(self.spectrum(p, "I", Vec3::ONE, at));
                let outer = p.float("coneangle", 30.0) as f32;
                let delta = p.float("conedelta", 5.0) as f32;
                if !(outer > 0.0 && outer < 180.0 && delta >= 0.0) {
                    return Err(Step::Msg(format!(
                        "spot light \"coneangle\" {outer} and \"conedelta\" {delta}: expected 0 < coneangle < 180, conedelta >= 0"
                    )));
                }
                let kind = LightKind::Spot {
                    position: ctm.apply_point(from),
                    direction: ctm.apply_vector(to - from),
                    inner_degrees: (outer - delta).max(0.0),
                    outer_degrees: outer,
                };
                lightdef(kind, colour)
            }
            "distant" => {
                let colour = light_colour(self.spectrum(p, "L", Vec3::ONE, at));
                lightdef(LightKind::Directional { direction: ctm.apply_vector(to - from) }, colour)
            }
            "infinite" => {
                let c = match p.string("filename") {
                    Some(name) => {
                        let file = self.resolve(name, from_file);
                        match self.image_average(&file) {
                            Some(c) => c,
                            None => {
                                self.skip(
                                    format!(
                                        "the infinite light's image {} (unreadable: shown as white)",
                                        clip(&file.display().to_string())
                                    ),
                                    at,
                                );
                                Vec3::ONE
                            }
                        }
                    }
                    None => self.spectrum(p, "L", Vec3::ONE, at),
                };
                // Radiance, as pbrt has it (times its `scale`): unlike the other lights, which
                // have no falloff here and are scaled to 1, an unshadowed surface of albedo `a`
                // under it shows `a L` in pbrt too.
                let colour = c * p.float("scale", 1.0) as f32;
                if !(colour.is_finite() && colour.x >= 0.0 && colour.y >= 0.0 && colour.z >= 0.0) {
                    return Err(Step::Msg(format!(
                        "the infinite light's radiance times its scale is {:?}: expected finite, not negative",
                        colour.to_array()
                    )));
                }
                LightDef {
                    kind: LightKind::Environment,
                    ambient: Vec3::ZERO,
                    diffuse: colour,
                    specular: Vec3::ZERO,
                }
            }
            other => {
                self.skip(format!("LightSource \"{}\"", clip(other)), at);
                return Ok(());
            }
        };
        let finite = |v: Vec3| v.is_finite();
        let ok = match light.kind {
            LightKind::Point { position } => finite(position),
            LightKind::Spot { position, direction, .. } => {
                finite(position) && finite(direction) && direction != Vec3::ZERO
            }
            LightKind::Directional { direction } => finite(direction) && direction != Vec3::ZERO,
            LightKind::Environment => true,
        };
        if !ok {
            return Err(Step::Msg("the light's place or direction is not finite or zero".into()));
        }
        self.lights.push(light);

        Ok(())
    }

    fn shape(&mut self, ty: &str, p: &Params, at: &str, from: &Path) -> std::result::Result<(), Step> {
        let (positions, normals, texcoords, triangles) = match ty {
            "trianglemesh" | "bilinearmesh" => {
                let group = if ty == "trianglemesh" { 3 } else { 4 };
                let positions =
                    p.points("P").map_err(Step::Msg)?.ok_or_else(|| Step::Msg("no \"P\"".into()))?;
                let normals = p.points("N").map_err(Step::Msg)?;
                if normals.as_ref().is_some_and(|n| n.len() != positions.len()) {
                    return Err(Step::Msg(format!(
                        "\"N\" has {} normals for {} points",
                        normals.map_or(0, |n| n.len()),
                        positions.len()
                    )));
                }
                let idx = match p.indices("indices", group, positions.len()).map_err(Step::Msg)? {
                    Some(i) => i,
                    None if positions.len() == group => (0..group as u32).collect(),
                    None => return Err(Step::Msg(format!("no \"indices\" for {} points", positions.len()))),
                };
                let triangles: Vec<[u32; 3]> = if group == 3 {
                    idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect()
                } else {
                    // A patch's corners are p00 p10 p01 p11.
                    idx.chunks_exact(4).flat_map(|q| [[q[0], q[1], q[3]], [q[0], q[3], q[2]]]).collect()
                };
                // pbrt's (u, v) has v up the image; ours (glTF's) down it.
                let texcoords = match p.nums("uv") {
                    None => None,
                    Some(v) if v.len() == 2 * positions.len() => {
                        Some(v.chunks_exact(2).map(|c| [c[0] as f32, 1.0 - c[1] as f32]).collect::<Vec<_>>())
                    }
                    Some(v) => {
                        return Err(Step::Msg(format!(
                            "\"uv\" has {} values for {} points (expected two per point)",
                            v.len(),
                            positions.len()
                        )))
                    }
                };
                (positions, normals, texcoords, triangles)
            }
            "plymesh" => {
                let name = p.string("filename").ok_or_else(|| Step::Msg("no \"filename\"".into()))?;
                let file = self.resolve(name, from);
                self.sources.insert(file.clone());
                let bytes = read_maybe_gz(&file, MAX_PBRT_BYTES)
                    .map_err(|e| Step::Msg(format!("\"{name}\": {e}")))?;
                let model = ply::parse_ply(&file, &bytes).map_err(|e| Step::Msg(e.to_string()))?;
                if p.get("displacement").is_some() {
                    self.skip("plymesh \"displacement\" (the mesh is not displaced)".into(), at);
                }
                let mut positions = Vec::new();
                let mut normals = Some(Vec::new());
                let mut texcoords = Some(Vec::new());
                let mut triangles = Vec::new();
                for m in model.meshes {
                    let base = positions.len() as u32;
                    triangles.extend(m.triangles.iter().map(|t| t.map(|i| i + base)));
                    match (&mut normals, m.normals) {
                        (Some(n), Some(mn)) => n.extend(mn),
                        (Some(_), None) => normals = None,
                        _ => {}
                    }
                    // The PLY reader gives them in our convention already.
                    match (&mut texcoords, m.texcoords) {
                        (Some(t), Some(mt)) => t.extend(mt),
                        (Some(_), None) => texcoords = None,
                        _ => {}
                    }
                    positions.extend(m.positions);
                }
                (positions, normals, texcoords, triangles)
            }
            other => {
                self.skip(format!("Shape \"{}\"", clip(other)), at);
                return Ok(());
            }
        };
        if p.get("alpha").is_some() {
            self.skip("alpha cut-outs (surfaces are opaque)".into(), at);
        }
        self.add_mesh(positions, normals, texcoords, triangles, at)
    }

    /// A shape's triangles into the object being defined (or the world), in its material.
    fn add_mesh(
        &mut self,
        positions: Vec<Vec3>,
        normals: Option<Vec<Vec3>>,
        texcoords: Option<Vec<[f32; 2]>>,
        triangles: Vec<[u32; 3]>,
        at: &str,
    ) -> std::result::Result<(), Step> {
        let surface = self.attrs.material;
        let (material, texcoords) = match &self.surfaces[surface] {
            Surface::Shown(m) => (m.clone(), None),
            Surface::Textured { with, without } => match texcoords {
                Some(t) => (with.clone(), Some(t)),
                None => {
                    let m = without.clone();
                    self.skip(
                        "image textures on shapes without texture coordinates (shown as the image's average colour)"
                            .into(),
                        at,
                    );
                    (m, None)
                }
            },
            Surface::Interface => {
                self.skip("shapes of material \"interface\" (medium boundaries; left out)".into(), at);
                return Ok(());
            }
        };
        if triangles.is_empty() {
            return Ok(());
        }
        let ctm = self.attrs.ctm;
        let positions: Vec<Vec3> = positions.iter().map(|&q| ctm.apply_point(q)).collect();
        if let Some(k) = positions.iter().position(|q| !q.is_finite()) {
            return Err(Step::Msg(format!("point {k} is not finite once transformed")));
        }
        let normals = match normals {
            Some(n) => {
                let inv =
                    ctm.inverse().ok_or_else(|| Step::Msg("a shape under a singular transform".into()))?;
                Some(n.iter().map(|&v| Transform::apply_normal_with_inverse(&inv, v)).collect::<Vec<_>>())
            }
            None => None,
        };
        let key = (
            surface,
            self.attrs.area.map(|e| [e.x.to_bits(), e.y.to_bits(), e.z.to_bits()]),
            texcoords.is_some(),
        );
        let fin = match self.final_of.get(&key) {
            Some(&k) => k,
            None => {
                let mut m = material.clone();
                if let Some(e) = self.attrs.area {
                    m.emission = e;
                }
                m.name = format!("m{}", self.finals.len());
                self.finals.push(m);
                self.final_of.insert(key, self.finals.len() - 1);
                self.finals.len() - 1
            }
        };
        let obj = match self.current {
            Some(k) => &mut self.objects[k],
            None => &mut self.world,
        };
        let list = obj.meshes.entry(fin).or_default();
        if list.last().is_none_or(|m| m.positions.len() + positions.len() > MESH_VERTICES) {
            list.push(ImportedMesh {
                name: format!("{}-m{fin}", obj.name),
                texcoords: None,
                material: Some(format!("m{fin}")),
                ..Default::default()
            });
        }
        let mesh = list.last_mut().expect("pushed");
        let base = mesh.positions.len() as u32;
        // A part without normals is shaded flat, as pbrt shades it: zero normals, which shading
        // replaces by the geometric one.
        let part_normals = normals.unwrap_or_else(|| vec![Vec3::ZERO; positions.len()]);
        mesh.normals.get_or_insert_with(Vec::new).extend(part_normals);
        // Every part of a textured final material has coordinates; of another, none are kept.
        if let Some(t) = texcoords {
            mesh.texcoords.get_or_insert_with(Vec::new).extend(t);
        }
        mesh.triangles.extend(triangles.iter().map(|t| t.map(|i| i + base)));
        mesh.positions.extend(positions);
        Ok(())
    }

    fn finish(mut self, path: &Path) -> Result<ImportedScene> {
        if self.current.is_some() {
            return Err(Error::in_file(path, "the file ends inside ObjectBegin (no ObjectEnd)"));
        }
        let mut out = ImportedScene { bounds: Aabb::EMPTY, ..Default::default() };
        out.sources = std::iter::once(path.to_path_buf()).chain(std::mem::take(&mut self.sources)).collect();
        let mut finals = std::mem::take(&mut self.finals);
        // Textured materials' images, read once each (they decoded for their averages already).
        let mut images: HashMap<PathBuf, Option<super::ImportedTexture>> = HashMap::new();
        for m in &mut finals {
            let Some(t) = &m.texture else { continue };
            let image = images.entry(t.path.clone()).or_insert_with(|| image_file(&t.path)).clone();
            if image.is_none() {
                self.skip(
                    format!("the image texture {} (not PNG, JPEG, TGA or EXR: not shown)", clip(&t.source)),
                    &t.source,
                );
                m.texture = None;
            }
        }
        let model = |b: ObjectBuild| {
            let meshes: Vec<ImportedMesh> = b.meshes.into_values().flatten().collect();
            let mut used: Vec<usize> = b_materials(&meshes);
            used.dedup();
            let materials: Vec<Material> = used.iter().map(|&k| finals[k].clone()).collect();
            let textures = materials
                .iter()
                .filter_map(|m| {
                    let t = images.get(&m.texture.as_ref()?.path)?.clone()?;
                    Some((m.name.clone(), t))
                })
                .collect();
            let materials = materials.into_iter().map(|m| Material { texture: None, ..m }).collect();
            (b.name, ImportedModel { meshes, materials, textures, warnings: Vec::new() })
        };
        let mut object_index = vec![None; self.objects.len()];
        let mut boxes = Vec::new();
        for (k, b) in std::mem::take(&mut self.objects).into_iter().enumerate() {
            if b.meshes.is_empty() {
                continue;
            }
            let (name, m) = model(b);
            boxes.push(Aabb::from_points(m.meshes.iter().flat_map(|m| m.positions.iter().copied())));
            object_index[k] = Some(out.objects.len());
            out.objects.push((name, m));
        }
        let mut empty = 0u64;
        let mut singular = 0u64;
        for (k, t) in &self.instances {
            let Some(obj) = object_index[*k] else {
                empty += 1;
                continue;
            };
            if t.inverse().is_none() {
                singular += 1;
                continue;
            }
            out.bounds = out.bounds.union(&t.apply_aabb(&boxes[obj]));
            out.instances.push((obj, *t));
        }
        if !self.world.meshes.is_empty() {
            let (name, m) = model(std::mem::take(&mut self.world));
            out.bounds = out
                .bounds
                .union(&Aabb::from_points(m.meshes.iter().flat_map(|m| m.positions.iter().copied())));
            out.instances.push((out.objects.len(), Transform::IDENTITY));
            out.objects.push((name, m));
        }
        let mut warnings: Vec<String> = Vec::new();
        if empty > 0 {
            warnings.push(format!("{empty} ObjectInstances of objects without triangles are left out"));
        }
        if singular > 0 {
            warnings.push(format!("{singular} ObjectInstances with a singular transform are left out"));
        }
        for (what, s) in &self.skipped {
            warnings.push(format!(
                "{what}: {} time{}, first at {}",
                s.count,
                if s.count == 1 { "" } else { "s" },
                s.first
            ));
        }
        out.cameras.extend(self.camera);
        out.lights = self.lights;
        out.resolution = self.resolution;
        out.samples_per_pixel = self.samples;
        out.warnings = warnings;
        Ok(out)
    }
}

/// The material indices a list of meshes names (`m{k}`), sorted.
fn b_materials(meshes: &[ImportedMesh]) -> Vec<usize> {
    let mut v: Vec<usize> =
        meshes.iter().filter_map(|m| m.material.as_deref()?.strip_prefix('m')?.parse().ok()).collect();
    v.sort_unstable();
    v
}

/// Why a directive failed: a message for the directive's line, or an error of its own (from
/// an included file, say).
enum Step {
    Msg(String),
    Err(Error),
}

fn describe(t: &Tok) -> String {
    match t {
        Tok::Word(w) => format!("\"{}\"", clip(w)),
        Tok::Str(s) => format!("the string \"{}\"", clip(s)),
        Tok::Num(v) => format!("the number {v}"),
        Tok::Open => "[".into(),
        Tok::Close => "]".into(),
    }
}

/// A bracketed list after its `[` (on line `open`): all numbers, all strings or all bools.
fn list(lx: &mut Lexer, open: u32) -> std::result::Result<Val, (u32, String)> {
    let mut nums = Vec::new();
    let mut strs = Vec::new();
    let mut bools = Vec::new();
    loop {
        let Some((t, line)) = lx.next()? else {
            return Err((open, "the file ends inside the [ list that starts here".into()));
        };
        match t {
            Tok::Close => break,
            Tok::Num(v) if strs.is_empty() && bools.is_empty() => nums.push(v),
            Tok::Str(s) if nums.is_empty() && bools.is_empty() => strs.push(s),
            Tok::Word(w) if (w == "true" || w == "false") && nums.is_empty() && strs.is_empty() => {
                bools.push(w == "true")
            }
            Tok::Word(w) => return Err((line, format!("\"{}\" inside a [ list (a missing ]?)", clip(&w)))),
            other => return Err((line, format!("{} in a list of another kind", describe(&other)))),
        }
    }
    Ok(if !strs.is_empty() {
        Val::Strs(strs)
    } else if !bools.is_empty() {
        Val::Bools(bools)
    } else {
        Val::Nums(nums)
    })
}

/// The normal-incidence reflectance of pbrt's named metals (`metal-Cu-eta` and the like).
fn metal(name: &str) -> Option<Vec3> {
    let m = name.strip_prefix("metal-")?.split('-').next()?;
    Some(match m {
        "Cu" => Vec3::new(0.955, 0.638, 0.538),
        "Au" => Vec3::new(1.0, 0.766, 0.336),
        "Ag" => Vec3::new(0.972, 0.960, 0.915),
        "Al" => Vec3::new(0.913, 0.922, 0.924),
        "CuZn" => Vec3::new(0.910, 0.778, 0.423),
        "MgO" | "TiO2" => Vec3::new(0.9, 0.9, 0.9),
        _ => Vec3::splat(0.9),
    })
}

/// A blackbody's colour at `kelvin`, normalised to its largest component (Tanner Helland's fit
/// of the CIE data, good to a few percent from 1,000 to 40,000 K).
fn blackbody(kelvin: f64) -> Vec3 {
    let t = (kelvin / 100.0).clamp(10.0, 400.0);
    let r = if t <= 66.0 { 255.0 } else { 329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2) };
    let g = if t <= 66.0 {
        99.470_802_586_1 * t.ln() - 161.119_568_166_1
    } else {
        288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
    };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
    };
    light_colour(Vec3::new(
        r.clamp(0.0, 255.0) as f32,
        g.clamp(0.0, 255.0) as f32,
        b.clamp(0.0, 255.0) as f32,
    ))
}
