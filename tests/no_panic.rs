//! Damaged input never panics: every reader, fed many deterministic mutations of valid
//! files (bytes flipped, lines cut, truncations), returns either a recording or an error.

use grtp::data::{self, columns, CoordFrame};
use grtp::scenes::{extract, SceneParams};
use rand::{Rng, SeedableRng};
use std::path::Path;

fn mutate(rng: &mut rand_chacha::ChaCha8Rng, good: &[u8]) -> Vec<u8> {
    let mut b = good.to_vec();
    match rng.random_range(0..4) {
        0 => b.truncate(rng.random_range(0..b.len())),
        1 => {
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..b.len());
                b[i] = b"0123456789.,- \nxeE+NaN"[rng.random_range(0..22)];
            }
        }
        2 => {
            let i = rng.random_range(0..b.len());
            let j = (i + rng.random_range(1..200)).min(b.len());
            b.drain(i..j);
        }
        _ => {
            let i = rng.random_range(0..b.len());
            let chunk = b[i..(i + 80).min(b.len())].to_vec();
            let k = rng.random_range(0..b.len());
            b.splice(k..k, chunk);
        }
    }
    b
}

fn survive(
    name: &str,
    good: &[u8],
    dir: &Path,
    read: impl Fn(&Path) -> anyhow::Result<data::Recording>,
) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let path = dir.join(name);
    for trial in 0..150 {
        std::fs::write(&path, mutate(&mut rng, good)).unwrap();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            if let Ok(rec) = read(&path) {
                let _ = extract(&rec, 0, &SceneParams::default());
            }
        }));
        assert!(result.is_ok(), "{name}: panic on mutation {trial}");
    }
}

#[test]
fn readers_never_panic_on_damaged_files() {
    let d = tempfile::tempdir().unwrap();
    let raw = d.path().join("raw");
    for preset in ["us-dense", "autobahn", "urban-merge"] {
        grtp::sim::simulate(preset, 0.4, 1, &raw.join(preset), false).unwrap();
    }
    let head = |p: &Path, n: usize| -> Vec<u8> {
        let text = std::fs::read_to_string(p).unwrap();
        text.lines()
            .take(n)
            .collect::<Vec<_>>()
            .join("\n")
            .into_bytes()
    };
    let ngsim = head(&raw.join("us-dense/trajectories-us-dense.txt"), 3000);
    survive("t.txt", &ngsim, d.path(), |p| data::ngsim::read(p, None));
    let inter = head(&raw.join("urban-merge/vehicle_tracks_000.csv"), 3000);
    survive(
        "vehicle_tracks_000.csv",
        &inter,
        d.path(),
        data::interaction::read,
    );
    let opts = columns::CsvOptions {
        columns: "id=track_id,frame=frame_id,x=x,y=y,heading=psi_rad"
            .parse()
            .unwrap(),
        units: columns::Units::M,
        rate_hz: 10.0,
        frame: CoordFrame::Map,
    };
    survive("mapped.csv", &inter, d.path(), |p| columns::read(p, &opts));
    // highD: damage the tracks file, keep the meta files beside it.
    let hd = d.path().join("hd");
    std::fs::create_dir(&hd).unwrap();
    for f in ["01_tracksMeta.csv", "01_recordingMeta.csv"] {
        std::fs::copy(raw.join("autobahn").join(f), hd.join(f)).unwrap();
    }
    let tracks = head(&raw.join("autobahn/01_tracks.csv"), 3000);
    survive("01_tracks.csv", &tracks, &hd, data::highd::read);
    let xml = br#"<?xml version="1.0"?>
<commonRoad timeStepSize="0.1" commonRoadVersion="2020a">
  <dynamicObstacle id="3"><type>car</type><shape><rectangle><length>4.5</length><width>1.8</width></rectangle></shape>
    <initialState><position><point><x>1.0</x><y>2.0</y></point></position><orientation><exact>0.1</exact></orientation><time><exact>0</exact></time></initialState>
    <trajectory><state><position><point><x>2.0</x><y>2.1</y></point></position><orientation><exact>0.1</exact></orientation><time><exact>1</exact></time></state></trajectory>
  </dynamicObstacle>
</commonRoad>"#;
    survive("s.xml", xml, d.path(), data::commonroad::read);
}
