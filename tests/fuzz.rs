//! Property-based fuzzing on stable Rust (proptest): every reader and the task-store
//! loader, fed mutations of a seed corpus (real recordings from `shared/data/real`
//! where the format has one, simulated or hand-written files where it has not), returns
//! a recording or an error and never panics. Bounded: a fixed number of cases per
//! target, no failure files written.

mod common;

use grtp::data::{self, columns, CoordFrame};
use grtp::scenes::{extract, SceneParams};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;

/// Cases per target (each one file read, and its scenes cut when it reads).
const CASES: u32 = 256;

/// One edit of a byte string; positions are taken modulo its length.
#[derive(Debug, Clone)]
enum Edit {
    Set(usize, u8),
    Truncate(usize),
    Delete(usize, usize),
    Duplicate(usize, usize, usize),
    Insert(usize, Vec<u8>),
}

fn edit() -> impl Strategy<Value = Edit> {
    // Bytes that matter to the parsers more often than random ones.
    let byte = prop_oneof![
        prop::sample::select(b"0123456789.,-+eE \n\r\t<>/=\"'".to_vec()),
        any::<u8>(),
    ];
    let piece = prop_oneof![
        Just(b"nan".to_vec()),
        Just(b"inf".to_vec()),
        Just(b"1e308".to_vec()),
        Just(b"-9223372036854775808".to_vec()),
        Just(b"\xEF\xBB\xBF".to_vec()),
        Just(b"\0".to_vec()),
        Just(b"</commonRoad>".to_vec()),
        prop::collection::vec(any::<u8>(), 1..16),
    ];
    prop_oneof![
        (any::<usize>(), byte).prop_map(|(i, b)| Edit::Set(i, b)),
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), 1usize..400).prop_map(|(i, n)| Edit::Delete(i, n)),
        (any::<usize>(), 1usize..200, any::<usize>())
            .prop_map(|(i, n, k)| Edit::Duplicate(i, n, k)),
        (any::<usize>(), piece).prop_map(|(i, p)| Edit::Insert(i, p)),
    ]
}

fn apply(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for e in edits {
        let n = b.len().max(1);
        match e {
            Edit::Set(i, v) if !b.is_empty() => b[i % n] = *v,
            Edit::Truncate(i) => b.truncate(i % n),
            Edit::Delete(i, len) => {
                let i = i % n;
                b.drain(i.min(b.len())..(i + len).min(b.len()));
            }
            Edit::Duplicate(i, len, k) => {
                let i = (i % n).min(b.len());
                let chunk = b[i..(i + len).min(b.len())].to_vec();
                let k = k % (b.len() + 1);
                b.splice(k..k, chunk);
            }
            Edit::Insert(i, p) => {
                let k = i % (b.len() + 1);
                b.splice(k..k, p.iter().copied());
            }
            _ => {}
        }
    }
    b
}

/// Feeds `CASES` mutations of `seed`, written to `dir/name`, to `read`.
fn fuzz(name: &str, seed: &[u8], dir: &Path, read: impl Fn(&Path) -> anyhow::Result<()>) {
    assert!(!seed.is_empty(), "{name}: empty seed");
    let path = dir.join(name);
    // The seed itself must be readable: otherwise the mutations test nothing deep.
    std::fs::write(&path, seed).unwrap();
    read(&path).unwrap_or_else(|e| panic!("{name}: the seed does not read: {e:#}"));
    let config = Config {
        cases: CASES,
        failure_persistence: None,
        rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
        ..Config::default()
    };
    let mut runner = TestRunner::new_with_rng(
        config,
        proptest::test_runner::TestRng::deterministic_rng(
            proptest::test_runner::RngAlgorithm::ChaCha,
        ),
    );
    let (read_ok, refused) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    runner
        .run(&prop::collection::vec(edit(), 1..5), |edits| {
            std::fs::write(&path, apply(seed, &edits)).unwrap();
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&path)));
            prop_assert!(result.is_ok(), "{} panicked on {:?}", name, edits);
            match result {
                Ok(Ok(())) => read_ok.set(read_ok.get() + 1),
                _ => refused.set(refused.get() + 1),
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    eprintln!(
        "{name}: {CASES} mutations, {} read, {} refused with an error, no panic",
        read_ok.get(),
        refused.get()
    );
}

/// Reads a recording and, when it reads, cuts its scenes.
fn and_extract(rec: anyhow::Result<data::Recording>) -> anyhow::Result<()> {
    let rec = rec?;
    extract(&rec, 0, &SceneParams::default())?;
    Ok(())
}

/// The first `lines` lines of `path`.
fn head(path: &Path, lines: usize) -> Vec<u8> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut s = text.lines().take(lines).collect::<Vec<_>>().join("\n");
    s.push('\n');
    s.into_bytes()
}

