//! Readers and the task store on simulator output and on hand-made files in the
//! formats' real layouts.

mod common;

use grtp::data;
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::{extract, SceneParams};
use grtp::store;
use std::fmt::Write as _;
use std::path::Path;

fn reader(format: Format) -> ReaderOptions {
    ReaderOptions {
        format,
        location: None,
        csv: None,
    }
}

/// A DOT-portal-style CSV: 25 columns, rows shuffled, two sites and two US-101 periods
/// whose vehicle ids repeat.
fn dot_csv() -> String {
    let mut rows = Vec::new();
    for (loc, c) in [
        ("us-101", 1118846978900u64),
        ("us-101", 1118847842000),
        ("lankershim", 1118847000000),
    ] {
        for v in 1..=4u64 {
            for f in 1..=100u64 {
                rows.push(format!(
                    "{v},{f},100,{},{:.3},{:.3},6451149.7,1873296.9,15.0,6.0,2,40.0,0.0,{},,,,,,,0,0,0.0,0.0,{loc}",
                    c + 100 * f,
                    6.0 + 12.0 * v as f64,
                    30.0 * v as f64 + 3.0 * f as f64,
                    v
                ));
            }
        }
    }
    // Deterministic shuffle.
    let n = rows.len();
    for i in 0..n {
        rows.swap(i, (i * 7919 + 13) % n);
    }
    let mut s = String::from(
        "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,Space_Headway,Time_Headway,Location\n",
    );
    for r in rows {
        writeln!(s, "{r}").unwrap();
    }
    s
}

#[test]
fn ngsim_dot_export_needs_location_and_separates_periods() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("ngsim.csv");
    std::fs::write(&f, dot_csv()).unwrap();
    let err = format!("{:#}", data::ngsim::read(&f, None).unwrap_err());
    assert!(
        err.contains("lankershim, us-101") && err.contains("--location"),
        "{err}"
    );
    let err = format!("{:#}", data::ngsim::read(&f, Some("i-80")).unwrap_err());
    assert!(err.contains("no rows for --location i-80"), "{err}");
    let rec = data::ngsim::read(&f, Some("US-101")).unwrap();
    // 4 vehicles × 2 periods: the ids repeat but the periods keep them apart.
    assert_eq!(rec.tracks.len(), 8);
    assert_eq!(
        rec.tracks
            .iter()
            .map(|t| t.group)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        2
    );
    for t in &rec.tracks {
        assert_eq!(t.len(), 100);
        assert!(
            (t.y[1] - t.y[0] - 3.0 * 0.3048).abs() < 1e-9,
            "sorted and converted to metres"
        );
        assert_eq!(t.lane[0] as i64, t.id);
    }
}

#[test]
fn highd_directions_map_to_one_road_frame() {
    let d = tempfile::tempdir().unwrap();
    let sim = grtp::sim::simulate("autobahn", 1.0, 3, d.path(), false).unwrap();
    let rec = data::highd::read(&sim.files[0]).unwrap();
    assert_eq!(rec.frame_rate_hz, 25.0);
    let mut dirs = std::collections::BTreeMap::new();
    for t in &rec.tracks {
        // Everyone drives toward +longitudinal, whatever its carriageway.
        assert!(
            t.y[t.len() - 1] > t.y[0],
            "vehicle {} drives backwards",
            t.id
        );
        let lanes = dirs
            .entry(t.group)
            .or_insert_with(std::collections::BTreeSet::new);
        lanes.extend(t.lane.iter().copied());
        // Lane 1 is the left-most: lateral position grows with the lane number.
        for i in 0..t.len() {
            let expected = (t.lane[i] as f64 - 0.5) * 3.7;
            let rel = t.x[i] - t.x[0] + (t.lane[0] as f64 - 0.5) * 3.7;
            assert!((rel - expected).abs() < 3.7, "lateral/lane mismatch");
        }
    }
    assert_eq!(dirs.keys().copied().collect::<Vec<_>>(), vec![1, 2]);
    for lanes in dirs.values() {
        assert_eq!(lanes.iter().copied().collect::<Vec<_>>(), vec![1, 2, 3]);
    }
    // 25 Hz strides to 5 Hz and scenes never mix the two directions.
    let s = extract(&rec, 0, &SceneParams::default()).unwrap();
    assert!(s.len() > 100);
    let group_of: std::collections::BTreeMap<i64, i64> =
        rec.tracks.iter().map(|t| (t.id, t.group)).collect();
    for i in 0..s.len() {
        let ids: Vec<i64> = s.rows(i).map(|r| s.vehicle_id(r)).collect();
        assert!(ids.iter().all(|id| group_of[id] == group_of[&ids[0]]));
    }
}

