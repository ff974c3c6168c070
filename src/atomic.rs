//! Atomic file and directory writes.
//!
//! - A file is written to a temporary sibling and renamed into place ([`write_file`],
//!   [`write_via`]).
//! - A directory is built as a temporary sibling and put in place by one rename:
//!   `renameat2` with `RENAME_NOREPLACE` when it is new, `RENAME_EXCHANGE` when it
//!   replaces an existing one ([`write_dir`], [`publish_dir`]). A reader therefore
//!   sees the old directory or the new one, whole, at every instant, and a checkpoint
//!   of several files is one publish.
//! - Every writer holds an advisory lock on the directory it writes in (released by
//!   the kernel when the process dies), so a temporary name needs no process id: a
//!   temporary found by the lock's holder is a leftover of a killed run and is
//!   removed ([`sweep`] removes every leftover of a tree).
//!
//! `GRTP_FAULT_AT_WRITE=N` aborts the process at the N-th commit point (a rename, an
//! exchange, or the removal of a replaced version), for the fault-injection tests;
//! `GRTP_FAULT_AT_WRITE=0` lists every commit point on stderr and aborts at none.

use crate::error::failure;
use anyhow::{Context, Result};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// What marks a temporary name (never part of a name grtp publishes).
const TEMP_MARK: &str = ".grtp-tmp";

/// The environment variable of the fault-injection hook.
pub const FAULT_ENV: &str = "GRTP_FAULT_AT_WRITE";

static COMMITS: AtomicUsize = AtomicUsize::new(0);

/// What a commit point is about to do to its path.
#[derive(Debug, Clone, Copy)]
enum Step {
    /// Put a new version in place (a rename, or an exchange with the old version).
    Publish,
    /// Remove a version already moved aside (replaced, or discarded).
    RemoveOld,
}

/// Counts a commit point and aborts the process at the one `GRTP_FAULT_AT_WRITE` names
/// (lists each one with 0). The message names the step and its path: a run resumed
/// after a `publish` kill publishes that path again, one resumed after a `remove-old`
/// kill has nothing left to do there but sweep.
fn commit_point(step: Step, path: &Path) {
    static AT: OnceLock<Option<usize>> = OnceLock::new();
    let at = AT.get_or_init(|| std::env::var(FAULT_ENV).ok().and_then(|v| v.parse().ok()));
    let Some(at) = *at else { return };
    let n = COMMITS.fetch_add(1, Ordering::SeqCst) + 1;
    let what = match step {
        Step::Publish => "publish",
        Step::RemoveOld => "remove-old",
    };
    if at == 0 {
        eprintln!("{FAULT_ENV}: commit point {n} ({what} {})", path.display());
    } else if at == n {
        eprintln!(
            "{FAULT_ENV}={n}: aborting at this commit point ({what} {})",
            path.display()
        );
        std::process::abort();
    }
}

/// An exclusive advisory lock on a directory, held while writing in it.
struct DirLock(fs::File);

impl DirLock {
    fn of(dir: &Path) -> Result<DirLock> {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        let f = fs::File::open(dir)
            .map_err(|e| failure(format!("cannot open directory {}: {e}", dir.display())))?;
        f.lock()
            .map_err(|e| failure(format!("cannot lock directory {}: {e}", dir.display())))?;
        Ok(DirLock(f))
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        self.0.unlock().ok();
    }
}

fn parent_of(path: &Path) -> &Path {
    path.parent().unwrap_or(Path::new(""))
}

/// Path of the temporary sibling used while `path` is being written: hidden, marked
/// `.grtp-tmp`, and keeping the extension (writers such as libtorch's and the PNG
/// encoder choose the format from it).
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = match (path.file_stem(), path.extension()) {
        (Some(stem), Some(ext)) => format!(
            ".{}{TEMP_MARK}.{}",
            stem.to_string_lossy(),
            ext.to_string_lossy()
        ),
        (Some(stem), None) => format!(".{}{TEMP_MARK}", stem.to_string_lossy()),
        _ => format!(".out{TEMP_MARK}"),
    };
    path.with_file_name(name)
}

fn is_temporary(name: &std::ffi::OsStr) -> bool {
    name.to_string_lossy().contains(TEMP_MARK)
}

fn remove_any(path: &Path) -> Result<()> {
    let result = match fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => fs::remove_dir_all(path),
        Ok(_) => fs::remove_file(path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    };
    result.map_err(|e| failure(format!("cannot remove {}: {e}", path.display())))
}

