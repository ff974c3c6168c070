//! Tests of the simulator through its written files: determinism, physical
//! consistency (no overlaps, merges before the lane end), behaviour per preset
//! and exact format layout.

use super::writers::{
    FOOT, HIGHD_META_HEADER, HIGHD_RECORDING_HEADER, HIGHD_TRACKS_HEADER, INTERACTION_ANGLE,
    INTERACTION_HEADER, INTERACTION_ORIGIN,
};
use super::*;
use std::fs;

/// One trajectory row in a format-independent form.
#[derive(Debug, Clone)]
struct Row {
    id: u32,
    frame: u32,
    /// Lane as numbered in the file.
    lane: i64,
    /// Longitudinal extent [lo, hi] along the file's road axis (m).
    lo: f64,
    hi: f64,
    /// Speed (m/s).
    speed: f64,
    truck: bool,
}

fn cols(line: &str, sep: Option<char>) -> Vec<f64> {
    let parts: Vec<&str> = match sep {
        Some(c) => line.split(c).collect(),
        None => line.split_whitespace().collect(),
    };
    parts
        .iter()
        .map(|p| p.parse::<f64>().unwrap_or(f64::NAN))
        .collect()
}

/// Runs `preset` for `minutes` into a fresh temporary directory.
fn run(preset: &str, minutes: f64, seed: u64) -> (tempfile::TempDir, SimulationOutput) {
    let dir = tempfile::tempdir().unwrap();
    let out = simulate(preset, minutes, seed, dir.path(), false).unwrap();
    (dir, out)
}

/// Parses the trajectory rows of a simulation output, checking the layout.
fn parse(out: &SimulationOutput) -> Vec<Row> {
    let text = fs::read_to_string(&out.files[0]).unwrap();
    let mut rows = Vec::new();
    match out.format.as_str() {
        "ngsim" => {
            for line in text.lines() {
                let c = cols(line, None);
                assert_eq!(c.len(), 18, "NGSIM row without 18 columns: {line}");
                assert!(
                    c.iter().all(|x| x.is_finite()),
                    "non-numeric NGSIM row: {line}"
                );
                assert_eq!(c[3], 100.0 * c[1] + 1_118_846_978_900.0);
                rows.push(Row {
                    id: c[0] as u32,
                    frame: c[1] as u32,
                    lane: c[13] as i64,
                    lo: (c[5] - c[8]) * FOOT,
                    hi: c[5] * FOOT,
                    speed: c[11] * FOOT,
                    truck: c[10] == 3.0,
                });
            }
        }
        "highd" => {
            let mut lines = text.lines();
            assert_eq!(lines.next(), Some(HIGHD_TRACKS_HEADER));
            for line in lines {
                let c = cols(line, Some(','));
                assert_eq!(c.len(), 25, "highD row without 25 columns: {line}");
                rows.push(Row {
                    id: c[1] as u32,
                    frame: c[0] as u32,
                    lane: c[24] as i64,
                    lo: c[2],
                    hi: c[2] + c[4],
                    speed: c[6].abs(),
                    truck: c[4] > 8.0,
                });
            }
        }
        "interaction" => {
            let mut lines = text.lines();
            assert_eq!(lines.next(), Some(INTERACTION_HEADER));
            let (sin, cos) = INTERACTION_ANGLE.sin_cos();
            for line in lines {
                let f: Vec<&str> = line.split(',').collect();
                assert_eq!(f.len(), 11, "INTERACTION row without 11 columns: {line}");
                assert_eq!(f[3], "car");
                let c = cols(line, Some(','));
                assert_eq!(c[2], 100.0 * c[1]);
                let (dx, dy) = (c[4] - INTERACTION_ORIGIN.0, c[5] - INTERACTION_ORIGIN.1);
                let (u, w) = (dx * cos + dy * sin, -dx * sin + dy * cos);
                rows.push(Row {
                    id: c[0] as u32,
                    frame: c[1] as u32,
                    lane: (-w / 3.5).floor() as i64 + 1,
                    lo: u - c[9] / 2.0,
                    hi: u + c[9] / 2.0,
                    speed: c[6].hypot(c[7]),
                    truck: c[9] > 8.0,
                });
            }
        }
        other => panic!("unexpected format {other}"),
    }
    assert_eq!(rows.len() as u64, out.rows);
    rows
}

