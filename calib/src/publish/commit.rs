//! The rename phase of a publication and its rollback.
//!
//! Each forward step is one rename; each completed step pushes its undo. On the first failure
//! the undos run in reverse order, so the destination returns to its state before the
//! publication (the previous output set, byte for byte).

use super::PublishError;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug)]
enum Op {
    /// Replace or create a file in an existing folder.
    File {
        staged: PathBuf,
        dest: PathBuf,
        old: PathBuf,
    },
    /// Create a missing folder (with the files staged under it) by one rename.
    Tree { staged: PathBuf, dest: PathBuf },
    /// Remove an existing file of an earlier run.
    Retire { dest: PathBuf, old: PathBuf },
}

#[derive(Debug)]
enum Undo {
    /// Put a set-aside file back.
    Restore { old: PathBuf, dest: PathBuf },
    /// Remove a placed file.
    Remove(PathBuf),
    /// Move a placed folder back to the staging folder.
    Unplace { dest: PathBuf, staged: PathBuf },
}

/// The forward steps of one publication.
#[derive(Debug, Default)]
pub(super) struct Plan {
    ops: Vec<Op>,
    set_aside: usize,
}

impl Plan {
    fn old_slot(&mut self, stage: &Path) -> PathBuf {
        self.set_aside += 1;
        stage.join(format!(".old-{}", self.set_aside))
    }

    pub(super) fn add_file(&mut self, staged: PathBuf, dest: PathBuf, stage: &Path) {
        let old = self.old_slot(stage);
        self.ops.push(Op::File { staged, dest, old });
    }

    pub(super) fn add_tree(&mut self, staged: PathBuf, dest: PathBuf) {
        let seen = self
            .ops
            .iter()
            .any(|o| matches!(o, Op::Tree { dest: d, .. } if *d == dest));
        if !seen {
            self.ops.push(Op::Tree { staged, dest });
        }
    }

    pub(super) fn add_retire(&mut self, dest: PathBuf, stage: &Path) {
        let old = self.old_slot(stage);
        self.ops.push(Op::Retire { dest, old });
    }

    /// Run every step with `rename`; on a failure undo the completed ones and return it.
    pub(super) fn run(
        &self,
        rename: &mut dyn FnMut(&Path, &Path) -> std::io::Result<()>,
    ) -> Result<(), PublishError> {
        let mut undo = Vec::new();
        let result = self.forward(rename, &mut undo);
        if result.is_err() {
            for u in undo.into_iter().rev() {
                // Best effort: each undo is a rename or removal of a path this run created.
                let _ = match u {
                    Undo::Restore { old, dest } => std::fs::rename(old, dest),
                    Undo::Remove(p) => std::fs::remove_file(p),
                    Undo::Unplace { dest, staged } => std::fs::rename(dest, staged),
                };
            }
        }
        result
    }

    fn forward(
        &self,
        rename: &mut dyn FnMut(&Path, &Path) -> std::io::Result<()>,
        undo: &mut Vec<Undo>,
    ) -> Result<(), PublishError> {
        let io = |path: &Path, action: &'static str| {
            let path = path.to_path_buf();
            move |source| PublishError::Io {
                path,
                action,
                source,
            }
        };
        for op in &self.ops {
            match op {
                Op::File { staged, dest, old } => {
                    if dest.exists() {
                        rename(dest, old).map_err(io(dest, "setting the old file aside"))?;
                        undo.push(Undo::Restore {
                            old: old.clone(),
                            dest: dest.clone(),
                        });
                    }
                    rename(staged, dest).map_err(io(dest, "moving the new file into place"))?;
                    undo.push(Undo::Remove(dest.clone()));
                }
                Op::Tree { staged, dest } => {
                    if dest.exists() {
                        return Err(PublishError::Appeared { path: dest.clone() });
                    }
                    rename(staged, dest).map_err(io(dest, "moving the new folder into place"))?;
                    undo.push(Undo::Unplace {
                        dest: dest.clone(),
                        staged: staged.clone(),
                    });
                }
                Op::Retire { dest, old } => {
                    rename(dest, old).map_err(io(dest, "removing an earlier run's file"))?;
                    undo.push(Undo::Restore {
                        old: old.clone(),
                        dest: dest.clone(),
                    });
                }
            }
        }
        Ok(())
    }
}

/// Create the folders of `rel` below the existing staging folder `stage`, one by one: a
/// staging folder removed meanwhile (an interrupt) is not recreated.
pub(super) fn create_below(stage: &Path, rel: &Path) -> Result<(), PublishError> {
    let mut p = stage.to_path_buf();
    for c in rel.components() {
        p.push(c);
        match std::fs::create_dir(&p) {
            Err(e) if e.kind() != std::io::ErrorKind::AlreadyExists => {
                return Err(PublishError::Io {
                    path: p,
                    action: "creating a staging folder",
                    source: e,
                })
            }
            _ => {}
        }
    }
    Ok(())
}

/// Write `bytes` to `stage/rel` (its folders created below `stage`), flushed to disk.
pub(super) fn write_staged(stage: &Path, rel: &Path, bytes: &[u8]) -> Result<(), PublishError> {
    let path = stage.join(rel);
    if let Some(dir) = rel.parent() {
        create_below(stage, dir)?;
    }
    let io = |action: &'static str| {
        let path = path.clone();
        move |source| PublishError::Io {
            path,
            action,
            source,
        }
    };
    let mut f = std::fs::File::create(&path).map_err(io("creating a staged file"))?;
    f.write_all(bytes).map_err(io("writing a staged file"))?;
    f.sync_all().map_err(io("flushing a staged file"))
}
