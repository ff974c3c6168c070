//! Scene extraction on the real recordings in `shared/data/real`: these fail if grid
//! building, unit conversion, the readers or the split break.

mod common;

use grtp::data::columns::{ColumnMap, CsvOptions, Units};
use grtp::data::{self, CoordFrame};
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::{extract, SceneParams, Split};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;

fn csv_reader(columns: &str, units: Units) -> ReaderOptions {
    ReaderOptions {
        format: Format::Csv,
        location: None,
        csv: Some(CsvOptions {
            columns: columns.parse::<ColumnMap>().unwrap(),
            units,
            rate_hz: 10.0,
            frame: CoordFrame::Road,
        }),
    }
}

const US101_COLUMNS: &str = "id=Vehicle_ID,frame=Frame_ID,x=local_x(m),y=local_y(m)";

/// Hand-checked with the flattened CSV of USA_US101-4_1_T-1: at t = 3.0 s, vehicle 401
/// is 2.71 m to the left of and 3.92 m ahead of vehicle 400 (in 400's heading frame),
/// so it is one lane left (−1) in cell round((3.92 + 27.432) / 4.572) = 7. Vehicle 389
/// would be in lane +1, cell 9, but its track ends before the 8 s window does.
#[test]
fn commonroad_neighbours_fall_in_hand_checked_cells() {
    let Some(real) = common::real_data("commonroad_neighbours_fall_in_hand_checked_cells") else {
        return;
    };
    let rec = data::commonroad::read(&real.join("commonroad_ngsim/USA_US101-4_1_T-1.xml")).unwrap();
    assert_eq!(rec.tracks.len(), 22);
    let p = SceneParams::default();
    let s = extract(&rec, 0, &p).unwrap();
    let scene = (0..s.len())
        .find(|&i| s.vehicle_id(s.rows(i).start) == 400 && (s.time_s[i] - 3.0).abs() < 1e-4)
        .expect("scene of vehicle 400 at 3.0 s");
    let rows = s.rows(scene);
    let a = rows.start;
    assert_eq!(
        rows.clone().map(|r| s.vehicle_id(r)).collect::<Vec<_>>(),
        vec![400, 401]
    );
    assert_eq!(&s.row_grid[rows.clone()], &[19, 7]);
    assert_eq!(s.condition(a, 13), [0.0, 0.0]);
    assert_eq!(s.condition(a + 1, 13), [-1.0, 1.0 / 6.0]);
    let w = p.window();
    let now = |row: usize| s.position(scene, row, p.history - 1, p.history);
    assert_eq!(now(a), (0.0, 0.0));
    let (lat, lon) = now(a + 1);
    assert!(
        (lat + 2.71).abs() < 0.01 && (lon - 3.92).abs() < 0.01,
        "{lat} {lon}"
    );
    // Ids 400 and 401 rank 13 and 14 of 22: training split (ranks < round(0.7·22) = 15);
    // 405 (rank 15) is the first validation vehicle and so never their neighbour.
    assert_eq!(s.split[scene], Split::Train as u8);
    let val_targets: Vec<i64> = (0..s.len())
        .filter(|&i| s.split[i] == Split::Val as u8)
        .map(|i| s.vehicle_id(s.rows(i).start))
        .collect();
    assert!(val_targets.contains(&405) && !val_targets.contains(&401));
    // The target keeps its heading: its future moves forward (+y), not sideways.
    let (x, y) = s.position(scene, a, w - 1, p.history);
    assert!(y > 20.0 && x.abs() < 3.0, "{x} {y}");
    // The stored window is the same point sequence.
    let mut window = Vec::new();
    s.window(scene, a + 1, &p, &mut window);
    assert_eq!(
        (window[2 * (p.history - 1)], window[2 * p.history - 1]),
        now(a + 1)
    );
}

/// Every state of the XML, in both the 2018a layout (time in seconds) and 2020a, is
/// read: counts and positions match the independently flattened CSV.
#[test]
fn commonroad_reader_matches_flattened_csv() {
    let Some(real) = common::real_data("commonroad_reader_matches_flattened_csv") else {
        return;
    };
    for id in [
        "C-USA_US101-30_1_T-1",
        "USA_Lanker-1_10_T-1",
        "USA_Peach-2_1_T-1",
    ] {
        let rec = data::commonroad::read(&real.join(format!("commonroad_ngsim/{id}.xml"))).unwrap();
        let text =
            std::fs::read_to_string(real.join(format!("commonroad_ngsim/{id}.csv"))).unwrap();
        let mut rows: BTreeMap<(i64, i64), (f64, f64)> = BTreeMap::new();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            rows.insert(
                (f[1].parse().unwrap(), f[5].parse().unwrap()),
                (f[6].parse().unwrap(), f[7].parse().unwrap()),
            );
        }
        let n: usize = rec.tracks.iter().map(|t| t.len()).sum();
        assert_eq!(n, rows.len(), "{id}");
        for t in &rec.tracks {
            for (i, (&x, &y)) in t.x.iter().zip(&t.y).enumerate() {
                let (cx, cy) = rows[&(t.id, t.first_frame + i as i64)];
                assert!(
                    (x - cx).abs() < 1e-9 && (y - cy).abs() < 1e-9,
                    "{id} vehicle {}",
                    t.id
                );
            }
        }
    }
}

