//! Hostile input, kept as regressions: numbers beyond what the readers assume, tampered
//! task stores, special files, unsafe task names, abused flags, a closed pipe, and two
//! writers on one output. Each is refused with exit status 2 and a message naming the
//! file (and line or key), never a panic, an abort or unbounded memory.

mod common;

use common::{ngsim_rows, NGSIM_ROW};
use std::path::Path;
use std::process::{Command, Stdio};

/// Runs grtp with `args`; it must exit 2 with every `expect` in its message and no panic.
fn refused(args: &[&str], expect: &[&str]) {
    let r = common::grtp(args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{args:?}: stderr {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for e in expect {
        assert!(err.contains(e), "{args:?}: expected '{e}' in: {err}");
    }
}

fn ingest_refused(dir: &Path, file: &str, content: &[u8], extra: &[&str], expect: &[&str]) {
    let path = dir.join(file);
    std::fs::write(&path, content).unwrap();
    let out = dir.join(format!("task-{file}"));
    let mut args = vec!["ingest", "-q", "--out", out.to_str().unwrap()];
    if !extra.contains(&"--format") {
        args.extend_from_slice(&["--format", "ngsim"]);
    }
    args.extend_from_slice(extra);
    args.push(path.to_str().unwrap());
    let mut expect = expect.to_vec();
    expect.push(file);
    refused(&args, &expect);
    assert!(!out.exists(), "{file}: a task was written");
}

#[test]
fn numbers_beyond_the_readers_range_are_refused_with_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let good = ngsim_rows(3, 60);
    let ngsim = |cells: &[(usize, &str)]| {
        let mut row: Vec<&str> = NGSIM_ROW.split(' ').collect();
        for &(i, v) in cells {
            row[i] = v;
        }
        format!("{good}{}\n", row.join(" ")).into_bytes()
    };
    let line = format!("{}:", 3 * 60 + 1);
    ingest_refused(
        p,
        "frame-max.txt",
        &ngsim(&[(1, "9223372036854775807")]),
        &[],
        &[&line, "frame"],
    );
    ingest_refused(
        p,
        "frame-1e300.txt",
        &ngsim(&[(1, "1e300")]),
        &[],
        &[&line, "frame"],
    );
    ingest_refused(p, "lane.txt", &ngsim(&[(13, "1e9")]), &[], &[&line, "lane"]);
    ingest_refused(
        p,
        "length.txt",
        &ngsim(&[(0, "9"), (8, "2e9")]),
        &[],
        &[&line, "long"],
    );
    // One row jumps 4e6 ft ahead (the coordinate bound stops 4e9).
    let jump = good.replacen(" 130.000 ", " 4000000.000 ", 1);
    assert_ne!(jump, good);
    ingest_refused(
        p,
        "jump.txt",
        jump.as_bytes(),
        &[],
        &["m/s", "a broken row"],
    );
    // A frame rate near zero would resample without bound.
    let cr = |step: &str, time: &str| {
        format!(
            "<commonRoad timeStepSize=\"{step}\"><dynamicObstacle id=\"3\"><type>car</type>\
             <initialState><position><point><x>1</x><y>2</y></point></position><orientation><exact>0</exact></orientation><time><exact>0</exact></time></initialState>\
             <trajectory><state><position><point><x>2</x><y>2</y></point></position><orientation><exact>0</exact></orientation><time><exact>{time}</exact></time></state></trajectory>\
             </dynamicObstacle></commonRoad>"
        )
        .into_bytes()
    };
    let xml = ["--format", "commonroad"];
    ingest_refused(
        p,
        "step.xml",
        &cr("1e5", "1"),
        &xml,
        &["timeStepSize", "Hz"],
    );
    ingest_refused(
        p,
        "time.xml",
        &cr("0.1", "1e308"),
        &xml,
        &["frame", "beyond"],
    );
    // Truncated between two elements: well-formed so far, but not finished.
    let whole = String::from_utf8(cr("0.1", "1")).unwrap();
    let cut = &whole[..whole.find("<trajectory>").unwrap()];
    ingest_refused(p, "cut.xml", cut.as_bytes(), &xml, &["truncated"]);
    // highD's frame rate.
    let hd = p.join("hd");
    std::fs::create_dir(&hd).unwrap();
    std::fs::write(
        hd.join("01_recordingMeta.csv"),
        "id,frameRate,locationId\n1,1e-9,2\n",
    )
    .unwrap();
    std::fs::write(
        hd.join("01_tracksMeta.csv"),
        "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection\n1,4.5,1.8,1,50,50,Car,2\n",
    )
    .unwrap();
    let mut tracks = String::from("frame,id,x,y,width,height,laneId\n");
    for f in 1..=50 {
        tracks.push_str(&format!("{f},1,{:.2},10.0,4.5,1.8,2\n", f as f64));
    }
    std::fs::write(hd.join("01_tracks.csv"), tracks).unwrap();
    let out = p.join("task-hd");
    refused(
        &[
            "ingest",
            "-q",
            "--format",
            "highd",
            "--out",
            out.to_str().unwrap(),
            hd.join("01_tracks.csv").to_str().unwrap(),
        ],
        &["01_recordingMeta.csv:2:", "frameRate", "0.000000001 Hz"],
    );
    // A mapped CSV's --rate.
    let csv = "id,t,x,y\n1,0,0,0\n1,1000000,1,0\n";
    ingest_refused(
        p,
        "rate.csv",
        csv.as_bytes(),
        &[
            "--format",
            "csv",
            "--columns",
            "id=id,time=t,x=x,y=y",
            "--rate",
            "1e-6",
            "--units",
            "m",
        ],
        &["--rate", "0.000001 Hz"],
    );
}

/// A real task store written by `grtp ingest` in `dir/name`.
fn small_store(dir: &Path, name: &str) -> std::path::PathBuf {
    let file = dir.join(format!("{name}.txt"));
    std::fs::write(&file, ngsim_rows(12, 120)).unwrap();
    let out = dir.join(name);
    common::ok(common::grtp(&[
        "ingest",
        "-q",
        "--format",
        "ngsim",
        "--out",
        out.to_str().unwrap(),
        file.to_str().unwrap(),
    ]));
    out
}

#[test]
fn tampered_stores_and_special_files_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let good = small_store(p, "good");
    let inspect =
        |task: &Path, expect: &[&str]| refused(&["inspect", task.to_str().unwrap()], expect);
    let tampered = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let dir = p.join(name);
        std::fs::create_dir(&dir).unwrap();
        for f in ["manifest.json", "scenes.safetensors"] {
            std::fs::copy(good.join(f), dir.join(f)).unwrap();
        }
        let mut m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
        edit(&mut m);
        std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
        dir
    };
    // Counts shifted from val to train would leak validation scenes into training.
    let shifted = tampered("shifted", &|m| {
        let c = &mut m["counts"];
        c["train"] = (c["train"].as_u64().unwrap() + 1).into();
        c["val"] = (c["val"].as_u64().unwrap() - 1).into();
    });
    let train = |task: &Path| {
        let out = p.join("model");
        vec![
            "train".to_string(),
            "-q".into(),
            "--task".into(),
            task.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--epochs".into(),
            "1".into(),
        ]
    };
    let args = train(&shifted);
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &["shifted/manifest.json", "counts"],
    );
    let huge = tampered("huge", &|m| m["counts"]["train"] = u64::MAX.into());
    inspect(&huge, &["huge/manifest.json", "key counts"]);
    for (name, key, value, expect) in [
        ("history0", "history", 0, "history needs"),
        ("future0", "future", 0, "future"),
        ("rate0", "rate_hz", 0, "scene rate"),
    ] {
        let dir = tampered(name, &|m| m["scene_params"][key] = value.into());
        let args = train(&dir);
        refused(
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
            &[&format!("{name}/manifest.json"), "scene_params", expect],
        );
    }
    let named = tampered("named", &|m| m["name"] = "../escape".into());
    inspect(&named, &["named/manifest.json", "key name", "not allowed"]);
    // A FIFO or a device in place of the tensor file: refused before reading.
    let fifo = p.join("fifo");
    std::fs::create_dir(&fifo).unwrap();
    std::fs::copy(good.join("manifest.json"), fifo.join("manifest.json")).unwrap();
    let made = Command::new("mkfifo")
        .arg(fifo.join("scenes.safetensors"))
        .status();
    if made.is_ok_and(|s| s.success()) {
        let args = train(&fifo);
        refused(
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
            &["scenes.safetensors", "not a regular file"],
        );
    }
    let zero = p.join("zero");
    std::fs::create_dir(&zero).unwrap();
    std::fs::copy(good.join("manifest.json"), zero.join("manifest.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", zero.join("scenes.safetensors")).unwrap();
    let args = train(&zero);
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &["scenes.safetensors", "not a regular file"],
    );
}