#[test]
fn interaction_scenes_are_rotated_into_target_heading() {
    let d = tempfile::tempdir().unwrap();
    let sim = grtp::sim::simulate("urban-merge", 2.0, 5, d.path(), false).unwrap();
    let rec = data::interaction::read(&sim.files[0]).unwrap();
    let s = extract(&rec, 0, &SceneParams::default()).unwrap();
    assert!(s.len() > 100);
    let w = 41;
    let mut sideways = 0;
    for i in 0..s.len() {
        let (x, y) = s.position(i, s.rows(i).start, w - 1, 16);
        assert!(y > 0.0, "the target's future points forward");
        if x.abs() > 0.3 * y {
            sideways += 1;
        }
    }
    // The map frame is rotated; without rotation most futures would point sideways.
    assert!(
        sideways * 20 < s.len(),
        "{sideways} of {} futures sideways",
        s.len()
    );
    // Neighbours got lanes from the lateral-offset rule.
    assert!(s.row_grid.iter().any(|&g| g / 13 == 0) && s.row_grid.iter().any(|&g| g / 13 == 2));
}

#[test]
fn store_round_trips_and_is_deterministic() {
    let d = tempfile::tempdir().unwrap();
    let sim = grtp::sim::simulate("us-dense", 1.5, 9, &d.path().join("raw"), false).unwrap();
    let params = SceneParams {
        vehicles: Some((3, 6)),
        ..SceneParams::default()
    };
    let (mut m, s) = ingest(&sim.files, &reader(Format::Ngsim), &params, "dense", true).unwrap();
    let dir = d.path().join("task");
    store::write_task(&dir, &mut m, &s, false).unwrap();
    // Refuses to overwrite without --force.
    assert!(store::write_task(&dir, &mut m.clone(), &s, false).is_err());
    let task = store::read_task(&dir).unwrap();
    assert_eq!(task.scenes, s);
    assert_eq!(task.manifest.counts, m.counts);
    for i in 0..task.scenes.len() {
        let n = task.scenes.rows(i).len();
        assert!((3..=6).contains(&n));
    }
    for split in grtp::scenes::Split::ALL {
        let r = task.split_range(split);
        assert!(task.scenes.split[r].iter().all(|&x| x == split as u8));
    }
    assert_eq!(m.sources[0].blake3.len(), 64);
    // Same input → byte-identical tensors.
    let (mut m2, s2) = ingest(&sim.files, &reader(Format::Ngsim), &params, "dense", true).unwrap();
    let dir2 = d.path().join("task2");
    store::write_task(&dir2, &mut m2, &s2, false).unwrap();
    assert_eq!(
        std::fs::read(dir.join(store::TENSORS_FILE)).unwrap(),
        std::fs::read(dir2.join(store::TENSORS_FILE)).unwrap()
    );
    // A damaged tensor file is detected.
    let tf = dir.join(store::TENSORS_FILE);
    let mut bytes = std::fs::read(&tf).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x55;
    std::fs::write(&tf, bytes).unwrap();
    let err = format!("{:#}", store::read_task(&dir).unwrap_err());
    assert!(err.contains("do not match the manifest"), "{err}");
    // inspect --json carries the integer split counts.
    let out = common::grtp(&["inspect", "--json", dir2.to_str().unwrap()]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["train"].as_u64(), Some(m2.counts.train));
    assert_eq!(v["test"].as_u64(), Some(m2.counts.test));
}

