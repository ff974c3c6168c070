//! The task store: one directory per task holding `scenes.safetensors` (all scene
//! tensors) and `manifest.json` (sources with hashes, parameters, counts, units).
//! Written atomically; read back with full consistency checks.

mod stats;

pub use stats::{SceneStats, Summary};

use crate::scenes::{SceneParams, SceneSet, Split};
use anyhow::{bail, ensure, Context, Result};
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Version of the store layout written by this build.
pub const STORE_VERSION: u32 = 2;
/// Name of the tensor file inside a task directory.
pub const TENSORS_FILE: &str = "scenes.safetensors";
/// Name of the manifest inside a task directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The largest manifest read (bytes).
const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// Checks a task name: 1 to 64 ASCII letters, digits, `-`, `_` or `.`, not starting
/// with `.` (a name is a folder name in runs and a label in reports).
pub fn check_task_name(name: &str) -> Result<()> {
    ensure!(
        (1..=64).contains(&name.len())
            && !name.starts_with('.')
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b)),
        "task name {name:?} is not allowed: use 1 to 64 ASCII letters, digits, '-', '_' or '.', \
         not starting with '.'"
    );
    Ok(())
}

/// One raw input file of a task.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SourceFile {
    /// Path as given on the command line.
    pub path: PathBuf,
    /// Reader used.
    pub format: String,
    /// BLAKE3 hash of the file's bytes (for highD, of the tracks file; `b3sum` prints the same).
    pub blake3: String,
    /// File size in bytes.
    pub bytes: u64,
    /// Data rows read.
    pub rows: u64,
    /// Contiguous tracks read.
    pub tracks: u64,
    /// Native frame rate (Hz).
    pub frame_rate_hz: f64,
    /// Scenes extracted from this file.
    pub scenes: u64,
}

/// Scene counts per split.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct Counts {
    /// Training scenes.
    pub train: u64,
    /// Validation scenes.
    pub val: u64,
    /// Test scenes.
    pub test: u64,
}

impl Counts {
    /// The scenes of each split in `scenes`, as its `split` tensor labels them.
    pub fn of(scenes: &SceneSet) -> Counts {
        let held = |k: Split| scenes.split.iter().filter(|&&s| s == k as u8).count() as u64;
        Counts {
            train: held(Split::Train),
            val: held(Split::Val),
            test: held(Split::Test),
        }
    }
}

/// The self-description of a task.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Store layout version.
    pub store_version: u32,
    /// Task name (the directory name by default).
    pub name: String,
    /// grtp version that wrote it.
    pub created_by: String,
    /// Input files.
    pub sources: Vec<SourceFile>,
    /// Reader settings (format, units, columns, location, ...).
    pub reader: serde_json::Value,
    /// Scene extraction parameters.
    pub scene_params: SceneParams,
    /// Units of every stored quantity.
    pub units: BTreeMap<String, String>,
    /// Scene counts per split.
    pub counts: Counts,
    /// Summary statistics of the scenes.
    pub summary: Summary,
    /// Name, dtype and shape of every tensor in the tensor file ([`TENSOR_LAYOUT`]).
    pub tensor_layout: Vec<[String; 3]>,
    /// BLAKE3 hash of the tensor file.
    pub tensors_blake3: String,
}

/// A task loaded from the store.
#[derive(Debug, Clone)]
pub struct Task {
    /// Its manifest.
    pub manifest: Manifest,
    /// Its scenes, grouped by split (train, val, test).
    pub scenes: SceneSet,
}

impl Task {
    /// Range of scene indices of one split.
    pub fn split_range(&self, split: Split) -> std::ops::Range<usize> {
        let c = self.manifest.counts;
        let (a, b) = (c.train as usize, (c.train + c.val) as usize);
        match split {
            Split::Train => 0..a,
            Split::Val => a..b,
            Split::Test => b..self.scenes.len(),
        }
    }
}

/// [`TENSOR_LAYOUT`] as recorded in every manifest.
pub fn tensor_layout() -> Vec<[String; 3]> {
    TENSOR_LAYOUT
        .iter()
        .map(|(n, d, s)| [n.to_string(), d.to_string(), s.to_string()])
        .collect()
}