/// The metric US-101 subset written back in feet as an NGSIM classic text file reads
/// to the same metres; the same feet values declared as metres are rejected.
#[test]
fn feet_and_metres_agree_and_mixups_are_caught() {
    let Some(real) = common::real_data("feet_and_metres_agree_and_mixups_are_caught") else {
        return;
    };
    let metric = real.join("ngsim_us101_chenshimao/us101_0820am-0835am_subset_metric.csv");
    let reader = csv_reader(US101_COLUMNS, Units::M);
    let rec_m = reader.read(&metric).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let ft_txt = dir.path().join("us101-ft.txt");
    let ft_csv = dir.path().join("us101-ft.csv");
    let (mut txt, mut csv) = (
        std::fs::File::create(&ft_txt).unwrap(),
        std::fs::File::create(&ft_csv).unwrap(),
    );
    writeln!(csv, "Vehicle_ID,Frame_ID,x_ft,y_ft").unwrap();
    for t in &rec_m.tracks {
        for i in 0..t.len() {
            let (x, y, f) = (
                t.x[i] / data::FEET,
                t.y[i] / data::FEET,
                t.first_frame + i as i64,
            );
            writeln!(
                txt,
                "{} {f} {} 0 {x:.6} {y:.6} 0 0 15.0 6.0 2 0 0 1 0 0 0 0",
                t.id,
                t.len()
            )
            .unwrap();
            writeln!(csv, "{},{f},{x:.6},{y:.6}", t.id).unwrap();
        }
    }
    drop((txt, csv));
    let rec_ft = data::ngsim::read(&ft_txt, None).unwrap();
    assert_eq!(rec_ft.tracks.len(), rec_m.tracks.len());
    for (a, b) in rec_m.tracks.iter().zip(&rec_ft.tracks) {
        assert_eq!(
            (a.id, a.first_frame, a.len()),
            (b.id, b.first_frame, b.len())
        );
        for i in 0..a.len() {
            assert!((a.x[i] - b.x[i]).abs() < 1e-5 && (a.y[i] - b.y[i]).abs() < 1e-5);
        }
        assert!((b.length_m - 15.0 * 0.3048).abs() < 1e-5);
    }
    let wrong = csv_reader("id=Vehicle_ID,frame=Frame_ID,x=x_ft,y=y_ft", Units::M).read(&ft_csv);
    let msg = format!("{:#}", wrong.unwrap_err());
    assert!(
        msg.contains("us101-ft.csv") && msg.contains("--units ft"),
        "{msg}"
    );
    assert!(
        csv_reader("id=Vehicle_ID,frame=Frame_ID,x=x_ft,y=y_ft", Units::Ft)
            .read(&ft_csv)
            .is_ok()
    );
}

/// No vehicle — target or neighbour — appears in two splits, and targets split 7:1:2.
#[test]
fn split_keeps_vehicles_apart_on_us101() {
    let Some(real) = common::real_data("split_keeps_vehicles_apart_on_us101") else {
        return;
    };
    let files: Vec<_> = ["0750am-0805am", "0805am-0820am"]
        .iter()
        .map(|p| {
            real.join(format!(
                "ngsim_us101_chenshimao/us101_{p}_subset_metric.csv"
            ))
        })
        .collect();
    let (m, s) = ingest(
        &files,
        &csv_reader(US101_COLUMNS, Units::M),
        &SceneParams::default(),
        "us101",
        true,
    )
    .unwrap();
    let mut seen: BTreeMap<(u32, i64), BTreeSet<u8>> = BTreeMap::new();
    let mut targets: BTreeMap<u8, BTreeSet<(u32, i64)>> = BTreeMap::new();
    for i in 0..s.len() {
        for r in s.rows(i) {
            seen.entry((s.source(i), s.vehicle_id(r)))
                .or_default()
                .insert(s.split[i]);
        }
        targets
            .entry(s.split[i])
            .or_default()
            .insert((s.source(i), s.vehicle_id(s.rows(i).start)));
    }
    assert!(
        seen.values().all(|v| v.len() == 1),
        "a vehicle appears in two splits"
    );
    assert!(m.counts.train > 0 && m.counts.val > 0 && m.counts.test > 0);
    let total = (m.counts.train + m.counts.val + m.counts.test) as f64;
    assert!(
        m.summary.mean_neighbours > 0.3,
        "multi-vehicle scenes expected"
    );
    // Target vehicles follow the id ranks: split shares of vehicles near 70/10/20 %.
    let nv: usize = targets.values().map(|t| t.len()).sum();
    let share = |k: u8| targets[&k].len() as f64 / nv as f64;
    assert!(
        (share(0) - 0.7).abs() < 0.08 && (share(2) - 0.2).abs() < 0.08,
        "{} {}",
        share(0),
        share(2)
    );
    assert!(total > 10_000.0);
    // The current point of every target is the origin; its 5 s future is plausible
    // freeway motion (< 40 m/s), i.e. metres were kept.
    for i in (0..s.len()).step_by(97) {
        let a = s.rows(i).start;
        assert_eq!(s.position(i, a, 15, 16), (0.0, 0.0));
        let dy = s.position(i, a, 40, 16).1;
        assert!(dy > -5.0 && dy < 200.0, "future displacement {dy} m in 5 s");
    }
}