/// Whether the files `a` and `b` hold the same bytes (read in chunks, up to the first
/// difference).
fn same_contents(a: &Path, b: &Path) -> bool {
    use std::io::Read;
    let size = |p: &Path| {
        fs::metadata(p)
            .ok()
            .filter(|m| m.is_file())
            .map(|m| m.len())
    };
    match (size(a), size(b)) {
        (Some(x), Some(y)) if x == y => {}
        _ => return false,
    }
    let (Ok(mut fa), Ok(mut fb)) = (fs::File::open(a), fs::File::open(b)) else {
        return false;
    };
    let (mut ba, mut bb) = (vec![0u8; 1 << 16], vec![0u8; 1 << 16]);
    loop {
        let n = match fa.read(&mut ba) {
            Ok(n) => n,
            Err(_) => return false,
        };
        if n == 0 {
            return true;
        }
        if fb.read_exact(&mut bb[..n]).is_err() || ba[..n] != bb[..n] {
            return false;
        }
    }
}

/// Writes `path` atomically: `write` fills a temporary sibling, which is renamed to
/// `path` only when `write` succeeds (and removed when it fails). A `path` that already
/// holds exactly those bytes is left as it is (a finished run started again rewrites
/// nothing).
pub fn write_via(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let _lock = DirLock::of(parent_of(path))?;
    let tmp = temp_sibling(path);
    remove_any(&tmp)?;
    let result = write(&tmp).and_then(|()| {
        if same_contents(&tmp, path) {
            return remove_any(&tmp);
        }
        commit_point(Step::Publish, path);
        fs::rename(&tmp, path).map_err(|e| {
            failure(format!(
                "cannot rename {} to {}: {e}",
                tmp.display(),
                path.display()
            ))
        })
    });
    if result.is_err() {
        fs::remove_file(&tmp).ok();
    }
    result
}

/// Writes `bytes` to `path` atomically (temp file, fsync, rename).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via(path, |tmp| {
        let mut f = fs::File::create(tmp)
            .map_err(|e| failure(format!("cannot create {}: {e}", tmp.display())))?;
        f.write_all(bytes)
            .map_err(|e| failure(format!("cannot write {}: {e}", tmp.display())))?;
        f.sync_all().ok();
        Ok(())
    })
}

/// How [`write_dir`] treats an existing directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Existing {
    /// Refuse to write.
    Refuse,
    /// Replace it with exactly what `fill` wrote.
    Replace,
    /// Replace it, carrying over (as hard links) what `fill` did not write.
    Carry,
}

/// Builds a directory atomically: `fill` writes into a temporary directory, which is
/// put in place as `dir` by one rename only when `fill` succeeds. An existing `dir` is
/// replaced (exchanged, so that it exists at every instant) only if `overwrite` is
/// set; otherwise, and also when another process made `dir` meanwhile, it is an error.
pub fn write_dir(
    dir: &Path,
    overwrite: bool,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let existing = if overwrite {
        Existing::Replace
    } else {
        Existing::Refuse
    };
    build_dir(dir, existing, fill)
}

/// Publishes a new version of directory `dir` as one unit: `fill` writes the files that
/// change into a temporary directory; every entry of the current version that `fill`
/// did not write is carried over as a hard link (the published files are never
/// modified in place); then the new version replaces the old by one exchange. A
/// multi-file checkpoint written this way is the old one or the new one at every kill
/// point.
pub fn publish_dir(dir: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    build_dir(dir, Existing::Carry, fill)
}

fn build_dir(dir: &Path, existing: Existing, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let parent = parent_of(dir);
    if !parent.as_os_str().is_empty() {
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create directory {}", parent.display()))?;
    }
    let _lock = DirLock::of(parent)?;
    if existing == Existing::Refuse && dir.exists() {
        anyhow::bail!(
            "{} already exists; choose another --out or pass --force to replace it",
            dir.display()
        );
    }
    let tmp = temp_sibling(dir);
    remove_any(&tmp)?;
    fs::create_dir(&tmp)
        .map_err(|e| failure(format!("cannot create directory {}: {e}", tmp.display())))?;
    let filled = fill(&tmp).and_then(|()| match existing {
        Existing::Carry if dir.is_dir() => carry(dir, &tmp),
        _ => Ok(()),
    });
    if let Err(e) = filled {
        fs::remove_dir_all(&tmp).ok();
        return Err(e);
    }
    commit_point(Step::Publish, dir);
    // Without overwrite, `place` refuses a `dir` that appeared meanwhile.
    if existing != Existing::Refuse && dir.exists() {
        exchange(&tmp, dir)?;
        commit_point(Step::RemoveOld, dir);
        remove_any(&tmp)?;
    } else {
        place(&tmp, dir)?;
    }
    Ok(())
}