/// Units of the stored tensors, as recorded in every manifest.
pub fn standard_units() -> BTreeMap<String, String> {
    [
        ("position", "m, scene frame: x lateral (to the target's right), y longitudinal, relative to the target at the current step"),
        ("time", "s"),
        ("size", "m (length, width)"),
        ("condition", "(lane offset -1/0/+1, (cell - 6) / 6)"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// BLAKE3 hash of a byte slice as lower-case hex.
pub fn blake3_hex(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * N);
    for &x in v {
        out.extend_from_slice(&f(x));
    }
    out
}

/// Names, dtypes and per-dimension sizes of the stored tensors, in file order.
/// `T` = tracks, `P` = points, `S` = scenes, `V` = vehicle rows.
pub const TENSOR_LAYOUT: [(&str, &str, &str); 14] = [
    ("track_offsets", "u32", "[T+1]"),
    ("track_xy", "f32", "[P, 2]"),
    ("track_first_step", "i64", "[T]"),
    ("track_vehicle_id", "i64", "[T]"),
    ("track_source", "u32", "[T]"),
    ("track_size", "f32", "[T, 2]"),
    ("scene_offsets", "u32", "[S+1]"),
    ("scene_step", "i64", "[S]"),
    ("scene_forward", "f32", "[S, 2]"),
    ("split", "u8", "[S]"),
    ("time_s", "f32", "[S]"),
    ("lane_changes", "u8", "[S]"),
    ("row_track", "u32", "[V]"),
    ("row_grid", "u8", "[V]"),
];

/// The key of the tensor file's metadata that records the manifest's counts and scene
/// parameters, so that the tensors' hash covers them.
const RECORD_KEY: &str = "grtp_manifest";

/// What the tensor file records of its manifest (JSON of counts and scene parameters).
fn record(counts: &Counts, params: &SceneParams) -> Result<String> {
    Ok(serde_json::to_string(
        &serde_json::json!({ "counts": counts, "scene_params": params }),
    )?)
}

/// Serialises the scenes (which must be grouped by split) to safetensors bytes, with
/// `counts` and `params` recorded in the file's metadata.
pub fn encode_scenes(s: &SceneSet, counts: &Counts, params: &SceneParams) -> Result<Vec<u8>> {
    use safetensors::tensor::TensorView;
    let (t, p, n, v) = (s.tracks(), s.track_xy.len() / 2, s.len(), s.row_track.len());
    let data: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "track_offsets",
            Dtype::U32,
            vec![t + 1],
            le_bytes(&s.track_offsets, u32::to_le_bytes),
        ),
        (
            "track_xy",
            Dtype::F32,
            vec![p, 2],
            le_bytes(&s.track_xy, f32::to_le_bytes),
        ),
        (
            "track_first_step",
            Dtype::I64,
            vec![t],
            le_bytes(&s.track_first_step, i64::to_le_bytes),
        ),
        (
            "track_vehicle_id",
            Dtype::I64,
            vec![t],
            le_bytes(&s.track_vehicle_id, i64::to_le_bytes),
        ),
        (
            "track_source",
            Dtype::U32,
            vec![t],
            le_bytes(&s.track_source, u32::to_le_bytes),
        ),
        (
            "track_size",
            Dtype::F32,
            vec![t, 2],
            le_bytes(&s.track_size, f32::to_le_bytes),
        ),
        (
            "scene_offsets",
            Dtype::U32,
            vec![n + 1],
            le_bytes(&s.scene_offsets, u32::to_le_bytes),
        ),
        (
            "scene_step",
            Dtype::I64,
            vec![n],
            le_bytes(&s.scene_step, i64::to_le_bytes),
        ),
        (
            "scene_forward",
            Dtype::F32,
            vec![n, 2],
            le_bytes(&s.scene_forward, f32::to_le_bytes),
        ),
        ("split", Dtype::U8, vec![n], s.split.clone()),
        (
            "time_s",
            Dtype::F32,
            vec![n],
            le_bytes(&s.time_s, f32::to_le_bytes),
        ),
        ("lane_changes", Dtype::U8, vec![n], s.lane_changes.clone()),
        (
            "row_track",
            Dtype::U32,
            vec![v],
            le_bytes(&s.row_track, u32::to_le_bytes),
        ),
        ("row_grid", Dtype::U8, vec![v], s.row_grid.clone()),
    ];
    let views = data
        .iter()
        .map(|(name, dt, shape, bytes)| Ok((*name, TensorView::new(*dt, shape.clone(), bytes)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
    let metadata =
        std::collections::HashMap::from([(RECORD_KEY.to_string(), record(counts, params)?)]);
    Ok(safetensors::serialize(views, Some(metadata))?)
}

/// Writes a task directory atomically.
pub fn write_task(
    dir: &Path,
    manifest: &mut Manifest,
    scenes: &SceneSet,
    overwrite: bool,
) -> Result<()> {
    check_task_name(&manifest.name)?;
    let bytes = encode_scenes(scenes, &manifest.counts, &manifest.scene_params)?;
    manifest.tensors_blake3 = blake3_hex(&bytes);
    let json = serde_json::to_vec_pretty(manifest)?;
    crate::atomic::write_dir(dir, overwrite, |tmp| {
        std::fs::write(tmp.join(TENSORS_FILE), &bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::write(tmp.join(MANIFEST_FILE), &json)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        Ok(())
    })
}

/// Reads only the manifest of a task directory (counts and statistics, without
/// loading or checking the scene tensors).
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let mpath = dir.join(MANIFEST_FILE);
    if !dir.is_dir() {
        bail!(
            "{}: not a task directory (make one with `grtp ingest`)",
            dir.display()
        );
    }
    let text = crate::data::read_bounded(&mpath, MAX_MANIFEST_BYTES)?;
    let manifest: Manifest = serde_json::from_slice(&text)
        .with_context(|| format!("{}: not a valid grtp task manifest", mpath.display()))?;
    ensure!(
        manifest.store_version == STORE_VERSION,
        "{}: store version {} is not supported (this grtp reads version {STORE_VERSION})",
        mpath.display(),
        manifest.store_version
    );
    check_task_name(&manifest.name).with_context(|| format!("{}: key name", mpath.display()))?;
    manifest
        .scene_params
        .validate()
        .with_context(|| format!("{}: key scene_params", mpath.display()))?;
    let c = manifest.counts;
    ensure!(
        c.train
            .checked_add(c.val)
            .and_then(|n| n.checked_add(c.test))
            .is_some_and(|n| n <= u32::MAX as u64),
        "{}: key counts: {} + {} + {} scenes is more than a store holds",
        mpath.display(),
        c.train,
        c.val,
        c.test
    );
    Ok(manifest)
}

/// Reads a task directory, checking the tensor hash and every shape.
pub fn read_task(dir: &Path) -> Result<Task> {
    let manifest = read_manifest(dir)?;
    let tpath = dir.join(TENSORS_FILE);
    let bytes = crate::data::read_input(&tpath)?;
    ensure!(
        blake3_hex(&bytes) == manifest.tensors_blake3,
        "{}: contents do not match the manifest's hash (file damaged or replaced)",
        tpath.display()
    );
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .with_context(|| format!("{}: not a safetensors file", tpath.display()))?;
    let recorded = meta.metadata().as_ref().and_then(|m| m.get(RECORD_KEY));
    ensure!(
        recorded.map(String::as_str)
            == Some(record(&manifest.counts, &manifest.scene_params)?.as_str()),
        "{}: keys counts and scene_params differ from what {} records (the manifest was edited); \
         ingest the task again",
        dir.join(MANIFEST_FILE).display(),
        tpath.display()
    );
    let st = SafeTensors::deserialize(&bytes)
        .with_context(|| format!("{}: not a safetensors file", tpath.display()))?;
    let get = |name: &str, dtype: Dtype, shape: &[Option<usize>]| -> Result<Vec<u8>> {
        let t = st
            .tensor(name)
            .with_context(|| format!("{}: tensor '{name}' missing", tpath.display()))?;
        ensure!(
            t.dtype() == dtype,
            "{}: tensor '{name}' has dtype {:?}, expected {dtype:?}",
            tpath.display(),
            t.dtype()
        );
        ensure!(
            t.shape().len() == shape.len()
                && t.shape()
                    .iter()
                    .zip(shape)
                    .all(|(a, b)| b.is_none_or(|b| *a == b)),
            "{}: tensor '{name}' has shape {:?}",
            tpath.display(),
            t.shape()
        );
        Ok(t.data().to_vec())
    };
    fn words<const N: usize, T>(b: Vec<u8>, f: impl Fn([u8; N]) -> T) -> Vec<T> {
        b.chunks_exact(N)
            .map(|c| f(c.try_into().expect("chunk of N bytes")))
            .collect()
    }
    let track_offsets = words(
        get("track_offsets", Dtype::U32, &[None])?,
        u32::from_le_bytes,
    );
    let scene_offsets = words(
        get("scene_offsets", Dtype::U32, &[None])?,
        u32::from_le_bytes,
    );
    ensure!(
        !track_offsets.is_empty() && !scene_offsets.is_empty(),
        "{}: empty offsets",
        tpath.display()
    );
    let (t, p) = (
        track_offsets.len() - 1,
        *track_offsets.last().unwrap() as usize,
    );
    let (n, v) = (
        scene_offsets.len() - 1,
        *scene_offsets.last().unwrap() as usize,
    );
    let scenes = SceneSet {
        track_xy: words(
            get("track_xy", Dtype::F32, &[Some(p), Some(2)])?,
            f32::from_le_bytes,
        ),
        track_first_step: words(
            get("track_first_step", Dtype::I64, &[Some(t)])?,
            i64::from_le_bytes,
        ),
        track_vehicle_id: words(
            get("track_vehicle_id", Dtype::I64, &[Some(t)])?,
            i64::from_le_bytes,
        ),
        track_source: words(
            get("track_source", Dtype::U32, &[Some(t)])?,
            u32::from_le_bytes,
        ),
        track_size: words(
            get("track_size", Dtype::F32, &[Some(t), Some(2)])?,
            f32::from_le_bytes,
        ),
        scene_step: words(
            get("scene_step", Dtype::I64, &[Some(n)])?,
            i64::from_le_bytes,
        ),
        scene_forward: words(
            get("scene_forward", Dtype::F32, &[Some(n), Some(2)])?,
            f32::from_le_bytes,
        ),
        split: get("split", Dtype::U8, &[Some(n)])?,
        time_s: words(get("time_s", Dtype::F32, &[Some(n)])?, f32::from_le_bytes),
        lane_changes: get("lane_changes", Dtype::U8, &[Some(n)])?,
        row_track: words(
            get("row_track", Dtype::U32, &[Some(v)])?,
            u32::from_le_bytes,
        ),
        row_grid: get("row_grid", Dtype::U8, &[Some(v)])?,
        track_offsets,
        scene_offsets,
    };
    check_indices(&scenes, &manifest.scene_params)
        .with_context(|| format!("{}: inconsistent tensors", tpath.display()))?;
    let c = manifest.counts;
    let tensors = Counts::of(&scenes);
    ensure!(
        tensors == c && (tensors.train + tensors.val + tensors.test) as usize == n,
        "{}: key counts says {} train, {} val, {} test scenes; the split tensor holds {}, {}, {} \
         of {n}",
        dir.join(MANIFEST_FILE).display(),
        c.train,
        c.val,
        c.test,
        tensors.train,
        tensors.val,
        tensors.test
    );
    Ok(Task { manifest, scenes })
}

/// Checks that every index in `s` points inside its target and that every scene's
/// window lies within each of its vehicles' tracks.
fn check_indices(s: &SceneSet, p: &SceneParams) -> Result<()> {
    ensure!(
        s.track_offsets.windows(2).all(|w| w[0] <= w[1]),
        "track offsets decrease"
    );
    ensure!(
        s.scene_offsets.windows(2).all(|w| w[0] < w[1]),
        "a scene has no vehicle"
    );
    ensure!(
        s.split.windows(2).all(|w| w[0] <= w[1]),
        "scenes are not grouped by split"
    );
    ensure!(
        s.row_grid.iter().all(|&g| (g as usize) < 3 * p.cells),
        "grid index out of range"
    );
    let (h, f) = (p.history as i64, p.future as i64);
    for sc in 0..s.len() {
        for r in s.rows(sc) {
            let t = s.row_track[r] as usize;
            ensure!(
                t < s.tracks(),
                "row {r} points to track {t} of {}",
                s.tracks()
            );
            let first = s.track_first_step[t];
            let last =
                first.saturating_add((s.track_offsets[t + 1] - s.track_offsets[t]) as i64 - 1);
            let k = s.scene_step[sc];
            ensure!(
                k.saturating_sub(h - 1) >= first && k.saturating_add(f) <= last,
                "scene {sc}: window outside track {t}"
            );
        }
    }
    Ok(())
}
/// A reference to a task by name, tensor hash and training scenes: what a model,
/// generator or MDN card records of the data it learned.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TaskRef {
    /// Task name.
    pub name: String,
    /// BLAKE3 hash of its tensor file.
    pub tensors_blake3: String,
    /// Training scenes.
    pub train_scenes: u64,
}

impl TaskRef {
    /// Reference to `task`.
    pub fn of(task: &Task) -> TaskRef {
        TaskRef {
            name: task.manifest.name.clone(),
            tensors_blake3: task.manifest.tensors_blake3.clone(),
            train_scenes: task.manifest.counts.train,
        }
    }
}