/// Rows grouped by id ascending, frames ascending and contiguous within an id.
fn check_order(rows: &[Row]) {
    for w in rows.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!(
            b.id > a.id || (b.id == a.id && b.frame == a.frame + 1),
            "bad order {a:?} -> {b:?}"
        );
    }
}

/// No two vehicles of one lane overlap in any frame.
fn check_no_overlap(rows: &[Row]) {
    let mut sorted: Vec<&Row> = rows.iter().collect();
    sorted.sort_by(|a, b| {
        (a.frame, a.lane)
            .cmp(&(b.frame, b.lane))
            .then(a.lo.total_cmp(&b.lo))
    });
    for w in sorted.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.frame, a.lane) == (b.frame, b.lane) {
            assert!(
                b.lo >= a.hi - 0.03,
                "overlap in frame {} lane {}: {a:?} {b:?}",
                a.frame,
                a.lane
            );
        }
    }
}

/// Number of vehicles whose lane changes at least once.
fn vehicles_changing_lane(rows: &[Row]) -> usize {
    let mut count = 0;
    let mut start = 0;
    for i in 1..=rows.len() {
        if i == rows.len() || rows[i].id != rows[start].id {
            count += usize::from(rows[start..i].iter().any(|r| r.lane != rows[start].lane));
            start = i;
        }
    }
    count
}

/// Share of rows satisfying `pred`.
fn share(rows: &[&Row], pred: impl Fn(&Row) -> bool) -> f64 {
    rows.iter().filter(|r| pred(r)).count() as f64 / rows.len().max(1) as f64
}

fn mean_speed(rows: &[&Row]) -> f64 {
    rows.iter().map(|r| r.speed).sum::<f64>() / rows.len().max(1) as f64
}

/// Checks shared by every preset; returns the rows.
fn common(preset: &str, minutes: f64) -> (tempfile::TempDir, SimulationOutput, Vec<Row>) {
    let (dir, out) = run(preset, minutes, 42);
    assert_eq!(out.preset, preset);
    assert!(
        out.vehicles > 20,
        "{preset}: only {} vehicles",
        out.vehicles
    );
    let rows = parse(&out);
    check_order(&rows);
    check_no_overlap(&rows);
    let changers = vehicles_changing_lane(&rows);
    assert!(
        changers >= 3,
        "{preset}: only {changers} vehicles changed lane"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&fs::read(dir.path().join("simulation.json")).unwrap()).unwrap();
    assert_eq!(json["preset"], preset);
    assert_eq!(json["rows"], out.rows);
    assert!(json["parameters"]["road_length"].as_f64().unwrap() > 0.0);
    (dir, out, rows)
}

/// Vehicles seen in the ramp lane never pass its end there, and most reach a main lane.
fn check_ramp(preset: &str, rows: &[Row]) {
    let p = presets::preset(preset).unwrap();
    let ramp = p.ramp.unwrap();
    let ramp_lane = i64::from(p.main_lanes) + 1;
    let in_ramp: Vec<&Row> = rows.iter().filter(|r| r.lane == ramp_lane).collect();
    assert!(!in_ramp.is_empty(), "{preset}: nobody used the ramp lane");
    for r in &in_ramp {
        assert!(
            r.hi <= ramp.end + 0.01,
            "{preset}: still in ramp lane past its end: {r:?}"
        );
    }
    let mut ramp_ids: Vec<u32> = in_ramp.iter().map(|r| r.id).collect();
    ramp_ids.dedup();
    let merged = ramp_ids
        .iter()
        .filter(|&&id| rows.iter().any(|r| r.id == id && r.lane < ramp_lane))
        .count();
    assert!(
        merged * 2 >= ramp_ids.len(),
        "{preset}: {merged} of {} merged",
        ramp_ids.len()
    );
}

#[test]
fn same_seed_gives_identical_files_other_seed_differs() {
    let (_a, first) = run("urban-merge", 1.0, 7);
    let (_b, again) = run("urban-merge", 1.0, 7);
    let (_c, other) = run("urban-merge", 1.0, 8);
    assert_eq!(first.files.len(), again.files.len());
    for (x, y) in first.files.iter().zip(&again.files) {
        assert_eq!(
            fs::read(x).unwrap(),
            fs::read(y).unwrap(),
            "{} differs",
            x.display()
        );
    }
    assert_ne!(
        fs::read(&first.files[0]).unwrap(),
        fs::read(&other.files[0]).unwrap()
    );
    assert_ne!(mix_seed(7, "us-dense"), mix_seed(7, "us-dense-late"));
}

