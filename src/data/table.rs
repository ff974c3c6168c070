//! A header-addressed CSV reader shared by the CSV-based formats.

use super::{input_error, parse_integer, parse_number};
use anyhow::Result;
use std::path::{Path, PathBuf};

/// A CSV file opened with its header; columns are found case-insensitively.
pub struct Table {
    path: PathBuf,
    header: Vec<String>,
    reader: csv::Reader<std::fs::File>,
    record: csv::ByteRecord,
    line: u64,
}

impl Table {
    /// Opens `path` and reads its header row.
    pub fn open(path: &Path) -> Result<Table> {
        let file = super::open_input(path)?;
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(file);
        let header = reader
            .headers()
            .map_err(|e| input_error(path, Some(1), format!("cannot read the header: {e}")))?
            .iter()
            .map(|h| h.trim().trim_start_matches('\u{feff}').to_string())
            .collect::<Vec<_>>();
        if header.iter().all(|h| h.is_empty()) {
            return Err(input_error(path, Some(1), "empty file or empty header row"));
        }
        Ok(Table {
            path: path.to_path_buf(),
            header,
            reader,
            record: csv::ByteRecord::new(),
            line: 1,
        })
    }

    /// Index of the column named `name` (case-insensitive), if present.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.header
            .iter()
            .position(|h| h.eq_ignore_ascii_case(name))
    }

    /// Index of a required column, or an error that lists the columns found.
    pub fn column(&self, name: &str) -> Result<usize> {
        self.find(name).ok_or_else(|| {
            input_error(
                &self.path,
                Some(1),
                format!(
                    "missing column '{name}' (found: {})",
                    self.header.join(", ")
                ),
            )
        })
    }

    /// Advances to the next record; false at the end of the file. Records whose field
    /// count differs from the header's are errors (usually a truncated last line).
    pub fn next_record(&mut self) -> Result<bool> {
        loop {
            let more = self
                .reader
                .read_byte_record(&mut self.record)
                .map_err(|e| {
                    input_error(
                        &self.path,
                        Some(self.line + 1),
                        format!("malformed CSV: {e}"),
                    )
                })?;
            if !more {
                return Ok(false);
            }
            self.line = self.record.position().map_or(self.line + 1, |p| p.line());
            if self.record.len() == self.header.len() {
                return Ok(true);
            }
            // Blank lines are skipped; anything else of the wrong width is an error.
            if !(self.record.len() == 1 && self.record[0].is_empty()) {
                return Err(input_error(
                    &self.path,
                    Some(self.line),
                    format!(
                        "{} fields where the header has {} (truncated or malformed line)",
                        self.record.len(),
                        self.header.len()
                    ),
                ));
            }
        }
    }

    /// Line number of the current record.
    pub fn line(&self) -> u64 {
        self.line
    }

    /// Raw text of a cell of the current record.
    pub fn text(&self, col: usize) -> &[u8] {
        &self.record[col]
    }

    /// Numeric cell of the current record.
    pub fn number(&self, col: usize) -> Result<f64> {
        parse_number(&self.record[col], &self.path, self.line, &self.header[col])
    }

    /// Integer cell of the current record.
    pub fn integer(&self, col: usize) -> Result<i64> {
        parse_integer(&self.record[col], &self.path, self.line, &self.header[col])
    }
}