/// I-80 car-following pairs: when a follower's recorded leader is in the scene it sits
/// in the follower's own lane, ahead of it.
#[test]
fn i80_leaders_are_ahead_in_own_lane() {
    let Some(real) = common::real_data("i80_leaders_are_ahead_in_own_lane") else {
        return;
    };
    let path = real.join("ngsim_i80_durraniu/i80_0400-0415_emd_cf_pairs_metric.csv");
    let reader = csv_reader("id=vehicle_id,frame=frame_id,x=local_x,y=local_y,lane=lane_id,length=v_length,width=v_width", Units::M);
    let rec = reader.read(&path).unwrap();
    let s = extract(&rec, 0, &SceneParams::default()).unwrap();
    // Leader per (vehicle, frame) from the file itself.
    let text = std::fs::read_to_string(&path).unwrap();
    let mut leader: BTreeMap<(i64, i64), (i64, f64)> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let frame = f[4].parse::<f64>().unwrap() as i64;
        leader.insert(
            (f[3].parse().unwrap(), frame),
            (f[13].parse().unwrap(), f[14].parse().unwrap()),
        );
    }
    let (mut checked, mut ahead) = (0, 0);
    for i in 0..s.len() {
        let a = s.rows(i).start;
        let frame = (s.time_s[i] as f64 * 10.0).round() as i64
            + rec.tracks.iter().map(|t| t.first_frame).min().unwrap();
        let Some(&(lid, headway)) = leader.get(&(s.vehicle_id(a), frame)) else {
            continue;
        };
        if headway >= 27.0 {
            continue;
        }
        if let Some(r) = (a + 1..s.rows(i).end).find(|&r| s.vehicle_id(r) == lid) {
            checked += 1;
            let (lane_row, cell) = (s.row_grid[r] / 13, s.row_grid[r] % 13);
            if lane_row == 1 && cell > 6 {
                ahead += 1;
            }
        }
    }
    assert!(checked > 500, "only {checked} leader checks");
    assert!(
        ahead as f64 >= 0.98 * checked as f64,
        "{ahead}/{checked} leaders ahead in own lane"
    );
}

/// Argoverse 2 (urban, map frame, text id "AV" for the ego car) loads through the
/// column-mapped reader; scenes are rotated into each target's heading.
#[test]
fn argoverse_scenario_loads_with_text_ids_and_rotation() {
    let Some(real) = common::real_data("argoverse_scenario_loads_with_text_ids_and_rotation")
    else {
        return;
    };
    let path =
        real.join("argoverse2_av2api_test/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.csv");
    let reader = ReaderOptions {
        format: Format::Csv,
        location: None,
        csv: Some(CsvOptions {
            columns: "id=track_id,frame=timestep,x=position_x,y=position_y,heading=heading"
                .parse()
                .unwrap(),
            units: Units::M,
            rate_hz: 10.0,
            frame: CoordFrame::Map,
        }),
    };
    let rec = reader.read(&path).unwrap();
    assert_eq!(
        rec.tracks
            .iter()
            .map(|t| t.id)
            .collect::<BTreeSet<_>>()
            .len(),
        58
    );
    assert!(rec.tracks.iter().any(|t| t.id == -1), "the AV track");
    let s = extract(&rec, 0, &SceneParams::default()).unwrap();
    let focal: Vec<usize> = (0..s.len())
        .filter(|&i| s.vehicle_id(s.rows(i).start) == 138951)
        .collect();
    assert!(!focal.is_empty());
    for i in focal {
        let (x, y) = s.position(i, s.rows(i).start, 40, 16);
        let (hx, hy) = s.position(i, s.rows(i).start, 0, 16);
        // Moving targets go forward in their own frame; history lies behind.
        if y.abs() > 5.0 {
            assert!(y > 0.0 && hy <= 0.5 && x.abs() < y, "{x} {y} {hx} {hy}");
        }
    }
}
