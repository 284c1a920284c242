//! Shared helpers for the three XML formats: strict element and attribute checks that report
//! `file:line:column`, numbers, colours and transform chains.

use crate::transform_chain::{TransformChain, TransformOp};
use crate::{Error, Result};
use coray_geom::Vec3;
use roxmltree::{Document, Node};
use std::path::Path;

/// The largest XML file the readers accept (object files of big meshes hold one grid cell per
/// voxel, so they can be tens of megabytes).
pub const MAX_XML_BYTES: u64 = 1 << 30;

pub(crate) struct Xml<'a, 'input> {
    pub path: &'a Path,
    pub doc: &'a Document<'input>,
    /// The last byte offset [`Xml::line`] was asked for and its line: asked in document order,
    /// each element's line costs the newlines since the last one, not a scan from the start
    /// (a scene of 35,000 instances took 20 s that way).
    cursor: std::cell::Cell<(usize, u32)>,
}

pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = crate::error::read_limited(path, MAX_XML_BYTES)?;
    String::from_utf8(bytes).map_err(|e| {
        let off = e.utf8_error().valid_up_to() as u64;
        Error::at_byte(path, off, "the file is not valid UTF-8 text")
    })
}

pub(crate) fn parse_doc<'i>(path: &Path, text: &'i str) -> Result<Document<'i>> {
    let opt = roxmltree::ParsingOptions { allow_dtd: false, nodes_limit: 50_000_000, ..Default::default() };
    Document::parse_with_options(text, opt).map_err(|e| {
        let p = e.pos();
        Error::at_line(path, p.row, p.col, format!("not well-formed XML: {e}"))
    })
}

/// Parses `text` as XML whose root element is `name` with only the attributes `attrs`, and
/// hands the document and the root to `body`.
pub(crate) fn with_root<'i, T>(
    path: &Path,
    text: &'i str,
    name: &str,
    attrs: &[&str],
    body: impl for<'a> FnOnce(Xml<'a, 'i>, Node<'a, 'i>) -> Result<T>,
) -> Result<T> {
    let doc = parse_doc(path, text)?;
    let x = Xml { path, doc: &doc, cursor: std::cell::Cell::new((0, 1)) };
    let root = x.root(name)?;
    x.check_attrs(root, attrs)?;
    body(x, root)
}

/// Reads the file at `path` as text and parses it with `parse`.
pub(crate) fn read<T>(path: &Path, parse: impl FnOnce(&Path, &str) -> Result<T>) -> Result<T> {
    parse(path, &read_text(path)?)
}

impl<'a, 'i> Xml<'a, 'i> {
    pub fn err_at(&self, pos: usize, msg: impl Into<String>) -> Error {
        let p = self.doc.text_pos_at(pos);
        Error::at_line(self.path, p.row, p.col, msg)
    }

    /// The root's `version` attribute: 1 where it has none, else a number from 1 to `newest`.
    pub fn version(&self, root: Node, newest: u32) -> Result<u32> {
        let Some(v) = root.attribute("version") else { return Ok(1) };
        match v.trim().parse::<u32>() {
            Ok(n) if (1..=newest).contains(&n) => Ok(n),
            _ => Err(self.err(
                root,
                format!(
                    "{} version \"{v}\": this reader knows versions 1 to {newest}",
                    root.tag_name().name()
                ),
            )),
        }
    }

    /// The line `node` starts on.
    pub fn line(&self, node: Node) -> u32 {
        let pos = node.range().start;
        let (mut at, mut line) = self.cursor.get();
        if pos < at {
            (at, line) = (0, 1);
        }
        let text = self.doc.input_text().as_bytes();
        let pos = pos.min(text.len());
        line += text[at..pos].iter().filter(|&&b| b == b'\n').count() as u32;
        self.cursor.set((pos, line));
        line
    }

    pub fn err(&self, node: Node, msg: impl Into<String>) -> Error {
        self.err_at(node.range().start, msg)
    }

    /// The root element, which must be named `name`.
    pub fn root(&self, name: &str) -> Result<Node<'a, 'i>> {
        let root = self.doc.root_element();
        if root.tag_name().name() != name {
            return Err(self.err(
                root,
                format!("expected the root element <{name}>, found <{}>", root.tag_name().name()),
            ));
        }
        Ok(root)
    }

    /// The element children of `node`; any non-whitespace text among them is an error.
    pub fn elements(&self, node: Node<'a, 'i>) -> Result<Vec<Node<'a, 'i>>> {
        let mut out = Vec::new();
        for c in node.children() {
            if c.is_element() {
                out.push(c);
            } else if c.is_text() && c.text().is_some_and(|t| !t.trim().is_empty()) {
                return Err(self.err(c, format!("unexpected text inside <{}>", node.tag_name().name())));
            }
        }
        Ok(out)
    }