#[test]
fn unsafe_task_names_and_abused_flags_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let good = small_store(p, "good");
    let g = good.to_str().unwrap();
    for name in [".", "..", "a\nb", "a/b", ""] {
        let config = p.join("chain.toml");
        std::fs::write(
            &config,
            format!(
                "[[task]]\nname = {}\nstore = \"{g}\"\n",
                serde_json::to_string(name).unwrap()
            ),
        )
        .unwrap();
        let out = p.join("run");
        refused(
            &[
                "lifelong",
                "-q",
                "--config",
                config.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &["chain.toml", "[[task]] 1 key name", "not allowed"],
        );
        assert!(!out.join("..").join("tasks").exists());
    }
    let file = p.join("t.txt");
    std::fs::write(&file, ngsim_rows(4, 120)).unwrap();
    let out = p.join("dots");
    refused(
        &[
            "ingest",
            "-q",
            "--format",
            "ngsim",
            "--name",
            "..",
            "--out",
            out.to_str().unwrap(),
            file.to_str().unwrap(),
        ],
        &["--name", "not allowed"],
    );
    // Without --name the task is named after its --out folder.
    let spaced = p.join("two words");
    refused(
        &[
            "ingest",
            "-q",
            "--format",
            "ngsim",
            "--out",
            spaced.to_str().unwrap(),
            file.to_str().unwrap(),
        ],
        &["--out folder", "two words", "--name", "not allowed"],
    );
    assert!(!spaced.exists());
    let model = p.join("model");
    let m = model.to_str().unwrap();
    common::ok(common::grtp(&[
        "train",
        "-q",
        "--task",
        g,
        "--out",
        m,
        "--epochs",
        "1",
        "--max-train-scenes",
        "100",
    ]));
    refused(
        &[
            "train",
            "-q",
            "--task",
            g,
            "--out",
            p.join("m2").to_str().unwrap(),
            "--threads",
            "100000",
        ],
        &["--threads 100000"],
    );
    for n in ["0", "-1", "100000000000"] {
        refused(
            &[
                "gan",
                "sample",
                "--gen",
                m,
                "--n",
                n,
                "--out",
                p.join("s").to_str().unwrap(),
            ],
            &["--n"],
        );
    }
    for n in ["0", "13", "1000000000"] {
        refused(
            &[
                "plot",
                "--model",
                m,
                "--task",
                g,
                "--scenes",
                n,
                "--out",
                p.join("p.png").to_str().unwrap(),
            ],
            &["--scenes"],
        );
    }
    // An --out that holds something else is not replaced by a model.
    let foreign = p.join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    refused(
        &[
            "train",
            "-q",
            "--task",
            g,
            "--out",
            foreign.to_str().unwrap(),
            "--epochs",
            "1",
        ],
        &["not a model directory"],
    );
    assert_eq!(std::fs::read(foreign.join("notes.txt")).unwrap(), b"mine");
}