#[test]
fn time_range_turns_one_recording_into_two_tasks() {
    let d = tempfile::tempdir().unwrap();
    let sim = grtp::sim::simulate("us-dense", 2.0, 4, d.path(), false).unwrap();
    let rec = data::ngsim::read(&sim.files[0], None).unwrap();
    let first = SceneParams {
        to_s: Some(60.0),
        ..SceneParams::default()
    };
    let second = SceneParams {
        from_s: Some(60.0),
        ..SceneParams::default()
    };
    let (a, b) = (
        extract(&rec, 0, &first).unwrap(),
        extract(&rec, 0, &second).unwrap(),
    );
    assert!(a.len() > 100 && b.len() > 100);
    // Windows are 8 s long and lie wholly on their side of t = 60 s.
    assert!(a.time_s.iter().all(|&t| t + 5.0 <= 60.0 + 1e-3));
    assert!(b.time_s.iter().all(|&t| t - 3.0 >= 60.0 - 1e-3));
    let all = extract(&rec, 0, &SceneParams::default()).unwrap();
    assert!(a.len() + b.len() < all.len());
    // The stored tracks hold nothing from the other side either.
    let origin = rec.tracks.iter().map(|t| t.first_frame).min().unwrap() as f64 / 10.0;
    let span = |s: &grtp::scenes::SceneSet, t: usize| {
        let n = (s.track_offsets[t + 1] - s.track_offsets[t]) as i64;
        let first = s.track_first_step[t] as f64 * 0.2 - origin;
        (first, first + (n - 1) as f64 * 0.2)
    };
    assert!((0..a.tracks()).all(|t| span(&a, t).1 <= 60.0 + 1e-6));
    assert!((0..b.tracks()).all(|t| span(&b, t).0 >= 60.0 - 1e-6));
    // Every kept track is used by some scene.
    let used: std::collections::BTreeSet<u32> = a.row_track.iter().copied().collect();
    assert_eq!(used.len(), a.tracks());
}

/// Recordings at a rate that is not a multiple of 5 Hz are interpolated onto the grid.
#[test]
fn odd_rates_are_interpolated() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("twelve.csv");
    let mut s = String::from("id,t,x,y\n");
    for k in 0..=120 {
        let t = k as f64 / 12.0;
        writeln!(s, "1,{t:.6},1.0,{:.6}", 10.0 * t).unwrap();
    }
    std::fs::write(&f, s).unwrap();
    let opts = data::columns::CsvOptions {
        columns: "id=id,time=t,x=x,y=y".parse().unwrap(),
        units: data::columns::Units::M,
        rate_hz: 12.0,
        frame: data::CoordFrame::Road,
    };
    let rec = data::columns::read(&f, &opts).unwrap();
    let g = grtp::scenes::resample(&rec, 5.0);
    assert_eq!(g[0].x.len(), 51);
    for (i, y) in g[0].y.iter().enumerate() {
        assert!((y - 2.0 * i as f64).abs() < 1e-5, "{y} at step {i}");
    }
}

/// INTERACTION v1.2 files carry a `case_id`: track ids repeat between cases, and each
/// case is its own neighbourhood; pedestrians are left out.
#[test]
fn interaction_cases_are_kept_apart() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("vehicle_tracks_007.csv");
    let mut s = String::from(
        "case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n",
    );
    for case in [1, 2] {
        for track in [1, 2] {
            for frame in 1..=90 {
                let x = frame as f64 + 8.0 * track as f64;
                writeln!(
                    s,
                    "{case},{track},{frame},{},car,{x:.1},{:.1},10,0,0,4.5,1.8",
                    100 * frame,
                    2.0 + 0.1 * case as f64
                )
                .unwrap();
            }
        }
        writeln!(s, "{case},9,1,100,pedestrian/bicycle,0,0,1,0,,,").unwrap();
    }
    std::fs::write(&f, s).unwrap();
    let rec = data::interaction::read(&f).unwrap();
    assert_eq!(rec.tracks.len(), 4);
    let groups: Vec<(i64, i64)> = rec.tracks.iter().map(|t| (t.group, t.id)).collect();
    assert_eq!(groups, vec![(1, 1), (1, 2), (2, 1), (2, 2)]);
    let sc = extract(&rec, 0, &SceneParams::default()).unwrap();
    for i in 0..sc.len() {
        // Each scene has at most its case's other vehicle, never one from the other case.
        let tracks: Vec<u32> = sc.rows(i).map(|r| sc.row_track[r]).collect();
        let cases: std::collections::BTreeSet<i64> = tracks
            .iter()
            .map(|&t| {
                (sc.track_xy[2 * sc.track_offsets[t as usize] as usize + 1] * 10.0).round() as i64
            })
            .collect();
        assert_eq!(cases.len(), 1);
    }
}

