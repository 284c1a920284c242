//! Writing outputs so that an interrupted run never leaves a half-written file that looks
//! whole: data goes to a temporary file in the same folder, is flushed, then renamed into place.

use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes a file through `write`, atomically: either the old file (or none) or the complete new one.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut dyn Write) -> std::io::Result<()>,
{
    let mut f = AtomicFile::create(path)?;
    let w = f.w.as_mut().expect("writer present until commit");
    write(w).map_err(|e| Error::io(path, e))?;
    f.commit()
}

/// A file written in several steps, atomically: the data goes to a temporary file next to
/// `path`; [`AtomicFile::commit`] flushes it and renames it into place, and dropping it without
/// committing removes the temporary file.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    w: Option<std::io::BufWriter<std::fs::File>>,
}

impl AtomicFile {
    pub fn create(path: &Path) -> Result<AtomicFile> {
        let tmp = temp_name(path);
        let file = std::fs::File::create(&tmp).map_err(|e| Error::io(path, e))?;
        Ok(AtomicFile {
            path: path.to_path_buf(),
            tmp,
            w: Some(std::io::BufWriter::with_capacity(1 << 20, file)),
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn write_all(&mut self, bytes: &[u8]) -> Result<()> {
        let w = self.w.as_mut().expect("writer present until commit");
        w.write_all(bytes).map_err(|e| Error::io(&self.path, e))
    }

    /// Writes `bytes` over the start of the file (a header whose contents are known only once
    /// the rest is written), leaving the end where it was.
    pub fn write_at_start(&mut self, bytes: &[u8]) -> Result<()> {
        use std::io::{Seek, SeekFrom};
        let w = self.w.as_mut().expect("writer present until commit");
        let r = (|| {
            w.flush()?;
            let f = w.get_mut();
            let end = f.stream_position()?;
            f.seek(SeekFrom::Start(0))?;
            f.write_all(bytes)?;
            f.seek(SeekFrom::Start(end))?;
            Ok(())
        })();
        r.map_err(|e| Error::io(&self.path, e))
    }

    pub fn commit(mut self) -> Result<()> {
        let w = self.w.take().expect("writer present until commit");
        let r = (|| {
            let file = w.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()?;
            std::fs::rename(&self.tmp, &self.path)
        })();
        r.map_err(|e| Error::io(&self.path, e))
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // Not committed, or the commit failed: the temporary file goes. (After a commit it has
        // been renamed, and there is nothing left to remove.)
        let _ = std::fs::remove_file(&self.tmp);
    }
}

/// Writes bytes atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

fn temp_name(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let tmp = format!(".{name}.tmp-{}", std::process::id());
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.join(tmp),
        _ => PathBuf::from(tmp),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_leaves_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        write_bytes_atomic(&p, b"old").unwrap();
        let r = write_atomic(&p, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("interrupted"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