    /// Checks that every attribute of `node` is in `allowed` (catches misspellings).
    pub fn check_attrs(&self, node: Node, allowed: &[&str]) -> Result<()> {
        for a in node.attributes() {
            if !allowed.contains(&a.name()) {
                return Err(self.err_at(
                    a.range().start,
                    format!(
                        "unknown attribute '{}' on <{}>; expected one of: {}",
                        a.name(),
                        node.tag_name().name(),
                        allowed.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    pub fn unknown_element(&self, node: Node, parent: &str, allowed: &[&str]) -> Error {
        self.err(
            node,
            format!(
                "unknown element <{}> in <{parent}>; expected one of: {}",
                node.tag_name().name(),
                allowed.iter().map(|a| format!("<{a}>")).collect::<Vec<_>>().join(", ")
            ),
        )
    }

    pub fn attr<'n>(&self, node: Node<'n, 'i>, name: &str) -> Result<&'n str> {
        node.attribute(name).ok_or_else(|| {
            self.err(node, format!("<{}> needs the attribute '{name}'", node.tag_name().name()))
        })
    }

    fn attr_pos(&self, node: Node, name: &str) -> usize {
        node.attributes().find(|a| a.name() == name).map(|a| a.range().start).unwrap_or(node.range().start)
    }

    pub fn attr_f64(&self, node: Node, name: &str) -> Result<f64> {
        let s = self.attr(node, name)?;
        let v: f64 = s.trim().parse().map_err(|_| {
            self.err_at(
                self.attr_pos(node, name),
                format!("attribute '{name}' must be a number, found \"{s}\""),
            )
        })?;
        if !v.is_finite() {
            return Err(self.err_at(
                self.attr_pos(node, name),
                format!("attribute '{name}' must be finite, found \"{s}\""),
            ));
        }
        Ok(v)
    }

    pub fn attr_f32(&self, node: Node, name: &str) -> Result<f32> {
        let v = self.attr_f64(node, name)?;
        if v.abs() > f32::MAX as f64 {
            return Err(
                self.err_at(self.attr_pos(node, name), format!("attribute '{name}' is out of f32 range"))
            );
        }
        Ok(v as f32)
    }

    pub fn attr_u32(&self, node: Node, name: &str) -> Result<u32> {
        let s = self.attr(node, name)?;
        s.trim().parse().map_err(|_| {
            self.err_at(
                self.attr_pos(node, name),
                format!("attribute '{name}' must be a whole number from 0 to {}, found \"{s}\"", u32::MAX),
            )
        })
    }

    pub fn attr_vec3(&self, node: Node, names: [&str; 3]) -> Result<Vec3> {
        Ok(Vec3::new(
            self.attr_f32(node, names[0])?,
            self.attr_f32(node, names[1])?,
            self.attr_f32(node, names[2])?,
        ))
    }

    /// A `<color name=".." r g b>` element: its name and value.
    pub fn color<'n>(&self, node: Node<'n, 'i>) -> Result<(&'n str, Vec3)> {
        self.check_attrs(node, &["name", "r", "g", "b"])?;
        let name = self.attr(node, "name")?;
        Ok((name, self.attr_vec3(node, ["r", "g", "b"])?))
    }

    /// A grid resolution `<grid i j k>`, each at least 1 and at most `max_axis`, their product at
    /// most `max_voxels`.
    pub fn grid_dims(&self, node: Node, max_axis: u32, max_voxels: u64) -> Result<[u32; 3]> {
        let d = [self.attr_u32(node, "i")?, self.attr_u32(node, "j")?, self.attr_u32(node, "k")?];
        if d.iter().any(|&v| v == 0 || v > max_axis) {
            return Err(self.err(
                node,
                format!("grid resolution {}x{}x{}: each must be from 1 to {max_axis}", d[0], d[1], d[2]),
            ));
        }
        let n = d[0] as u64 * d[1] as u64 * d[2] as u64;
        if n > max_voxels {
            return Err(self.err(node, format!("grid of {n} voxels is more than the {max_voxels} allowed")));
        }
        Ok(d)
    }

    /// Reads a `<transform>` element.
    pub fn transform_op(&self, node: Node) -> Result<TransformOp> {
        let ty = self.attr(node, "type")?;
        match ty {
            "translate" => {
                self.check_attrs(node, &["type", "x", "y", "z"])?;
                Ok(TransformOp::Translate(self.attr_vec3(node, ["x", "y", "z"])?))
            }
            "rotate" => {
                self.check_attrs(node, &["type", "x", "y", "z", "degrees"])?;
                let axis = self.attr_vec3(node, ["x", "y", "z"])?;
                let degrees = self.attr_f32(node, "degrees")?;
                if axis == Vec3::ZERO {
                    return Err(self.err(node, "rotate needs a non-zero axis (x, y, z)"));
                }
                Ok(TransformOp::Rotate { axis, degrees })
            }
            "scale" => {
                self.check_attrs(node, &["type", "x", "y", "z"])?;
                let s = self.attr_vec3(node, ["x", "y", "z"])?;
                if s.x == 0.0 || s.y == 0.0 || s.z == 0.0 {
                    return Err(self.err(node, "scale factors must be non-zero"));
                }
                Ok(TransformOp::Scale(s))
            }
            "invert" => {
                self.check_attrs(node, &["type"])?;
                Ok(TransformOp::Invert)
            }
            "matrix" => {
                self.check_attrs(node, &["type", "m"])?;
                let text = self.attr(node, "m")?;
                let bad = |what: String| Err(self.err_at(self.attr_pos(node, "m"), what));
                let mut v = Vec::with_capacity(12);
                for w in text.split_whitespace() {
                    match w.parse::<f32>() {
                        Ok(x) if x.is_finite() && v.len() < 12 => v.push(x),
                        Ok(x) if x.is_finite() => {
                            return bad("matrix needs 12 numbers (3 rows of 4), got more".into())
                        }
                        _ => return bad(format!("matrix: \"{w}\" is not a finite number")),
                    }
                }
                if v.len() != 12 {
                    return bad(format!("matrix needs 12 numbers (3 rows of 4), got {}", v.len()));
                }
                let rows: [[f32; 4]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c]));
                let t = coray_geom::Transform::from_rows(rows.map(|row| row.map(f64::from)));
                if t.inverse().is_none() {
                    return bad("matrix is singular (its 3 x 3 part has no inverse)".into());
                }
                Ok(TransformOp::Matrix(rows))
            }
            other => Err(self.err(
                node,
                format!(
                    "unknown transform type \"{other}\"; expected translate, rotate, scale, invert or matrix"
                ),
            )),
        }
    }

    /// Reads the `<transform>` children of `node` (other children are an error unless their
    /// names are in `others`, in which case they are returned for the caller).
    pub fn transform_chain(
        &self,
        node: Node<'a, 'i>,
        others: &[&str],
    ) -> Result<(TransformChain, Vec<Node<'a, 'i>>)> {
        let mut chain = TransformChain::default();
        let mut rest = Vec::new();
        for c in self.elements(node)? {
            let name = c.tag_name().name();
            if name == "transform" {
                chain.ops.push(self.transform_op(c)?);
                if chain.matrix().is_none() {
                    return Err(
                        self.err(c, "the transform chain up to here is singular and cannot be inverted")
                    );
                }
            } else if others.contains(&name) {
                rest.push(c);
            } else {
                let mut allowed = vec!["transform"];
                allowed.extend_from_slice(others);
                return Err(self.unknown_element(c, node.tag_name().name(), &allowed));
            }
        }
        Ok((chain, rest))
    }
}

/// Escapes text for an XML attribute value.
pub(crate) fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c => o.push(c),
        }
    }
    o
}