#[test]
fn a_closed_pipe_ends_quietly() {
    let d = tempfile::tempdir().unwrap();
    let good = small_store(d.path(), "good");
    let mut child = Command::new(env!("CARGO_BIN_EXE_grtp"))
        .args(["inspect", good.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader goes away before grtp writes
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
}

#[test]
fn two_writers_on_one_out_never_replace_each_other() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let (a, b) = (p.join("a.txt"), p.join("b.txt"));
    std::fs::write(&a, ngsim_rows(4, 200)).unwrap();
    std::fs::write(&b, ngsim_rows(5, 200)).unwrap();
    for round in 0..4 {
        let out = p.join(format!("task-{round}"));
        let spawn = |file: &Path, force: bool| {
            let mut c = Command::new(env!("CARGO_BIN_EXE_grtp"));
            c.args(["ingest", "-q", "--format", "ngsim", "--name", "shared"]);
            if force {
                c.arg("--force");
            }
            c.args(["--out", out.to_str().unwrap(), file.to_str().unwrap()])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (first, second) = (spawn(&a, false), spawn(&b, false));
        let results = [
            first.wait_with_output().unwrap(),
            second.wait_with_output().unwrap(),
        ];
        let won: Vec<usize> = (0..2).filter(|&i| results[i].status.success()).collect();
        assert_eq!(won.len(), 1, "round {round}: exactly one writer succeeds");
        let loser = &results[1 - won[0]];
        let err = String::from_utf8_lossy(&loser.stderr);
        assert_eq!(loser.status.code(), Some(2), "{err}");
        assert!(
            err.contains("already exists") || err.contains("meanwhile"),
            "{err}"
        );
        // The winner's task is there, whole, and it is the winner's.
        let task = grtp::store::read_task(&out).unwrap();
        let winner = if won[0] == 0 { &a } else { &b };
        assert_eq!(&task.manifest.sources[0].path, winner);
        // With --force both replace, one after the other, and the task stays whole.
        let forced = [spawn(&a, true), spawn(&b, true)];
        for c in forced {
            assert!(c.wait_with_output().unwrap().status.success());
        }
        grtp::store::read_task(&out).unwrap();
    }
    let left: Vec<_> = std::fs::read_dir(p)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".grtp-tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
