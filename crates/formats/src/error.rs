use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file something went wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// A text position, both 1-based.
    Line { line: u32, col: u32 },
    /// A byte offset from the start of a binary file.
    Byte(u64),
    /// The file as a whole (its size, say).
    File,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line { line, col } => write!(f, "line {line}, column {col}"),
            Location::Byte(b) => write!(f, "byte {b}"),
            Location::File => write!(f, "file"),
        }
    }
}

/// Every error a reader or writer in this crate returns: the file, where in it, and what was
/// expected. Nothing in this crate panics on bad input.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {err}", path.display())]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{}: {location}: {message}", path.display())]
    Parse { path: PathBuf, location: Location, message: String },
}

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io { path: path.to_path_buf(), err: source }
    }

    pub fn at_line(path: &Path, line: u32, col: u32, message: impl Into<String>) -> Error {
        Error::Parse {
            path: path.to_path_buf(),
            location: Location::Line { line, col },
            message: message.into(),
        }
    }

    pub fn at_byte(path: &Path, offset: u64, message: impl Into<String>) -> Error {
        Error::Parse { path: path.to_path_buf(), location: Location::Byte(offset), message: message.into() }
    }

    pub fn in_file(path: &Path, message: impl Into<String>) -> Error {
        Error::Parse { path: path.to_path_buf(), location: Location::File, message: message.into() }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Error::Io { path, .. } | Error::Parse { path, .. } => path,
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// Reads a whole file, refusing files larger than `limit` bytes before reading them.
pub fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.len() > limit {
        return Err(Error::in_file(
            path,
            format!("file is {} bytes, more than the {} this reader accepts", meta.len(), limit),
        ));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}
