"""Checks grtp_tasks against what grtp's Rust side wrote (run by tests/python.rs):

    python check_store.py TASK_DIR REFERENCE.safetensors HASHES.json

REFERENCE holds, per split, the windows, row offsets, grid cells, conditions and
vehicle ids that `SceneSet::window` and friends give; HASHES maps file paths to the
BLAKE3 hex the `blake3` crate computed. Exits non-zero on the first difference."""

import json
import os
import shutil
import sys
import tempfile

import numpy as np
from safetensors.numpy import load_file

import grtp_tasks


def same_bits(a, b, what):
    assert a.shape == b.shape, f"{what}: shape {a.shape} against {b.shape}"
    assert a.dtype.itemsize == b.dtype.itemsize, f"{what}: {a.dtype} against {b.dtype}"
    view = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}[a.dtype.itemsize]
    diff = np.flatnonzero(a.view(view).ravel() != b.view(view).ravel())
    assert diff.size == 0, f"{what}: {diff.size} values differ, first at flat index {diff[0]}"


def main(task_dir, reference, hashes):
    for path, want in json.load(open(hashes)).items():
        got = grtp_tasks.blake3_hex(open(path, "rb").read())
        assert got == want, f"BLAKE3 of {path} ({os.path.getsize(path)} bytes): {got} against {want}"
    task = grtp_tasks.load(task_dir)
    ref = load_file(reference)
    same_bits(task.split_labels, ref["split"], "split labels")
    for name in grtp_tasks.SPLITS:
        s = task.split(name)
        same_bits(s.windows, ref[f"{name}.windows"], f"{name} windows")
        same_bits(s.row_offsets, ref[f"{name}.row_offsets"], f"{name} row offsets")
        same_bits(s.grid, ref[f"{name}.grid"], f"{name} grid")
        same_bits(s.conditions, ref[f"{name}.conditions"], f"{name} conditions")
        same_bits(s.vehicle_id, ref[f"{name}.vehicle_id"], f"{name} vehicle ids")
        assert len(s) == task.counts[name]
        scene = s[len(s) - 1]
        a = int(s.row_offsets[-2])
        same_bits(scene.target, s.windows[a], "last scene's target")
        assert scene.neighbours.shape[0] == int(s.row_offsets[-1]) - a - 1
    print(f"{task}: every window, neighbour, condition and split label equal to grtp's")

    import torch
    from grtp_tasks.torch import SceneDataset, collate

    loader = torch.utils.data.DataLoader(SceneDataset(task, "train"), batch_size=128, shuffle=True, collate_fn=collate)
    seen, neighbours = 0, 0
    for batch in loader:
        b = batch["history"].shape[0]
        assert batch["future"].shape == (b, 25, 2)
        assert batch["neighbour_offsets"][-1] == batch["neighbours"].shape[0] == batch["grid"].shape[0]
        seen += b
        neighbours += batch["neighbours"].shape[0]
    train = task.split("train")
    assert seen == len(train) and neighbours == len(train.windows) - len(train), (seen, neighbours)
    print(f"a DataLoader epoch: {seen} scenes, {neighbours} neighbours")

    # Damaged stores are refused with the file and the reason.
    with tempfile.TemporaryDirectory() as tmp:
        bad = os.path.join(tmp, "task")
        shutil.copytree(task_dir, bad)
        data = bytearray(open(os.path.join(bad, "scenes.safetensors"), "rb").read())
        data[-5] ^= 0x40
        open(os.path.join(bad, "scenes.safetensors"), "wb").write(data)
        expect_refusal(bad, "do not match the manifest's hash")
        shutil.copy(os.path.join(task_dir, "scenes.safetensors"), os.path.join(bad, "scenes.safetensors"))
        manifest = json.load(open(os.path.join(bad, "manifest.json")))
        manifest["store_version"] = 99
        json.dump(manifest, open(os.path.join(bad, "manifest.json"), "w"))
        expect_refusal(bad, "store version 99 is not supported")
        manifest["store_version"] = 2
        manifest["counts"]["train"] -= 1
        manifest["counts"]["val"] += 1
        json.dump(manifest, open(os.path.join(bad, "manifest.json"), "w"))
        expect_refusal(bad, "keys counts and scene_params differ")
    print("damaged stores refused")


def expect_refusal(task_dir, message):
    try:
        grtp_tasks.load(task_dir)
    except grtp_tasks.StoreError as e:
        assert message in str(e) and task_dir in str(e), str(e)
        return
    raise AssertionError(f"{task_dir} was read; expected '{message}'")


if __name__ == "__main__":
    main(*sys.argv[1:])