/// Hard-links every entry of `from` that `to` lacks into `to`, recursively.
fn carry(from: &Path, to: &Path) -> Result<()> {
    for entry in
        fs::read_dir(from).map_err(|e| failure(format!("cannot read {}: {e}", from.display())))?
    {
        let entry = entry.map_err(|e| failure(format!("cannot read {}: {e}", from.display())))?;
        let name = entry.file_name();
        if is_temporary(&name) {
            continue;
        }
        let (src, dst) = (entry.path(), to.join(&name));
        let kind = entry
            .file_type()
            .map_err(|e| failure(format!("cannot read {}: {e}", src.display())))?;
        if kind.is_dir() {
            if !dst.exists() {
                fs::create_dir(&dst)
                    .map_err(|e| failure(format!("cannot create {}: {e}", dst.display())))?;
            }
            carry(&src, &dst)?;
        } else if !dst.exists() {
            fs::hard_link(&src, &dst).map_err(|e| {
                failure(format!(
                    "cannot link {} to {}: {e}",
                    src.display(),
                    dst.display()
                ))
            })?;
        }
    }
    Ok(())
}

#[cfg(any(target_os = "linux", target_os = "android", target_vendor = "apple"))]
fn rename_with(from: &Path, to: &Path, flags: rustix::fs::RenameFlags) -> std::io::Result<()> {
    rustix::fs::renameat_with(rustix::fs::CWD, from, rustix::fs::CWD, to, flags)
        .map_err(std::io::Error::from)
}

/// Renames `from` to `to`, failing if `to` exists (another writer got there first).
fn place(from: &Path, to: &Path) -> Result<()> {
    #[cfg(any(target_os = "linux", target_os = "android", target_vendor = "apple"))]
    let result = rename_with(from, to, rustix::fs::RenameFlags::NOREPLACE);
    #[cfg(not(any(target_os = "linux", target_os = "android", target_vendor = "apple")))]
    let result = if to.exists() {
        Err(std::io::Error::from(std::io::ErrorKind::AlreadyExists))
    } else {
        fs::rename(from, to)
    };
    result.map_err(|e| {
        fs::remove_dir_all(from).ok();
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            anyhow::anyhow!(
                "{} was created by another process meanwhile; choose another --out or pass --force",
                to.display()
            )
        } else {
            failure(format!("cannot rename into {}: {e}", to.display()))
        }
    })
}

/// Swaps `from` and `to` in one step (both exist).
fn exchange(from: &Path, to: &Path) -> Result<()> {
    #[cfg(any(target_os = "linux", target_os = "android", target_vendor = "apple"))]
    let result = rename_with(from, to, rustix::fs::RenameFlags::EXCHANGE);
    #[cfg(not(any(target_os = "linux", target_os = "android", target_vendor = "apple")))]
    let result: std::io::Result<()> = Err(std::io::Error::from(std::io::ErrorKind::Unsupported));
    result.map_err(|e| {
        failure(format!(
            "cannot replace {} in one step ({e}); grtp needs a file system with atomic \
             directory exchange (renameat2 RENAME_EXCHANGE: ext4, xfs, btrfs, tmpfs, APFS) \
             for its outputs; choose another --out",
            to.display()
        ))
    })
}

/// Removes `path` (a file or a whole directory) as one step: it is renamed to its
/// temporary sibling first, so that a kill leaves either `path` whole or a temporary
/// that [`clean`] and [`sweep`] remove.
pub fn discard(path: &Path) -> Result<()> {
    let _lock = DirLock::of(parent_of(path))?;
    let tmp = temp_sibling(path);
    remove_any(&tmp)?;
    if fs::symlink_metadata(path).is_err() {
        return Ok(());
    }
    fs::rename(path, &tmp)
        .map_err(|e| failure(format!("cannot move {} aside: {e}", path.display())))?;
    commit_point(Step::RemoveOld, path);
    remove_any(&tmp)
}

/// An exclusive lock that other processes wait for, held until dropped: on the file
/// `.<name>.grtp-tmp.lock` in `dir`, which is removed when the lock is released (a
/// killed holder's is a temporary, which [`clean`] and [`sweep`] remove).
pub struct Exclusive {
    file: fs::File,
    path: PathBuf,
}

impl Exclusive {
    /// Waits until no other process holds the lock `name` in `dir`, then holds it.
    pub fn wait(dir: &Path, name: &str) -> Result<Exclusive> {
        fs::create_dir_all(dir)
            .map_err(|e| failure(format!("cannot create directory {}: {e}", dir.display())))?;
        let path = dir.join(format!(".{name}{TEMP_MARK}.lock"));
        let file = fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| failure(format!("cannot open {}: {e}", path.display())))?;
        file.lock()
            .map_err(|e| failure(format!("cannot lock {}: {e}", path.display())))?;
        Ok(Exclusive { file, path })
    }
}

