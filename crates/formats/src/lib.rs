//! coray's file formats, each with a reader and a writer (see `docs/formats.md` for the
//! byte-by-byte and element-by-element description):
//!
//! - the thesis's XML files (appendix C): [`view`] definitions, [`scene`] definitions and
//!   [`object`] definitions, read strictly (a misspelt element or attribute is an error naming
//!   `file:line:column`), with transform chains ([`TransformChain`]);
//! - the binary [`blob`] holding one mesh's triangles in voxel order, versioned and
//!   checksummed, read through a memory map;
//! - the [`hdfb`] float framebuffer, [`npy`] arrays for the ray-query interface, and 8-bit
//!   [`image`] output (PNG, TGA) plus OpenEXR;
//! - the binary [`instances`] table a scene file may name for millions of instances;
//! - importers for `.3ds`, `.obj` and `.ply` ([`import`]).
//!
//! Resource paths are resolved relative to the file that names them. Every output is written
//! to a temporary file and renamed into place ([`atomic`]).
//!
//! ```
//! use coray_formats::view::parse_view;
//! let v = parse_view(std::path::Path::new("dragon.view"), r#"<view>
//!   <buffer width="800" height="600" />
//!   <camera fov="70.0" near="4" multisample="2">
//!     <transform type="translate" x="0" y="0" z="-480.0" />
//!   </camera>
//!   <output file="dragon.hdfb" />
//! </view>"#).unwrap();
//! assert_eq!((v.width, v.height, v.samples_per_side()), (800, 600, 4));
//! ```

pub mod atomic;
pub mod binary;
pub mod blob;
mod error;
pub mod hdfb;
pub mod image;
pub mod import;
pub mod instances;
pub mod npy;
pub mod object;
pub mod scene;
pub mod texture;
mod transform_chain;
pub mod view;
mod xml;

pub use error::{read_limited, Error, Location, Result};
pub use transform_chain::{TransformChain, TransformOp};
