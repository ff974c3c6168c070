//! Atomic file and directory writes: data goes to a temporary sibling first and is
//! renamed into place, so a killed run never leaves a half-written file behind.

use crate::error::failure;
use anyhow::{Context, Result};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Path of the temporary sibling used while `path` is being written: hidden, marked
/// `.tmp`, and keeping the extension (writers such as libtorch's and the PNG encoder
/// choose the format from it).
pub fn temp_sibling(path: &Path) -> PathBuf {
    let pid = std::process::id();
    let name = match (path.file_stem(), path.extension()) {
        (Some(stem), Some(ext)) => format!(
            ".{}.{pid}.tmp.{}",
            stem.to_string_lossy(),
            ext.to_string_lossy()
        ),
        (Some(stem), None) => format!(".{}.{pid}.tmp", stem.to_string_lossy()),
        _ => format!(".out.{pid}.tmp"),
    };
    path.with_file_name(name)
}

/// Writes `path` atomically: `write` fills a temporary sibling, which is renamed to
/// `path` only when `write` succeeds (and removed when it fails).
pub fn write_via(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temp_sibling(path);
    let result = write(&tmp).and_then(|()| {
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

/// Builds a directory atomically: `fill` writes into a temporary directory, which is
/// renamed to `dir` only when `fill` succeeds. An existing `dir` is replaced only if
/// `overwrite` is set; otherwise it is an error.
pub fn write_dir(
    dir: &Path,
    overwrite: bool,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    if dir.exists() && !overwrite {
        anyhow::bail!(
            "{} already exists; choose another --out or pass --force to replace it",
            dir.display()
        );
    }
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create directory {}", parent.display()))?;
    }
    let tmp = temp_sibling(dir);
    if tmp.exists() {
        fs::remove_dir_all(&tmp).ok();
    }
    fs::create_dir(&tmp).with_context(|| format!("cannot create directory {}", tmp.display()))?;
    if let Err(e) = fill(&tmp) {
        fs::remove_dir_all(&tmp).ok();
        return Err(e);
    }
    if dir.exists() {
        let old = dir.with_file_name(format!(
            ".{}.{}.old",
            dir.file_name().unwrap_or_default().to_string_lossy(),
            std::process::id()
        ));
        fs::rename(dir, &old).with_context(|| format!("cannot move old {} away", dir.display()))?;
        fs::rename(&tmp, dir).with_context(|| format!("cannot rename into {}", dir.display()))?;
        fs::remove_dir_all(&old).ok();
    } else {
        fs::rename(&tmp, dir).with_context(|| format!("cannot rename into {}", dir.display()))?;
    }
    Ok(())
}
