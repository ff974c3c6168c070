//! The Python package `python/grtp_tasks` against the Rust side: windows, neighbour
//! sets, conditions and split labels bit for bit, the BLAKE3 hash, a DataLoader epoch
//! and refusals of damaged stores. Runs the Python that `scripts/with-torch.sh` puts
//! first on PATH (its `.venv` has numpy and safetensors).

mod common;

use common::{python, python_package as package};
use grtp::scenes::Split;
use std::path::Path;
use tch::Tensor;

/// What the Rust side gives for every split of `task`, in `check_store.py`'s names.
fn reference(task: &grtp::store::Task, path: &Path) {
    let s = &task.scenes;
    let p = &task.manifest.scene_params;
    let mut named: Vec<(String, Tensor)> = vec![("split".into(), Tensor::from_slice(&s.split))];
    for (name, split) in [
        ("train", Split::Train),
        ("val", Split::Val),
        ("test", Split::Test),
    ] {
        let (mut windows, mut grid, mut conditions, mut ids) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut offsets = vec![0i64];
        for scene in task.split_range(split) {
            for row in s.rows(scene) {
                s.window(scene, row, p, &mut windows);
                grid.push(s.row_grid[row]);
                conditions.extend(s.condition(row, p.cells));
                ids.push(s.vehicle_id(row));
            }
            offsets.push(ids.len() as i64);
        }
        let window = p.window() as i64;
        named.extend([
            (
                format!("{name}.windows"),
                Tensor::from_slice(&windows).view([-1, window, 2]),
            ),
            (format!("{name}.row_offsets"), Tensor::from_slice(&offsets)),
            (format!("{name}.grid"), Tensor::from_slice(&grid)),
            (
                format!("{name}.conditions"),
                Tensor::from_slice(&conditions).view([-1, 2]),
            ),
            (format!("{name}.vehicle_id"), Tensor::from_slice(&ids)),
        ]);
    }
    let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
    Tensor::write_safetensors(&refs, path).unwrap();
}

#[test]
fn python_reads_every_window_neighbour_and_split_label_as_grtp_does() {
    let Some(mut py) = python("python_reads_every_window_neighbour_and_split_label_as_grtp_does")
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let task = common::simulated_us_dense(d, 2.0, 3, "dense");
    let task_dir = d.join("task");
    let (mut manifest, scenes) = (task.manifest.clone(), task.scenes.clone());
    grtp::store::write_task(&task_dir, &mut manifest, &scenes, false).unwrap();
    let task = grtp::store::read_task(&task_dir).unwrap();
    let reference_file = d.join("reference.safetensors");
    reference(&task, &reference_file);
    // BLAKE3 across the chunk and tree boundaries, against the blake3 crate.
    let mut hashes = serde_json::Map::new();
    for n in [
        0usize,
        1,
        63,
        64,
        65,
        1023,
        1024,
        1025,
        2048,
        3072,
        5000,
        17 * 1024 + 3,
    ] {
        let bytes: Vec<u8> = (0..n).map(|i| (i * 31 % 251) as u8).collect();
        let f = d.join(format!("bytes-{n}"));
        std::fs::write(&f, &bytes).unwrap();
        hashes.insert(
            f.display().to_string(),
            grtp::store::blake3_hex(&bytes).into(),
        );
    }
    let hash_file = d.join("hashes.json");
    std::fs::write(&hash_file, serde_json::to_vec(&hashes).unwrap()).unwrap();
    let out = py
        .arg(package().join("tests/check_store.py"))
        .args([&task_dir, &reference_file, &hash_file])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    eprintln!("{stdout}");
    assert!(stdout.contains("equal to grtp's") && stdout.contains("damaged stores refused"));
}