/// The DOT portal export of a recording (25 columns, shuffled rows) gives exactly the
/// scenes of the classic text file it came from.
#[test]
fn dot_export_and_classic_text_give_identical_scenes() {
    let d = tempfile::tempdir().unwrap();
    let sim = grtp::sim::simulate("us-dense", 1.0, 2, d.path(), false).unwrap();
    let text = std::fs::read_to_string(&sim.files[0]).unwrap();
    let mut rows: Vec<String> = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            format!("{},,,,,,,{},us-101", f[..14].join(","), f[14..].join(","))
        })
        .collect();
    let n = rows.len();
    for i in 0..n {
        rows.swap(i, (i * 7919 + 17) % n);
    }
    let csv = d.path().join("export.csv");
    let header = "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_Length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,Space_Headway,Time_Headway,Location";
    std::fs::write(&csv, format!("{header}\n{}\n", rows.join("\n"))).unwrap();
    let classic = data::ngsim::read(&sim.files[0], None).unwrap();
    let export = data::ngsim::read(&csv, Some("us-101")).unwrap();
    assert_eq!(classic.rows, export.rows);
    let p = SceneParams::default();
    let (a, b) = (
        extract(&classic, 0, &p).unwrap(),
        extract(&export, 0, &p).unwrap(),
    );
    assert!(a.len() > 1000);
    assert_eq!(a, b);
}

/// SUMO FCD output as `sumo --fcd-output` writes it: four vehicles driving north-east
/// on a two-lane road at `step` s per time step, vehicle "b.1" changing from lane 0 to
/// lane 1 (to its left) at 20 s, and a pedestrian that must be ignored.
fn fcd(step: f64, seconds: f64) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\n<!-- generated by SUMO -->\n\n\
         <fcd-export xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" \
         xsi:noNamespaceSchemaLocation=\"http://sumo.dlr.de/xsd/fcd_file.xsd\">\n",
    );
    let (ux, uy) = (
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    );
    let steps = (seconds / step).round() as usize;
    for k in 0..=steps {
        let t = k as f64 * step;
        writeln!(s, "    <timestep time=\"{t:.2}\">").unwrap();
        for (i, (id, kind)) in [
            ("a", "passenger"),
            ("b.1", "truck"),
            ("c&amp;d", "DEFAULT_VEHTYPE"),
            ("e", "bus"),
        ]
        .iter()
        .enumerate()
        {
            let along = 15.0 * i as f64 + 12.0 * t;
            let lane = match *id {
                "b.1" => usize::from(t >= 20.0),
                _ => i % 2,
            };
            let side = 3.2 * lane as f64;
            // Lane 0 is the rightmost: a left offset of 3.2 m per lane.
            let (x, y) = (
                100.0 + along * ux - side * uy,
                -50.0 + along * uy + side * ux,
            );
            writeln!(
                s,
                "        <vehicle id=\"{id}\" x=\"{x:.2}\" y=\"{y:.2}\" angle=\"45.00\" type=\"{kind}\" \
                 speed=\"12.00\" pos=\"{along:.2}\" lane=\"E0_{lane}\" slope=\"0.00\"/>"
            )
            .unwrap();
        }
        writeln!(
            s,
            "        <person id=\"p0\" x=\"1.00\" y=\"2.00\" angle=\"0.00\" speed=\"1.00\" pos=\"1.00\" edge=\"E0\" slope=\"0.00\"/>"
        )
        .unwrap();
        writeln!(s, "    </timestep>").unwrap();
    }
    s.push_str("</fcd-export>\n");
    s
}

