//! A small file mapped shared into memory: writes are plain memory stores, no system call, and
//! reach the file through the page cache (they survive the process, not a power cut). For the
//! estimator's checkpoint, written after every step of the control loop.

use anyhow::Context;
use std::num::NonZeroUsize;
use std::path::Path;
use std::ptr::NonNull;

/// `len` bytes of a file, mapped read-write and shared.
#[derive(Debug)]
pub struct MappedFile {
    pointer: NonNull<u8>,
    len: NonZeroUsize,
    // The mapping stays valid without the descriptor; kept for `sync`.
    file: std::fs::File,
}

impl MappedFile {
    /// Opens (creates 0640, never following a link) `path`, sizes it to `len` bytes and maps
    /// it. The file must be private to the stack (it is, in the state dir): another process
    /// that truncated it would make a store fault.
    #[allow(unsafe_code)]
    pub fn open(path: &Path, len: usize) -> anyhow::Result<Self> {
        let len = NonZeroUsize::new(len).context("mapping an empty file")?;
        let file = crate::paths::open_rw(path)?;
        file.set_len(len.get() as u64)
            .with_context(|| format!("sizing {}", path.display()))?;
        use nix::sys::mman::{MapFlags, ProtFlags, mmap};
        // SAFETY: a fresh shared mapping of a regular file we sized to `len`; nothing else in
        // this process maps it, and the pointer is only used through `&mut self` / `&self`.
        let pointer = unsafe {
            mmap(
                None,
                len,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                &file,
                0,
            )
        }
        .with_context(|| format!("mapping {}", path.display()))?;
        Ok(Self {
            pointer: pointer.cast(),
            len,
            file,
        })
    }

    /// The bytes.
    #[allow(unsafe_code)]
    pub fn bytes(&self) -> &[u8] {
        // SAFETY: the mapping is `len` bytes, readable, alive until drop.
        unsafe { std::slice::from_raw_parts(self.pointer.as_ptr(), self.len.get()) }
    }

    /// The bytes, writable.
    #[allow(unsafe_code)]
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: as `bytes`, and writable; `&mut self` makes the borrow exclusive.
        unsafe { std::slice::from_raw_parts_mut(self.pointer.as_ptr(), self.len.get()) }
    }

    /// Writes the dirty pages to the disk (not on the control path: at a clean stop).
    pub fn sync(&self) -> std::io::Result<()> {
        self.file.sync_data()
    }
}

impl Drop for MappedFile {
    #[allow(unsafe_code)]
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, not used after this.
        let _ = unsafe { nix::sys::mman::munmap(self.pointer.cast(), self.len.get()) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stores_reach_the_file() {
        let dir = std::env::temp_dir().join(format!("reckon-mapped-{}", std::process::id()));
        crate::paths::ensure_private_dir(&dir, false).unwrap();
        let path = dir.join("file");
        {
            let mut mapped = MappedFile::open(&path, 100).unwrap();
            mapped.bytes_mut()[..5].copy_from_slice(b"hello");
        }
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 100);
        assert_eq!(&bytes[..5], b"hello");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
