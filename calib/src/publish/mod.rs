//! How every command writes its outputs: checked before the work, staged beside the
//! destination, published all or nothing.
//!
//! 1. [`Outputs::prepare`], before any work: each destination must be new (or, with `force`, an
//!    existing file, never a folder), and its folder must exist or be creatable (the nearest
//!    existing ancestor a folder). A staging folder (`.svaf-staging-PID-N`) is created in that
//!    ancestor at once, which proves it writable, and listed for interrupt cleanup
//!    ([`cleanup`]). [`refuse_inputs`] refuses an output that is or contains an input.
//! 2. [`Outputs::publish`], after the work: every file is written into the staging folder, then
//!    moved into place by renames within one file system. A replaced file is first set aside
//!    inside the staging folder; if any rename fails, the new files are removed and the old
//!    ones put back, so the destination holds the previous set. A missing output folder is
//!    staged whole and appears with one rename.
//!
//! `force` replaces only the files named in the set (and the `retire` files: outputs of an
//! earlier run that this run does not write); nothing else in a folder is touched.

pub mod cleanup;
mod commit;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

/// Errors of output checking and publication; each names the path.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    #[error("{path}: already exists (pass --force to replace the files this command writes)")]
    Exists { path: PathBuf },
    #[error("{path}: appeared while the command ran (pass --force to replace it)")]
    Appeared { path: PathBuf },
    #[error("{path}: expected a file this command writes, found a folder")]
    IsFolder { path: PathBuf },
    #[error("{path}: cannot be created: {blocker} is a file, expected a folder")]
    NotAFolder { path: PathBuf, blocker: PathBuf },
    #[error(
        "{out}: expected an output apart from the inputs, but it is or contains the input {input}"
    )]
    IsInput { out: PathBuf, input: PathBuf },
    #[error("{path}: {action}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
}

/// `path` made absolute without requiring it to exist: the deepest existing ancestor
/// canonicalised (symbolic links resolved), the rest appended.
pub fn absolute(path: &Path) -> PathBuf {
    let mut head = path.to_path_buf();
    let mut tail = Vec::new();
    while !head.exists() {
        match (head.file_name().map(|n| n.to_owned()), head.parent()) {
            (Some(n), Some(parent)) => {
                tail.push(n);
                head = folder_of_parent(parent);
            }
            _ => break,
        }
    }
    let mut c = std::fs::canonicalize(&head).unwrap_or(head);
    for n in tail.into_iter().rev() {
        c.push(n);
    }
    c
}