#[test]
fn rejects_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let err = simulate("nowhere", 1.0, 1, dir.path(), false)
        .unwrap_err()
        .to_string();
    for name in PRESETS {
        assert!(err.contains(name), "error does not list {name}: {err}");
    }
    for minutes in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(simulate("us-dense", minutes, 1, dir.path(), false).is_err());
    }
}

#[test]
fn us_dense_is_dense_and_merges() {
    let (_d, _out, rows) = common("us-dense", 1.5);
    let all: Vec<&Row> = rows.iter().collect();
    let mid = share(&all, |r| (8.0..=20.0).contains(&r.speed));
    assert!(mid > 0.5, "us-dense: only {mid:.2} of speeds in 8–20 m/s");
    check_ramp("us-dense", &rows);
}

#[test]
fn us_dense_late_is_faster_and_lighter() {
    let (_d, late, late_rows) = common("us-dense-late", 1.5);
    let (_e, dense) = run("us-dense", 1.5, 42);
    let dense_rows = parse(&dense);
    check_ramp("us-dense-late", &late_rows);
    let late_mean = mean_speed(&late_rows.iter().collect::<Vec<_>>());
    let dense_mean = mean_speed(&dense_rows.iter().collect::<Vec<_>>());
    assert!(
        late_mean > dense_mean + 1.0,
        "late {late_mean:.1} vs dense {dense_mean:.1}"
    );
    assert!(
        late.vehicles < dense.vehicles,
        "{} vs {}",
        late.vehicles,
        dense.vehicles
    );
}

#[test]
fn us_congested_has_stop_and_go() {
    let (_d, _out, rows) = common("us-congested", 1.5);
    let all: Vec<&Row> = rows.iter().collect();
    let slow = share(&all, |r| r.speed < 5.0);
    assert!(
        slow > 0.3,
        "us-congested: only {slow:.2} of speeds below 5 m/s"
    );
    let stopped = share(&all, |r| r.speed < 0.5);
    assert!(stopped > 0.01, "us-congested: no standstill ({stopped:.3})");
    check_ramp("us-congested", &rows);
}

#[test]
fn autobahn_trucks_are_slow_and_keep_right() {
    let (dir, out, rows) = common("autobahn", 1.5);
    assert_eq!(out.files.len(), 3);
    let meta = fs::read_to_string(dir.path().join("01_tracksMeta.csv")).unwrap();
    assert_eq!(meta.lines().next(), Some(HIGHD_META_HEADER));
    assert_eq!(meta.lines().count() as u64, out.vehicles + 1);
    assert!(meta.contains(",Truck,1,") && meta.contains(",Car,2,"));
    let rec = fs::read_to_string(dir.path().join("01_recordingMeta.csv")).unwrap();
    let mut lines = rec.lines();
    assert_eq!(lines.next(), Some(HIGHD_RECORDING_HEADER));
    let values = lines.next().unwrap();
    assert!(values.starts_with("1,25,"), "{values}");
    assert!(
        values.ends_with(",10.0;13.7;17.4;21.1,24.6;28.3;32.0;35.7"),
        "{values}"
    );
    let lanes: Vec<i64> = {
        let mut l: Vec<i64> = rows.iter().map(|r| r.lane).collect();
        l.sort_unstable();
        l.dedup();
        l
    };
    assert_eq!(lanes, vec![2, 3, 4, 6, 7, 8]);
    let trucks: Vec<&Row> = rows.iter().filter(|r| r.truck).collect();
    let cars: Vec<&Row> = rows.iter().filter(|r| !r.truck).collect();
    assert!(!trucks.is_empty() && !cars.is_empty());
    let (vt, vc) = (mean_speed(&trucks), mean_speed(&cars));
    assert!(vc > vt + 3.0, "cars {vc:.1} m/s vs trucks {vt:.1} m/s");
    let right = share(&trucks, |r| r.lane == 2 || r.lane == 8);
    assert!(
        right > 0.7,
        "only {right:.2} of truck rows in the right-most lane"
    );
}

#[test]
fn urban_merge_merges_at_urban_speed() {
    let (_d, _out, rows) = common("urban-merge", 2.0);
    let all: Vec<&Row> = rows.iter().collect();
    let v = mean_speed(&all);
    assert!((4.0..14.0).contains(&v), "urban mean speed {v:.1} m/s");
    check_ramp("urban-merge", &rows);
}
