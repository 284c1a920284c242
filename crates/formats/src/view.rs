//! The view definition (thesis appendix C.1).

use crate::transform_chain::TransformChain;
use crate::xml;
use crate::Result;
use coray_geom::Transform;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The largest framebuffer side the reader accepts.
pub const MAX_BUFFER_SIDE: u32 = 65536;
/// The largest framebuffer the reader accepts, in pixels (1.5 GiB of RGB floats).
pub const MAX_BUFFER_PIXELS: u64 = 1 << 27;

/// A view: framebuffer size, camera and output file.
///
/// Camera convention (the thesis's, which is OpenGL's): the transform chain is
/// `camera_from_world` (a view matrix applied to world points in order); in camera space the
/// eye is at the origin looking down `-z`, `+y` is up and `+x` is right. `fov` is the full
/// vertical field of view in degrees; `near` is the distance along the view axis before which
/// nothing is seen.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewDef {
    pub width: u32,
    pub height: u32,
    pub fov: f32,
    pub near: f32,
    /// 0, 1 or 2: 1, 4 or 16 samples per pixel.
    pub multisample: u32,
    pub camera: TransformChain,
    /// The output file as written in the view file.
    pub output: Option<String>,
    /// `output` resolved relative to the view file.
    pub output_path: Option<PathBuf>,
}

impl ViewDef {
    /// Samples per pixel along one side of the pixel: 1, 2 or 4.
    pub fn samples_per_side(&self) -> u32 {
        1 << self.multisample
    }

    pub fn camera_from_world(&self) -> Transform {
        // Validated when read; a programmatically built chain that is singular is a bug.
        self.camera.matrix().expect("camera transform chain is singular")
    }
}

/// Reads a view file.
pub fn read_view(path: &Path) -> Result<ViewDef> {
    xml::read(path, parse_view)
}

/// Parses view XML; `path` names the file in errors and anchors relative paths.
pub fn parse_view(path: &Path, text: &str) -> Result<ViewDef> {
    xml::with_root(path, text, "view", &[], |x, root| {
        let mut buffer = None;
        let mut camera = None;
        let mut output = None;
        for e in x.elements(root)? {
            let dup = |what: &str| x.err(e, format!("<{what}> appears more than once in <view>"));
            match e.tag_name().name() {
                "buffer" => {
                    if buffer.is_some() {
                        return Err(dup("buffer"));
                    }
                    x.check_attrs(e, &["width", "height"])?;
                    let w = x.attr_u32(e, "width")?;
                    let h = x.attr_u32(e, "height")?;
                    if w == 0 || h == 0 || w > MAX_BUFFER_SIDE || h > MAX_BUFFER_SIDE {
                        return Err(x.err(
                            e,
                            format!("buffer {w}x{h}: width and height must be from 1 to {MAX_BUFFER_SIDE}"),
                        ));
                    }
                    if w as u64 * h as u64 > MAX_BUFFER_PIXELS {
                        return Err(x.err(
                            e,
                            format!("buffer {w}x{h} has more than the {MAX_BUFFER_PIXELS} pixels allowed"),
                        ));
                    }
                    buffer = Some((w, h));
                }
                "camera" => {
                    if camera.is_some() {
                        return Err(dup("camera"));
                    }
                    x.check_attrs(e, &["fov", "near", "multisample"])?;
                    let fov = x.attr_f32(e, "fov")?;
                    if !(fov > 0.0 && fov < 180.0) {
                        return Err(x.err(e, format!("fov {fov}: must be between 0 and 180 degrees")));
                    }
                    let near = match e.attribute("near") {
                        Some(_) => x.attr_f32(e, "near")?,
                        None => 0.0,
                    };
                    if near < 0.0 {
                        return Err(x.err(e, "near must not be negative"));
                    }
                    let ms = match e.attribute("multisample") {
                        Some(_) => x.attr_u32(e, "multisample")?,
                        None => 0,
                    };
                    if ms > 2 {
                        return Err(x.err(
                            e,
                            format!("multisample {ms}: expected 0, 1 or 2 (1, 4 or 16 samples per pixel)"),
                        ));
                    }
                    let (chain, _) = x.transform_chain(e, &[])?;
                    camera = Some((fov, near, ms, chain));
                }
                "output" => {
                    if output.is_some() {
                        return Err(dup("output"));
                    }
                    x.check_attrs(e, &["file"])?;
                    output = Some(x.attr(e, "file")?.to_string());
                }
                _ => return Err(x.unknown_element(e, "view", &["buffer", "camera", "output"])),
            }
        }
        let (width, height) =
            buffer.ok_or_else(|| x.err(root, "<view> needs a <buffer width height> element"))?;
        let (fov, near, multisample, camera) =
            camera.ok_or_else(|| x.err(root, "<view> needs a <camera fov> element"))?;
        let output_path = output.as_deref().map(|o| xml::resolve(path, o));
        Ok(ViewDef { width, height, fov, near, multisample, camera, output, output_path })
    })
}

/// Serialises a view.
pub fn view_to_string(v: &ViewDef) -> String {
    let mut s = String::from("<?xml version=\"1.0\" ?>\n<view>\n");
    let _ = writeln!(s, "  <buffer width=\"{}\" height=\"{}\" />", v.width, v.height);
    let _ = writeln!(s, "  <camera fov=\"{}\" near=\"{}\" multisample=\"{}\">", v.fov, v.near, v.multisample);
    xml::write_chain(&mut s, &v.camera, "    ");
    s.push_str("  </camera>\n");
    if let Some(o) = &v.output {
        let _ = writeln!(s, "  <output file=\"{}\" />", xml::escape(o));
    }
    s.push_str("</view>\n");
    s
}

/// Writes a view file atomically.
pub fn write_view(path: &Path, v: &ViewDef) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, view_to_string(v).as_bytes())
}
