//! Bad input gets a clear error naming the file, the line and the problem, a non-zero
//! exit, never a panic, and no partial task left behind.

mod common;

use common::{ngsim_rows, NGSIM_ROW};
use std::path::Path;

/// Runs `grtp ingest` on one file with `content` and checks the failure.
fn expect_failure(dir: &Path, file: &str, content: &str, extra: &[&str], expect: &[&str]) {
    let path = dir.join(file);
    std::fs::write(&path, content).unwrap();
    let out = dir.join(format!("task-{file}"));
    let mut args = vec!["ingest", "-q", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.push(path.to_str().unwrap());
    let r = common::grtp(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(
        r.status.code(),
        Some(2),
        "{file}: exit status, stderr: {err}"
    );
    assert!(!err.contains("panicked"), "{file}: panic: {err}");
    for e in expect {
        assert!(err.contains(e), "{file}: expected '{e}' in: {err}");
    }
    assert!(!out.exists(), "{file}: a partial task was left behind");
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "{file}: temporary files left: {leftovers:?}"
    );
}

#[test]
fn ngsim_text_errors_name_file_line_and_problem() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let ng = ["--format", "ngsim"];
    let good = ngsim_rows(3, 60);
    expect_failure(
        p,
        "non_numeric.txt",
        &good.replacen("15.0", "abc", 1),
        &ng,
        &["non_numeric.txt:1:", "'abc' is not a number", "v_Length"],
    );
    expect_failure(
        p,
        "nan.txt",
        &good.replacen(" 6.0 ", " NaN ", 1),
        &ng,
        &["nan.txt:1:", "not finite"],
    );
    expect_failure(
        p,
        "inf.txt",
        &format!("{good}{}\n", NGSIM_ROW.replace("40.0", "inf")),
        &ng,
        &["inf.txt:181:", "not finite"],
    );
    let truncated = &good[..good.len() - 20];
    expect_failure(
        p,
        "truncated.txt",
        truncated,
        &ng,
        &["truncated.txt:180:", "expected 18", "truncated"],
    );
    let mut lines: Vec<&str> = good.lines().collect();
    lines.swap(10, 11);
    expect_failure(
        p,
        "order.txt",
        &lines.join("\n"),
        &ng,
        &["order.txt:12:", "out of order", "vehicle 1"],
    );
    let mut lines: Vec<&str> = good.lines().collect();
    lines[11] = lines[10];
    expect_failure(
        p,
        "dup.txt",
        &lines.join("\n"),
        &ng,
        &["dup.txt:12:", "duplicate row for vehicle 1 at frame 11"],
    );
    let mut lines: Vec<&str> = good.lines().collect();
    let moved = lines.remove(5);
    lines.push(moved);
    expect_failure(
        p,
        "regroup.txt",
        &lines.join("\n"),
        &ng,
        &["regroup.txt:", "not contiguous"],
    );
    expect_failure(p, "empty.txt", "\n\n", &ng, &["empty.txt", "empty"]);
    // Valid rows, but every track is too short for a 3 s + 5 s window.
    expect_failure(
        p,
        "short.txt",
        &ngsim_rows(3, 60),
        &ng,
        &["no scene left after filters"],
    );
    // Long enough tracks, but the vehicle-count filter removes every scene.
    expect_failure(
        p,
        "filtered.txt",
        &ngsim_rows(2, 120),
        &["--format", "ngsim", "--vehicles", "6..9"],
        &["no scene left", "6..9 vehicles"],
    );
}