#[test]
fn readers_survive_mutations_of_real_recordings() {
    let Some(real) = common::real_data("readers_survive_mutations_of_real_recordings") else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let us101 = columns::CsvOptions {
        columns: "id=Vehicle_ID,frame=Frame_ID,x=local_x(m),y=local_y(m)"
            .parse()
            .unwrap(),
        units: columns::Units::M,
        rate_hz: 10.0,
        frame: CoordFrame::Road,
    };
    let seed = head(
        &real.join("ngsim_us101_chenshimao/us101_0750am-0805am_subset_metric.csv"),
        800,
    );
    fuzz("us101.csv", &seed, p, |f| {
        and_extract(columns::read(f, &us101))
    });
    let av2 = columns::CsvOptions {
        columns: "id=track_id,frame=timestep,x=position_x,y=position_y,heading=heading"
            .parse()
            .unwrap(),
        units: columns::Units::M,
        rate_hz: 10.0,
        frame: CoordFrame::Map,
    };
    let seed = head(
        &real.join("argoverse2_av2api_test/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.csv"),
        800,
    );
    fuzz("av2.csv", &seed, p, |f| and_extract(columns::read(f, &av2)));
    let seed = head(
        &real.join("interaction_test_synthetic/vehicle_tracks_000.csv"),
        800,
    );
    fuzz("vehicle_tracks_000.csv", &seed, p, |f| {
        and_extract(data::interaction::read(f))
    });
    let seed = std::fs::read(real.join("commonroad_ngsim_us101/USA_US101-4_1_T-1.xml")).unwrap();
    fuzz("USA_US101-4_1_T-1.xml", &seed, p, |f| {
        and_extract(data::commonroad::read(f))
    });
}

#[test]
fn readers_survive_mutations_of_simulated_and_hand_written_files() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let raw = p.join("raw");
    for preset in ["us-dense", "autobahn"] {
        grtp::sim::simulate(preset, 0.3, 1, &raw.join(preset), false).unwrap();
    }
    let seed = head(&raw.join("us-dense/trajectories-us-dense.txt"), 1500);
    fuzz("t.txt", &seed, p, |f| {
        and_extract(data::ngsim::read(f, None))
    });
    let hd = p.join("hd");
    std::fs::create_dir(&hd).unwrap();
    for f in ["01_tracksMeta.csv", "01_recordingMeta.csv"] {
        std::fs::copy(raw.join("autobahn").join(f), hd.join(f)).unwrap();
    }
    let seed = head(&raw.join("autobahn/01_tracks.csv"), 1500);
    fuzz("01_tracks.csv", &seed, &hd, |f| {
        and_extract(data::highd::read(f))
    });
    let mut fcd = String::from("<?xml version=\"1.0\"?>\n<fcd-export>\n");
    for step in 0..80 {
        fcd.push_str(&format!("  <timestep time=\"{:.1}\">\n", step as f64 * 0.1));
        for v in 0..3 {
            fcd.push_str(&format!(
                "    <vehicle id=\"v{v}\" x=\"{:.2}\" y=\"{:.2}\" angle=\"90.00\" type=\"car\" speed=\"20.0\" pos=\"1.0\" lane=\"e0_{v}\" slope=\"0.00\"/>\n",
                step as f64 * 2.0 + v as f64 * 12.0,
                -3.2 * v as f64
            ));
        }
        fcd.push_str("  </timestep>\n");
    }
    fcd.push_str("</fcd-export>\n");
    fuzz("fcd.xml", fcd.as_bytes(), p, |f| {
        and_extract(data::sumo::read(f))
    });
}

#[test]
fn the_store_loader_survives_mutations_of_its_files() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let sim = grtp::sim::simulate("us-dense", 0.5, 2, &p.join("raw"), false).unwrap();
    let reader = grtp::ingest::ReaderOptions {
        format: grtp::ingest::Format::Ngsim,
        location: None,
        csv: None,
    };
    let params = SceneParams {
        scene_stride: 10,
        ..SceneParams::default()
    };
    let (mut m, s) = grtp::ingest::ingest(&sim.files, &reader, &params, "dense", true).unwrap();
    let good = p.join("good");
    grtp::store::write_task(&good, &mut m, &s, false).unwrap();
    let tensors = std::fs::read(good.join(grtp::store::TENSORS_FILE)).unwrap();
    let manifest = std::fs::read(good.join(grtp::store::MANIFEST_FILE)).unwrap();
    let task = p.join("task");
    std::fs::create_dir(&task).unwrap();
    // The manifest, damaged, beside intact tensors.
    std::fs::write(task.join(grtp::store::TENSORS_FILE), &tensors).unwrap();
    fuzz(grtp::store::MANIFEST_FILE, &manifest, &task, |_| {
        grtp::store::read_task(&task).map(|_| ())
    });
    // The tensors, damaged, with the manifest's hash made to match them, so that the
    // loader's own checks (header, shapes, indices, counts) are what stops them.
    let hashed = p.join("hashed");
    std::fs::create_dir(&hashed).unwrap();
    let m: serde_json::Value = serde_json::from_slice(&manifest).unwrap();
    fuzz("tensors", &tensors, p, |f| {
        let bytes = std::fs::read(f)?;
        let mut m = m.clone();
        m["tensors_blake3"] = grtp::store::blake3_hex(&bytes).into();
        std::fs::write(hashed.join(grtp::store::TENSORS_FILE), &bytes)?;
        std::fs::write(
            hashed.join(grtp::store::MANIFEST_FILE),
            serde_json::to_vec(&m)?,
        )?;
        grtp::store::read_task(&hashed).map(|_| ())
    });
}