impl Drop for Exclusive {
    fn drop(&mut self) {
        // Removed while still held: a process that opened it meanwhile gets the lock
        // next and finds the work done; a later one makes a new file.
        fs::remove_file(&self.path).ok();
        self.file.unlock().ok();
    }
}

/// Removes every temporary that a killed run left in the tree under `root` (each
/// directory is locked while it is swept, so a live writer's temporary is never
/// touched). Returns how many were removed.
pub fn sweep(root: &Path) -> Result<usize> {
    fn walk(dir: &Path, removed: &mut usize) -> Result<()> {
        let entries: Vec<_> = {
            // A directory another writer removed since it was listed is swept.
            let _lock = match DirLock::of(dir) {
                Err(_) if !dir.exists() => return Ok(()),
                lock => lock?,
            };
            let listing = match fs::read_dir(dir) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
                listing => {
                    listing.map_err(|e| failure(format!("cannot read {}: {e}", dir.display())))?
                }
            };
            let mut keep = Vec::new();
            for entry in listing {
                let entry =
                    entry.map_err(|e| failure(format!("cannot read {}: {e}", dir.display())))?;
                if is_temporary(&entry.file_name()) {
                    remove_any(&entry.path())?;
                    *removed += 1;
                } else if entry.file_type().is_ok_and(|t| t.is_dir()) {
                    keep.push(entry.path());
                }
            }
            keep
        };
        for sub in entries {
            walk(&sub, removed)?;
        }
        Ok(())
    }
    let mut removed = 0;
    if root.is_dir() {
        walk(root, &mut removed)?;
    }
    Ok(removed)
}

/// Removes what a killed run left of the output directory `dir`: its temporary
/// sibling (a version being built, or the replaced one not yet removed) and every
/// temporary inside it. Run at the start of each command that writes `dir`.
pub fn clean(dir: &Path) -> Result<()> {
    let parent = parent_of(dir);
    if parent.as_os_str().is_empty() || parent.is_dir() {
        let _lock = DirLock::of(parent)?;
        remove_any(&temp_sibling(dir))?;
    }
    sweep(dir).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn publish_carries_what_fill_did_not_write_and_leaves_no_temporary() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("run");
        publish_dir(&dir, |t| {
            fs::write(t.join("a"), b"1")?;
            fs::create_dir(t.join("sub"))?;
            fs::write(t.join("sub").join("b"), b"2")?;
            Ok(())
        })
        .unwrap();
        publish_dir(&dir, |t| Ok(fs::write(t.join("a"), b"3")?)).unwrap();
        assert_eq!(fs::read(dir.join("a")).unwrap(), b"3");
        assert_eq!(fs::read(dir.join("sub").join("b")).unwrap(), b"2");
        let names: Vec<_> = fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("run")]);
    }

    #[test]
    fn write_dir_refuses_an_existing_directory_and_replaces_with_overwrite() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("task");
        write_dir(&dir, false, |t| Ok(fs::write(t.join("x"), b"old")?)).unwrap();
        let err = write_dir(&dir, false, |t| Ok(fs::write(t.join("x"), b"new")?)).unwrap_err();
        assert!(err.to_string().contains("already exists"), "{err}");
        assert_eq!(fs::read(dir.join("x")).unwrap(), b"old");
        write_dir(&dir, true, |t| Ok(fs::write(t.join("y"), b"new")?)).unwrap();
        assert!(!dir.join("x").exists());
        assert_eq!(fs::read(dir.join("y")).unwrap(), b"new");
    }

    #[test]
    fn a_failed_fill_keeps_the_old_version_and_sweep_removes_leftovers() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("task");
        write_dir(&dir, false, |t| Ok(fs::write(t.join("x"), b"old")?)).unwrap();
        let err = write_dir(&dir, true, |t| {
            fs::write(t.join("x"), b"half")?;
            anyhow::bail!("disk full")
        });
        assert!(err.is_err());
        assert_eq!(fs::read(dir.join("x")).unwrap(), b"old");
        // What a killed run leaves: a temporary directory and a temporary file.
        fs::create_dir(temp_sibling(&dir)).unwrap();
        fs::write(temp_sibling(&dir.join("report.md")), b"partial").unwrap();
        assert_eq!(sweep(root.path()).unwrap(), 2);
        assert_eq!(sweep(root.path()).unwrap(), 0);
        assert_eq!(fs::read(dir.join("x")).unwrap(), b"old");
    }
}
