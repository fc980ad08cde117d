//! The process-wide list of temporary paths (staging folders, scratch folders) to remove if the
//! process is interrupted.
//!
//! A path is listed while its [`Registration`] lives. [`abandon`] (called by the binary's
//! SIGINT/SIGTERM handler just before it exits) removes every listed path and keeps the list
//! locked, so no publication starts afterwards. A publication holds the same lock while it
//! moves files into place, so an interrupt waits until the set is either fully in
//! place or fully rolled back: the outputs never mix two runs.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

static LISTED: Mutex<Vec<(u64, PathBuf)>> = Mutex::new(Vec::new());
static NEXT: AtomicU64 = AtomicU64::new(0);

/// The list, locked; a poisoned lock (a panic elsewhere) still holds a valid list.
pub(crate) fn lock() -> MutexGuard<'static, Vec<(u64, PathBuf)>> {
    LISTED.lock().unwrap_or_else(|e| e.into_inner())
}

/// A number unique within this process (staging and scratch names).
pub(crate) fn unique() -> u64 {
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Keeps `path` on the interrupt-cleanup list until dropped.
#[derive(Debug)]
pub struct Registration(u64);

/// List `path` for removal on interrupt.
pub fn register(path: &Path) -> Registration {
    let id = unique();
    lock().push((id, path.to_path_buf()));
    Registration(id)
}

/// Create the folder `path` and list it, both under the lock: after [`abandon`] no folder can
/// be created this way (the call blocks until the process exits).
pub(crate) fn create_listed(path: &Path) -> std::io::Result<Registration> {
    let mut listed = lock();
    std::fs::create_dir(path)?;
    let id = unique();
    listed.push((id, path.to_path_buf()));
    Ok(Registration(id))
}

impl Drop for Registration {
    fn drop(&mut self) {
        lock().retain(|(id, _)| *id != self.0);
    }
}

/// Remove every listed path (folders with their contents) and keep the list locked for the
/// rest of the process, so that no publication starts. Returns how many paths were removed.
/// For the exit path of a signal handler: call it, then exit.
pub fn abandon() -> usize {
    let guard = lock();
    let mut removed = 0;
    for (_, p) in guard.iter() {
        // Other threads may still be writing a file into the folder while it is removed (the
        // removal then fails as not empty); nothing can create a new folder any more, so a
        // few retries finish the job.
        for _ in 0..50 {
            let gone = if p.is_dir() {
                std::fs::remove_dir_all(p)
            } else {
                std::fs::remove_file(p)
            };
            if gone.is_ok() || !p.exists() {
                removed += gone.is_ok() as usize;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }
    std::mem::forget(guard);
    removed
}

/// A scratch folder under the system temporary folder (`PREFIX-PID-N`), created empty, listed
/// for interrupt cleanup, and removed with its contents when dropped.
#[derive(Debug)]
pub struct ScratchDir {
    path: PathBuf,
    _listed: Registration,
}

impl ScratchDir {
    /// Create a new scratch folder whose name starts with `prefix`.
    ///
    /// Errors: the folder cannot be created (the error names it).
    pub fn new(prefix: &str) -> Result<Self, super::PublishError> {
        let base = std::env::temp_dir();
        loop {
            let path = base.join(format!("{prefix}-{}-{}", std::process::id(), unique()));
            match create_listed(&path) {
                Ok(listed) => {
                    return Ok(Self {
                        path,
                        _listed: listed,
                    })
                }
                // Left by an earlier process of the same id: take the next number.
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(source) => {
                    return Err(super::PublishError::Io {
                        path,
                        action: "creating a scratch folder",
                        source,
                    })
                }
            }
        }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}