#[test]
fn sumo_fcd_at_any_step_length_gives_lanes_headings_and_rotated_scenes() {
    let d = tempfile::tempdir().unwrap();
    for (step, rate) in [(0.1, 10.0), (0.5, 2.0)] {
        let f = d.path().join(format!("fcd-{step}.xml"));
        std::fs::write(&f, fcd(step, 40.0)).unwrap();
        let rec = data::sumo::read(&f).unwrap();
        assert_eq!(rec.format, "sumo-fcd");
        assert!(
            (rec.frame_rate_hz - rate).abs() < 1e-9,
            "{}",
            rec.frame_rate_hz
        );
        assert_eq!(rec.frame, data::CoordFrame::Map);
        assert_eq!(rec.tracks.len(), 4, "the pedestrian is no vehicle");
        let steps = (40.0 / step) as usize + 1;
        for t in &rec.tracks {
            assert_eq!(t.x.len(), steps);
            // SUMO's 45° (clockwise from north) is north-east: π/4 from +x.
            assert!(t
                .heading
                .iter()
                .all(|h| (h - std::f32::consts::FRAC_PI_4).abs() < 1e-5));
        }
        let b = &rec.tracks[1];
        assert_eq!(b.class, data::VehicleClass::Truck);
        assert_eq!(rec.tracks[0].class, data::VehicleClass::Car);
        assert_eq!(rec.tracks[2].class, data::VehicleClass::Car);
        assert_eq!(
            (b.lane[0], *b.lane.last().unwrap()),
            (0, -1),
            "b changes lanes; lanes grow to the right, so SUMO's lane 1 is -1"
        );
        assert!(
            (rec.tracks[0].x[0] - 100.0).abs() < 0.01 && (rec.tracks[0].y[0] + 50.0).abs() < 0.01
        );
        let opts = reader(Format::SumoFcd);
        let (manifest, scenes) = ingest(
            std::slice::from_ref(&f),
            &opts,
            &SceneParams::default(),
            "sumo",
            true,
        )
        .unwrap();
        assert!(scenes.len() > 50, "{} scenes", scenes.len());
        assert_eq!(manifest.sources[0].format, "sumo-fcd");
        // Rotated into each target's heading: futures run straight ahead.
        for i in 0..scenes.len() {
            let (x, y) = scenes.position(i, scenes.rows(i).start, 40, 16);
            assert!(
                y > 50.0 && x.abs() < 4.0,
                "scene {i}: future end ({x}, {y})"
            );
        }
        assert!(
            scenes.lane_changes.iter().any(|&c| c > 0),
            "b's change is seen"
        );
        assert_neighbours_on_their_sides(&scenes);
    }
}

#[test]
fn damaged_sumo_fcd_is_refused_naming_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let good = fcd(0.1, 12.0);
    let f = d.path().join("fcd.xml");
    let cut = good.len() / 2;
    let cut = good[..cut].rfind("\n").unwrap() + 1;
    let vehicle_line = good.lines().position(|l| l.contains("<vehicle")).unwrap() + 1;
    for (text, want) in [
        (good[..cut].to_string(), "truncated".to_string()),
        (
            good.replacen(" x=\"", " xx=\"", 1),
            format!(":{vehicle_line}: <vehicle> without the x attribute"),
        ),
        (
            good.replacen("lane=\"E0_0\"", "lane=\"E0\"", 1),
            format!(":{vehicle_line}: lane 'E0' is not a SUMO lane id"),
        ),
        (
            good.replacen("angle=\"45.00\"", "angle=\"inf\"", 1),
            format!(":{vehicle_line}: column angle"),
        ),
        (
            good.replace("fcd-export", "trajectories"),
            "starts with <fcd-export>".to_string(),
        ),
        (
            good.replacen("time=\"0.10\"", "time=\"0.00\"", 1),
            "must increase".to_string(),
        ),
        (
            // Time steps of 10 µs.
            good.replacen("time=\"0.10\"", "time=\"0.00001\"", 1)
                .replacen("time=\"0.20\"", "time=\"0.00002\"", 1),
            "step length 0.00001 s is outside".to_string(),
        ),
    ] {
        std::fs::write(&f, &text).unwrap();
        let err = format!("{:#}", data::sumo::read(&f).unwrap_err());
        assert!(err.contains(&want), "want '{want}' in: {err}");
        assert!(err.contains("fcd.xml"), "{err}");
    }
}

/// Every neighbour in the left grid row is to the target's left (negative lateral) at
/// the current step, every one in the right row to its right, and both rows are used.
fn assert_neighbours_on_their_sides(s: &grtp::scenes::SceneSet) {
    let mut sides = [0, 0];
    for i in 0..s.len() {
        for r in s.rows(i).skip(1) {
            let (x, _) = s.position(i, r, 15, 16);
            match s.row_grid[r] / 13 {
                0 => {
                    assert!(x < 0.0, "left row at {x}");
                    sides[0] += 1;
                }
                2 => {
                    assert!(x > 0.0, "right row at {x}");
                    sides[1] += 1;
                }
                _ => {}
            }
        }
    }
    assert!(sides[0] > 0 && sides[1] > 0, "{sides:?}");
}

