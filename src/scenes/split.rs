//! Deterministic 7:1:2 train/val/test split by vehicle id.

use crate::data::Recording;
use std::collections::BTreeMap;

/// Train, validation or test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Split {
    /// Training split (first 70 % of vehicle ids).
    Train = 0,
    /// Validation split (next 10 %).
    Val = 1,
    /// Test split (last 20 %).
    Test = 2,
}

impl Split {
    /// All splits in store order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// Assigns every vehicle of `rec` to a split, per neighbourhood group, by the rank of
/// its id (ids grow with entry time, so this is effectively a temporal split, as in
/// CS-LSTM): the first round(0.7 n) ids train, up to round(0.8 n) validation, the rest
/// test. Only vehicles seen within `span` (s from the recording's first frame, the
/// scene filter `--from`/`--to`) are ranked, so a task cut from part of a recording
/// splits its own vehicles 7:1:2. Returns the split of each track of `rec`.
pub fn split_by_vehicle(rec: &Recording, span: (Option<f64>, Option<f64>)) -> Vec<Split> {
    let mut ids: BTreeMap<i64, Vec<i64>> = BTreeMap::new();
    let t_origin = rec.tracks.iter().map(|t| t.first_frame).min().unwrap_or(0) as f64;
    let (from, to) = span;
    for t in &rec.tracks {
        // Only vehicles seen inside the time span are ranked, so that a task cut from
        // part of a recording still splits its own vehicles 7:1:2.
        let start = (t.first_frame as f64 - t_origin) / rec.frame_rate_hz;
        let end = start + t.x.len().saturating_sub(1) as f64 / rec.frame_rate_hz;
        if from.is_some_and(|f| end < f) || to.is_some_and(|e| start > e) {
            continue;
        }
        let v = ids.entry(t.group).or_default();
        if v.last() != Some(&t.id) {
            v.push(t.id);
        }
    }
    let mut assign: BTreeMap<(i64, i64), Split> = BTreeMap::new();
    for (g, mut v) in ids {
        v.sort_unstable();
        v.dedup();
        let n = v.len() as f64;
        let (ul1, ul2) = ((0.7 * n).round() as usize, (0.8 * n).round() as usize);
        for (rank, id) in v.into_iter().enumerate() {
            let s = if rank < ul1 {
                Split::Train
            } else if rank < ul2 {
                Split::Val
            } else {
                Split::Test
            };
            assign.insert((g, id), s);
        }
    }
    // Vehicles outside the span give no scene; they are put in train.
    rec.tracks
        .iter()
        .map(|t| {
            assign
                .get(&(t.group, t.id))
                .copied()
                .unwrap_or(Split::Train)
        })
        .collect()
}