#[test]
fn csv_errors_name_file_line_and_problem() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let cols = [
        "--format",
        "csv",
        "--columns",
        "id=Vehicle_ID,frame=Frame_ID,x=Local_X,y=Local_Y",
        "--units",
        "m",
    ];
    let mut good = String::from("Vehicle_ID,Frame_ID,Local_X,Local_Y\n");
    for f in 0..100 {
        good.push_str(&format!("7,{f},1.5,{:.2}\n", f as f64 * 1.2));
    }
    expect_failure(
        p,
        "missing.csv",
        &good.replace("Local_Y", "Local_Z"),
        &cols,
        &[
            "missing.csv:1:",
            "missing column 'Local_Y'",
            "found: Vehicle_ID, Frame_ID, Local_X, Local_Z",
        ],
    );
    expect_failure(
        p,
        "cell.csv",
        &good.replacen("7,5,1.5", "7,5,x1.5", 1),
        &cols,
        &["cell.csv:7:", "'x1.5' is not a number"],
    );
    expect_failure(
        p,
        "trunc.csv",
        &good[..good.rfind(',').unwrap()],
        &cols,
        &["trunc.csv:101:", "fields where the header has 4"],
    );
    expect_failure(
        p,
        "dupe.csv",
        &format!("{good}7,3,1.5,3.6\n"),
        &cols,
        &[
            "dupe.csv:102:",
            "duplicate row for vehicle 7 at frame 3 (also on line 5)",
        ],
    );
    // Feet values declared as metres: 12 ft/frame = 36.6 "m/s" laterally spread over 60 "m".
    let mut feet = String::from("Vehicle_ID,Frame_ID,Local_X,Local_Y\n");
    for v in 0..20 {
        for f in 0..100 {
            feet.push_str(&format!(
                "{v},{f},{:.1},{:.2}\n",
                3.0 * v as f64 + 2.0,
                f as f64 * 9.0 + v as f64 * 40.0
            ));
        }
    }
    expect_failure(
        p,
        "feet.csv",
        &feet,
        &cols,
        &["feet.csv", "--units ft", "km/h"],
    );
    let out = common::grtp(&[
        "ingest",
        "--format",
        "csv",
        "--out",
        p.join("t").to_str().unwrap(),
        p.join("missing.csv").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--columns"));
}

#[test]
fn unknown_format_and_missing_files_are_errors() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("x.txt");
    std::fs::write(&f, NGSIM_ROW).unwrap();
    let r = common::grtp(&[
        "ingest",
        "--format",
        "parquet",
        "--out",
        "t",
        f.to_str().unwrap(),
    ]);
    assert_ne!(r.status.code(), Some(0));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("parquet") && err.contains("ngsim"), "{err}");
    let r = common::grtp(&[
        "ingest",
        "--format",
        "ngsim",
        "--out",
        "t",
        "/nonexistent/file.txt",
    ]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("/nonexistent/file.txt: no such file"));
    let r = common::grtp(&[
        "ingest",
        "--format",
        "highd",
        "--out",
        "t",
        f.to_str().unwrap(),
    ]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("XX_tracks.csv"));
    let r = common::grtp(&["inspect", d.path().to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("manifest.json"));
    let r = common::grtp(&[
        "simulate",
        "--preset",
        "mars",
        "--out",
        d.path().join("s").to_str().unwrap(),
    ]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("us-dense"));
}

#[test]
fn interaction_and_commonroad_errors() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let head = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n";
    let mut good = String::from(head);
    for f in 1..=90 {
        good.push_str(&format!(
            "1,{f},{},car,{:.1},2.5,10,0,0,4,1.8\n",
            100 * f,
            f as f64
        ));
    }
    let it = ["--format", "interaction"];
    expect_failure(
        p,
        "psi.csv",
        &good.replace("psi_rad", "yaw"),
        &it,
        &["psi.csv:1:", "missing column 'psi_rad'"],
    );
    expect_failure(
        p,
        "nan.csv",
        &good.replacen("car,5.0", "car,nan", 1),
        &it,
        &["nan.csv:6:", "not finite"],
    );
    let cr = ["--format", "commonroad"];
    expect_failure(p, "bad.xml", "<commonRoad timeStepSize=\"0.1\"><dynamicObstacle id=\"3\"><initialState><position><point><x>1</x></point>", &cr, &["bad.xml"]);
    expect_failure(
        p,
        "notcr.xml",
        "<scenario></scenario>",
        &cr,
        &["notcr.xml", "not a CommonRoad scenario"],
    );
    expect_failure(
        p,
        "noy.xml",
        "<commonRoad timeStepSize=\"0.1\"><dynamicObstacle id=\"3\"><type>car</type><initialState><position><point><x>1</x></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time></initialState></dynamicObstacle></commonRoad>",
        &cr,
        &["noy.xml:1:", "obstacle 3 has no position point y"],
    );
}