/// `program --version` runs: a SUMO tool on PATH (the `eclipse-sumo` Python package
/// puts them in its environment's bin folder).
fn sumo_tool(program: &str) -> bool {
    std::process::Command::new(program)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn fcd_written_by_sumo_itself_ingests() {
    if !(sumo_tool("sumo") && sumo_tool("netconvert")) {
        eprintln!(
            "SKIPPED fcd_written_by_sumo_itself_ingests: sumo and netconvert are not on PATH \
             (pip install eclipse-sumo; .ci/run tries to)"
        );
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let p = |f: &str| d.path().join(f).display().to_string();
    // A 1.5 km two-lane road heading east-north-east, cars and trucks for 2 minutes.
    std::fs::write(
        p("n.nod.xml"),
        "<nodes><node id=\"a\" x=\"0\" y=\"0\"/><node id=\"b\" x=\"1500\" y=\"400\"/></nodes>",
    )
    .unwrap();
    std::fs::write(
        p("e.edg.xml"),
        "<edges><edge id=\"road\" from=\"a\" to=\"b\" numLanes=\"2\" speed=\"30\"/></edges>",
    )
    .unwrap();
    std::fs::write(
        p("r.rou.xml"),
        "<routes>\n<vType id=\"car\" vClass=\"passenger\" length=\"4.5\" sigma=\"0.5\"/>\n\
         <vType id=\"truck\" vClass=\"truck\" length=\"12\" maxSpeed=\"25\"/>\n\
         <flow id=\"cars\" type=\"car\" begin=\"0\" end=\"120\" vehsPerHour=\"2400\" from=\"road\" \
         to=\"road\" departLane=\"random\" departSpeed=\"random\"/>\n\
         <flow id=\"trucks\" type=\"truck\" begin=\"0\" end=\"120\" vehsPerHour=\"400\" from=\"road\" \
         to=\"road\" departLane=\"0\" departSpeed=\"random\"/>\n</routes>\n",
    )
    .unwrap();
    let run = |program: &str, args: &[String]| {
        let o = std::process::Command::new(program)
            .args(args)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{program}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    run(
        "netconvert",
        &[
            "--node-files".into(),
            p("n.nod.xml"),
            "--edge-files".into(),
            p("e.edg.xml"),
            "-o".into(),
            p("net.net.xml"),
        ],
    );
    run(
        "sumo",
        &[
            "-n".into(),
            p("net.net.xml"),
            "-r".into(),
            p("r.rou.xml"),
            "--fcd-output".into(),
            p("fcd.xml"),
            "--step-length".into(),
            "0.1".into(),
            "--end".into(),
            "180".into(),
            "--seed".into(),
            "1".into(),
            "--no-step-log".into(),
        ],
    );
    let rec = data::sumo::read(Path::new(&p("fcd.xml"))).unwrap();
    assert!((rec.frame_rate_hz - 10.0).abs() < 1e-9);
    assert!(rec.tracks.len() > 50, "{} tracks", rec.tracks.len());
    assert!(rec
        .tracks
        .iter()
        .any(|t| t.class == data::VehicleClass::Truck));
    // Heading east-north-east: atan2(400, 1500).
    let heading = 400f32.atan2(1500.0);
    let mid = &rec.tracks[rec.tracks.len() / 2];
    assert!((mid.heading[mid.heading.len() / 2] - heading).abs() < 0.02);
    let out = common::grtp(&[
        "-q",
        "ingest",
        "--format",
        "sumo-fcd",
        &p("fcd.xml"),
        "--out",
        &p("task"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let task = store::read_task(Path::new(&p("task"))).unwrap();
    assert!(task.scenes.len() > 1000, "{} scenes", task.scenes.len());
    assert_eq!(task.manifest.sources[0].format, "sumo-fcd");
    // Neighbours on both sides of targets, each on its own side.
    assert_neighbours_on_their_sides(&task.scenes);
}
