//! Arrays that are either owned or read straight from a memory-mapped file, so a BVH loaded
//! from disk ([`super::file`]) is used in place instead of copied.

use std::ops::Deref;
use std::sync::Arc;

/// A read-only array of `T`: a vector, or a range of a memory-mapped file (only
/// [`Store::mapped`] makes one, after checking the range).
pub struct Store<T: 'static>(Repr<T>);

enum Repr<T: 'static> {
    Owned(Vec<T>),
    Mapped { map: Arc<memmap2::Mmap>, offset: usize, len: usize },
}

/// Types whose every bit pattern is a valid value (plain `f32`, `u32` and `u16` fields, `repr(C)`), so
/// that mapping them from a file is sound whatever the file holds. Padding bytes are allowed:
/// they are never read as values.
///
/// # Safety
/// Implementors must be `repr(C)` aggregates of `f32`, `u32`, `u16` and arrays of them.
pub unsafe trait Plain: Copy + 'static {}

// SAFETY: a `u32`.
unsafe impl Plain for u32 {}
// SAFETY: arrays of `f32` and `u32`.
unsafe impl Plain for [f32; 3] {}
// SAFETY: as above.
unsafe impl Plain for [f32; 2] {}
// SAFETY: as above.
unsafe impl Plain for [u32; 3] {}
// SAFETY: an array of `u16`.
unsafe impl Plain for [u16; 3] {}

impl<T: Plain> Store<T> {
    /// `len` values of `T` starting `offset` bytes into `map`; `None` if that range does not
    /// lie inside the map or is not aligned for `T`.
    pub fn mapped(map: Arc<memmap2::Mmap>, offset: usize, len: usize) -> Option<Store<T>> {
        let bytes = len.checked_mul(size_of::<T>())?;
        let end = offset.checked_add(bytes)?;
        if end > map.len() || !(map.as_ptr() as usize + offset).is_multiple_of(align_of::<T>()) {
            return None;
        }
        Some(Store(Repr::Mapped { map, offset, len }))
    }
}

impl<T> Deref for Store<T> {
    type Target = [T];

    #[inline(always)]
    fn deref(&self) -> &[T] {
        match &self.0 {
            Repr::Owned(v) => v,
            // SAFETY: `Store::mapped` checked that the range lies inside the map and is aligned;
            // `T: Plain` (required to build a mapped store) makes any bytes a valid `T`; the
            // map is read-only and lives as long as `self`.
            Repr::Mapped { map, offset, len } => unsafe {
                std::slice::from_raw_parts(map.as_ptr().add(*offset) as *const T, *len)
            },
        }
    }
}

impl<T> Default for Store<T> {
    fn default() -> Store<T> {
        Store(Repr::Owned(Vec::new()))
    }
}

impl<T: Clone> Clone for Store<T> {
    fn clone(&self) -> Store<T> {
        Store(match &self.0 {
            Repr::Owned(v) => Repr::Owned(v.clone()),
            Repr::Mapped { map, offset, len } => {
                Repr::Mapped { map: map.clone(), offset: *offset, len: *len }
            }
        })
    }
}

impl<T> std::fmt::Debug for Store<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = if matches!(self.0, Repr::Owned(_)) { "owned" } else { "mapped" };
        write!(f, "Store({kind}, {} items)", self.len())
    }
}

impl<T> From<Vec<T>> for Store<T> {
    fn from(v: Vec<T>) -> Store<T> {
        Store(Repr::Owned(v))
    }
}

impl<T> Store<T> {
    /// Whether the values are read from a mapped file.
    pub fn is_mapped(&self) -> bool {
        matches!(self.0, Repr::Mapped { .. })
    }
}