/// Resolves a path named in file `base` relative to that file's folder.
pub(crate) fn resolve(base: &Path, rel: &str) -> std::path::PathBuf {
    let p = Path::new(rel);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.parent().unwrap_or(Path::new("")).join(p)
    }
}

pub(crate) fn write_chain(out: &mut String, chain: &TransformChain, indent: &str) {
    use std::fmt::Write;
    for op in &chain.ops {
        let _ = match op {
            TransformOp::Translate(t) => {
                writeln!(
                    out,
                    "{indent}<transform type=\"translate\" x=\"{}\" y=\"{}\" z=\"{}\" />",
                    t.x, t.y, t.z
                )
            }
            TransformOp::Rotate { axis, degrees } => writeln!(
                out,
                "{indent}<transform type=\"rotate\" x=\"{}\" y=\"{}\" z=\"{}\" degrees=\"{}\" />",
                axis.x, axis.y, axis.z, degrees
            ),
            TransformOp::Scale(s) => {
                writeln!(
                    out,
                    "{indent}<transform type=\"scale\" x=\"{}\" y=\"{}\" z=\"{}\" />",
                    s.x, s.y, s.z
                )
            }
            TransformOp::Invert => writeln!(out, "{indent}<transform type=\"invert\" />"),
            TransformOp::Matrix(r) => {
                let m: Vec<String> = r.iter().flatten().map(|x| x.to_string()).collect();
                writeln!(out, "{indent}<transform type=\"matrix\" m=\"{}\" />", m.join(" "))
            }
        };
    }
}
