//! `grtp ingest`: raw files → recordings → scenes → one task in the store.

use crate::data::columns::CsvOptions;
use crate::data::{self, Recording};
use crate::scenes::{extract, SceneParams, SceneSet};
use crate::store::{self, Counts, Manifest, SourceFile, Summary};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Raw input formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// NGSIM classic 18-column text or DOT portal CSV (feet, 10 Hz).
    Ngsim,
    /// highD `XX_tracks.csv` + meta files (metres, 25 Hz).
    Highd,
    /// INTERACTION `vehicle_tracks_NNN.csv` (metres, 10 Hz).
    Interaction,
    /// CommonRoad scenario XML.
    Commonroad,
    /// Column-mapped CSV (`--columns`, `--units`, `--rate`).
    Csv,
    /// SUMO floating-car data (`sumo --fcd-output`, metres, any step length).
    #[serde(rename = "sumo-fcd")]
    SumoFcd,
}

/// Format-specific reader settings.
#[derive(Debug, Clone, Serialize)]
pub struct ReaderOptions {
    /// The format.
    pub format: Format,
    /// NGSIM DOT export: the location to keep.
    pub location: Option<String>,
    /// Column-mapped CSV settings (required for `csv`).
    pub csv: Option<CsvOptions>,
}

impl ReaderOptions {
    /// Reads one file.
    pub fn read(&self, path: &Path) -> Result<Recording> {
        match self.format {
            Format::Ngsim => data::ngsim::read(path, self.location.as_deref()),
            Format::Highd => data::highd::read(path),
            Format::Interaction => data::interaction::read(path),
            Format::Commonroad => data::commonroad::read(path),
            Format::SumoFcd => data::sumo::read(path),
            Format::Csv => data::columns::read(
                path,
                self.csv.as_ref().context("--format csv needs --columns")?,
            ),
        }
    }
}

/// Reads `files`, extracts scenes and returns the manifest and scenes (grouped by
/// split), ready for [`store::write_task`].
pub fn ingest(
    files: &[PathBuf],
    reader: &ReaderOptions,
    params: &SceneParams,
    name: &str,
    quiet: bool,
) -> Result<(Manifest, SceneSet)> {
    params.validate()?;
    store::check_task_name(name).context("choose another --name")?;
    if files.is_empty() {
        bail!("no input file given");
    }
    let mut inputs: Vec<PathBuf> = Vec::new();
    for f in files {
        if !f.exists() {
            bail!("{}: no such file", f.display());
        }
        let f = if reader.format == Format::Highd {
            data::highd::HighdFiles::locate(f)?.tracks
        } else {
            f.clone()
        };
        if !inputs.contains(&f) {
            inputs.push(f);
        }
    }
    let bar = crate::progress::bar(
        inputs.len() as u64,
        "{spinner} ingest [{bar:30}] {pos}/{len} files  {elapsed}  {msg}",
        quiet,
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let mut all = SceneSet::default();
    let mut sources = Vec::new();
    for (i, path) in inputs.iter().enumerate() {
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        bar.set_message(format!("{name}: reading"));
        // Hash the file while it is parsed.
        let (rec, hash) = std::thread::scope(|s| {
            let hash = s.spawn(|| data::hash_input(path));
            (reader.read(path), hash.join().expect("hash thread"))
        });
        let (rec, (blake3, bytes)) = (rec?, hash?);
        bar.set_message(format!("{name}: {} rows, cutting scenes", rec.rows));
        let scenes = extract(&rec, i as u32, params)?;
        sources.push(SourceFile {
            path: path.clone(),
            format: rec.format.clone(),
            blake3,
            bytes,
            rows: rec.rows,
            tracks: rec.tracks.len() as u64,
            frame_rate_hz: rec.frame_rate_hz,
            scenes: scenes.len() as u64,
        });
        all.append(&scenes);
        bar.inc(1);
    }
    bar.finish_and_clear();
    if !quiet {
        eprintln!(
            "read {} file(s), {} scenes; writing the task",
            inputs.len(),
            all.len()
        );
    }
    if all.is_empty() {
        bail!(
            "no scene left after filters in {} file(s): a scene needs a target with {} s of history and {} s \
             of future{}{}; relax --vehicles/--from/--to or check the input",
            inputs.len(),
            (params.history - 1) as f64 / params.rate_hz,
            params.future as f64 / params.rate_hz,
            params.vehicles.map(|(a, b)| format!(", {a}..{b} vehicles")).unwrap_or_default(),
            match (params.from_s, params.to_s) {
                (None, None) => String::new(),
                (f, t) => format!(", window inside {:?}..{:?} s", f, t),
            }
        );
    }
    let scenes = all.grouped_by_split();
    let manifest = Manifest {
        store_version: store::STORE_VERSION,
        name: name.to_string(),
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        sources,
        reader: serde_json::to_value(reader)?,
        scene_params: params.clone(),
        units: store::standard_units(),
        counts: Counts::of(&scenes),
        summary: Summary::of(&scenes, params),
        tensor_layout: store::tensor_layout(),
        tensors_blake3: String::new(),
    };
    Ok((manifest, scenes))
}