/// Refuse `out` (an output file or folder) when it is, or contains, one of `inputs`.
pub fn refuse_inputs(out: &Path, inputs: &[&Path]) -> Result<(), PublishError> {
    let out_abs = absolute(out);
    for input in inputs {
        if absolute(input).starts_with(&out_abs) {
            return Err(PublishError::IsInput {
                out: out.to_path_buf(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// `parent` of a path as a folder to work in (`""` is the current folder).
fn folder_of_parent(parent: &Path) -> PathBuf {
    if parent.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        parent.to_path_buf()
    }
}

/// The nearest existing ancestor of `dest` (its folder if that exists) and `dest` relative to
/// it. Errors: an ancestor that exists but is a file.
fn anchor_of(dest: &Path) -> Result<(PathBuf, PathBuf), PublishError> {
    let mut anchor = folder_of_parent(dest.parent().unwrap_or(Path::new("")));
    loop {
        if anchor.is_dir() {
            break;
        }
        if anchor.exists() {
            return Err(PublishError::NotAFolder {
                path: dest.to_path_buf(),
                blocker: anchor,
            });
        }
        match anchor.parent().map(folder_of_parent) {
            Some(p) if p != anchor => anchor = p,
            _ => break,
        }
    }
    let rel = if anchor == Path::new(".") && !dest.starts_with(".") {
        dest.to_path_buf()
    } else {
        dest.strip_prefix(&anchor)
            .map(Path::to_path_buf)
            .unwrap_or_else(|_| dest.file_name().map(PathBuf::from).unwrap_or_default())
    };
    Ok((anchor, rel))
}

/// One staging folder, in an existing folder (`anchor`) that receives outputs.
#[derive(Debug)]
struct Stage {
    anchor: PathBuf,
    dir: PathBuf,
    _listed: cleanup::Registration,
}

impl Stage {
    fn create(anchor: &Path) -> Result<Self, PublishError> {
        loop {
            let dir = anchor.join(format!(
                ".svaf-staging-{}-{}",
                std::process::id(),
                cleanup::unique()
            ));
            match cleanup::create_listed(&dir) {
                Ok(listed) => {
                    return Ok(Self {
                        anchor: anchor.to_path_buf(),
                        dir,
                        _listed: listed,
                    })
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(source) => {
                    return Err(PublishError::Io {
                        path: anchor.to_path_buf(),
                        action: "cannot write in this folder (creating a staging folder)",
                        source,
                    })
                }
            }
        }
    }
}

impl Drop for Stage {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A checked output set with its staging folders; see the module notes.
#[derive(Debug)]
pub struct Outputs {
    force: bool,
    stages: Vec<Stage>,
    /// The destinations checked by `prepare`.
    checked: Vec<PathBuf>,
}

impl Outputs {
    /// Check every destination in `dests` and create the staging folders (see the module
    /// notes). Call it before the work.
    ///
    /// Errors: [`PublishError::Exists`] (without `force`), [`PublishError::IsFolder`],
    /// [`PublishError::NotAFolder`], [`PublishError::Io`] (a folder that cannot be written).
    pub fn prepare(dests: &[PathBuf], force: bool) -> Result<Self, PublishError> {
        let mut out = Self {
            force,
            stages: Vec::new(),
            checked: dests.to_vec(),
        };
        for d in dests {
            out.check(d)?;
            let (anchor, _) = anchor_of(d)?;
            out.stage_for(&anchor)?;
        }
        Ok(out)
    }

    /// [`Outputs::prepare`] after refusing any destination that is one of `inputs`.
    pub fn prepare_apart(
        dests: &[PathBuf],
        force: bool,
        inputs: &[&Path],
    ) -> Result<Self, PublishError> {
        for d in dests {
            refuse_inputs(d, inputs)?;
        }
        Self::prepare(dests, force)
    }

    /// [`Outputs::prepare`] for the files `names` in the output folder `out`, which must not be
    /// a file, nor be or contain one of `inputs`.
    pub fn prepare_folder(
        out: &Path,
        names: &[&str],
        force: bool,
        inputs: &[&Path],
    ) -> Result<Self, PublishError> {
        if out.is_file() {
            return Err(PublishError::NotAFolder {
                path: out.to_path_buf(),
                blocker: out.to_path_buf(),
            });
        }
        refuse_inputs(out, inputs)?;
        let dests: Vec<PathBuf> = names.iter().map(|n| out.join(n)).collect();
        Self::prepare(&dests, force)
    }

    /// The staging folders (for tests and messages).
    pub fn staging_folders(&self) -> Vec<&Path> {
        self.stages.iter().map(|s| s.dir.as_path()).collect()
    }

    fn check(&self, d: &Path) -> Result<(), PublishError> {
        if d.is_dir() {
            return Err(PublishError::IsFolder {
                path: d.to_path_buf(),
            });
        }
        if d.exists() && !self.force {
            return Err(PublishError::Exists {
                path: d.to_path_buf(),
            });
        }
        Ok(())
    }

    fn stage_for(&mut self, anchor: &Path) -> Result<usize, PublishError> {
        if let Some(i) = self.stages.iter().position(|s| s.anchor == anchor) {
            return Ok(i);
        }
        self.stages.push(Stage::create(anchor)?);
        Ok(self.stages.len() - 1)
    }

    /// Write `files` (destination, bytes) and move them into place all or nothing; with
    /// `force`, an existing file of the set is replaced, and each existing file in `retire`
    /// (an output of an earlier run that this run does not write) is removed with the same
    /// guarantee. The staging folders are removed in every case.
    ///
    /// Errors: a destination that appeared during the work (without `force`) or is a folder,
    /// a write or a rename that fails (the previous set is restored).
    pub fn publish(
        self,
        files: Vec<(PathBuf, Vec<u8>)>,
        retire: &[PathBuf],
    ) -> Result<(), PublishError> {
        self.publish_with(files, retire, &mut |from, to| std::fs::rename(from, to))
    }

    /// [`Outputs::publish`] with the forward renames done by `rename` (a test injects
    /// failures here; rollback always uses the file system directly).
    pub(crate) fn publish_with(
        mut self,
        files: Vec<(PathBuf, Vec<u8>)>,
        retire: &[PathBuf],
        rename: &mut dyn FnMut(&Path, &Path) -> std::io::Result<()>,
    ) -> Result<(), PublishError> {
        let mut plan = commit::Plan::default();
        for (dest, bytes) in &files {
            self.check(dest).map_err(|e| match e {
                PublishError::Exists { path } if self.checked.contains(&path) => {
                    PublishError::Appeared { path }
                }
                e => e,
            })?;
            let (anchor, rel) = anchor_of(dest)?;
            let i = self.stage_for(&anchor)?;
            let stage = &self.stages[i];
            let staged = stage.dir.join(&rel);
            commit::write_staged(&stage.dir, &rel, bytes)?;
            let top = rel.components().next().map(|c| c.as_os_str().to_owned());
            match top {
                Some(top) if rel.components().count() > 1 => {
                    plan.add_tree(stage.dir.join(&top), anchor.join(&top))
                }
                _ => plan.add_file(staged, dest.clone(), &stage.dir),
            }
        }
        if self.force {
            for r in retire {
                if r.is_file() && !files.iter().any(|(d, _)| d == r) {
                    let (anchor, _) = anchor_of(r)?;
                    let i = self.stage_for(&anchor)?;
                    plan.add_retire(r.clone(), &self.stages[i].dir);
                }
            }
        }
        let listed = cleanup::lock();
        let result = plan.run(rename);
        drop(listed);
        result
    }
}

/// A new folder written in place by a library writer: the files go into [`NewFolder::path`]
/// (inside a staging folder), and [`NewFolder::finish`] makes the folder appear at its
/// destination with one rename. Dropped unfinished, the staging folder is removed.
#[derive(Debug)]
pub struct NewFolder {
    stage: Stage,
    rel: PathBuf,
    dest: PathBuf,
}

impl NewFolder {
    /// Start writing the folder `dest`, which must not exist.
    ///
    /// Errors: [`PublishError::Exists`], [`PublishError::NotAFolder`], [`PublishError::Io`].
    pub fn begin(dest: &Path) -> Result<Self, PublishError> {
        if dest.exists() {
            return Err(PublishError::Exists {
                path: dest.to_path_buf(),
            });
        }
        let (anchor, rel) = anchor_of(dest)?;
        let stage = Stage::create(&anchor)?;
        commit::create_below(&stage.dir, &rel)?;
        Ok(Self {
            stage,
            rel,
            dest: dest.to_path_buf(),
        })
    }

    /// Where to write the folder's files.
    pub fn path(&self) -> PathBuf {
        self.stage.dir.join(&self.rel)
    }

    /// Move the written folder to its destination.
    ///
    /// Errors: the destination appeared meanwhile ([`PublishError::Appeared`]), the rename.
    pub fn finish(self) -> Result<(), PublishError> {
        let mut plan = commit::Plan::default();
        let top = self
            .rel
            .components()
            .next()
            .map(|c| c.as_os_str().to_owned());
        let top = top.unwrap_or_default();
        plan.add_tree(self.stage.dir.join(&top), self.stage.anchor.join(&top));
        let listed = cleanup::lock();
        let result = plan
            .run(&mut |from, to| std::fs::rename(from, to))
            .map_err(|e| match e {
                PublishError::Appeared { .. } => PublishError::Appeared {
                    path: self.dest.clone(),
                },
                e => e,
            });
        drop(listed);
        result
    }
}

/// Write one file all or nothing (see the module notes).
pub fn write_one(path: &Path, bytes: Vec<u8>, force: bool) -> Result<(), PublishError> {
    Outputs::prepare(&[path.to_path_buf()], force)?.publish(vec![(path.to_path_buf(), bytes)], &[])
}
