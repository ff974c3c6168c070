"""Read grtp's task stores and lifelong-run results from Python.

    import grtp_tasks
    task = grtp_tasks.load("tasks/us-dense")         # checks the store's version and hash
    train = task.split("train")
    train.windows                                     # [vehicles, 41, 2] float32, metres
    scene = train[0]                                  # target, neighbours, grid, conditions
    run = grtp_tasks.read_results("demo-run")         # error matrices and metrics

The windows, neighbour sets, conditions and split labels are those grtp itself trains
on, bit for bit: they are gathered from the compact store as `SceneSet::window` does.
`grtp_tasks.torch` has a `torch.utils.data.Dataset` and its collate function.
"""

import json
import os
from dataclasses import dataclass

import numpy as np
from safetensors.numpy import load as _load_safetensors

from ._blake3 import blake3_hex

__all__ = ["load", "Task", "Split", "Scene", "read_results", "Results", "StoreError", "blake3_hex"]

#: The store layout version this package reads (grtp's `STORE_VERSION`).
STORE_VERSION = 2
SPLITS = ("train", "val", "test")
_TENSORS = {
    "track_offsets": "uint32",
    "track_xy": "float32",
    "track_first_step": "int64",
    "track_vehicle_id": "int64",
    "track_source": "uint32",
    "track_size": "float32",
    "scene_offsets": "uint32",
    "scene_step": "int64",
    "scene_forward": "float32",
    "split": "uint8",
    "time_s": "float32",
    "lane_changes": "uint8",
    "row_track": "uint32",
    "row_grid": "uint8",
}


class StoreError(ValueError):
    """A task store this package cannot read, with the file and the reason."""


@dataclass
class Scene:
    """One scene: the target's and its neighbours' windows in the scene frame (x to the
    target's right, y ahead, metres, origin at the target's current position)."""

    #: [window, 2] float32: the target (history then future).
    target: np.ndarray
    #: [k, window, 2] float32: the k neighbours.
    neighbours: np.ndarray
    #: [k] uint8: each neighbour's grid cell (`lane_row * cells + cell`).
    grid: np.ndarray
    #: [k, 2] float32: each neighbour's position condition (lane offset, cell offset).
    conditions: np.ndarray
    #: [k] int64: the neighbours' vehicle ids.
    neighbour_ids: np.ndarray
    #: The target's vehicle id.
    vehicle_id: int
    #: Time of the current step (s from the recording's first frame).
    time_s: float


class Split:
    """The scenes of one split, every vehicle row gathered once."""

    def __init__(self, name, windows, row_offsets, grid, conditions, vehicle_id, time_s, lane_changes, history):
        self.name = name
        #: [V, window, 2] float32: every vehicle row's window; a scene's rows are
        #: `row_offsets[i]:row_offsets[i + 1]`, its target first.
        self.windows = windows
        #: [S + 1] int64.
        self.row_offsets = row_offsets
        #: [V] uint8 grid cell of each row (the target's is its own cell).
        self.grid = grid
        #: [V, 2] float32 position condition of each row.
        self.conditions = conditions
        #: [V] int64 vehicle id of each row.
        self.vehicle_id = vehicle_id
        #: [S] float32 time of each scene's current step.
        self.time_s = time_s
        #: [S] uint8 lane changes of each target within its window.
        self.lane_changes = lane_changes
        #: Points of history (current step included); the rest is the future.
        self.history = history

    def __len__(self):
        return len(self.row_offsets) - 1

    def __getitem__(self, i):
        if not -len(self) <= i < len(self):
            raise IndexError(f"scene {i} of {len(self)} in split {self.name}")
        i %= len(self)
        a, b = int(self.row_offsets[i]), int(self.row_offsets[i + 1])
        return Scene(
            target=self.windows[a],
            neighbours=self.windows[a + 1 : b],
            grid=self.grid[a + 1 : b],
            conditions=self.conditions[a + 1 : b],
            neighbour_ids=self.vehicle_id[a + 1 : b],
            vehicle_id=int(self.vehicle_id[a]),
            time_s=float(self.time_s[i]),
        )


class Task:
    """A task store read by :func:`load`."""

    def __init__(self, path, manifest, tensors):
        self.path = path
        #: The manifest (dict): sources, reader, scene parameters, counts, units, …
        self.manifest = manifest
        self.name = manifest["name"]
        self.scene_params = manifest["scene_params"]
        self.counts = manifest["counts"]
        self._t = tensors
        #: [S] uint8 split label of every scene (0 train, 1 val, 2 test), grouped.
        self.split_labels = tensors["split"]

    def __repr__(self):
        c = self.counts
        return f"Task({self.name!r}: {c['train']} train, {c['val']} val, {c['test']} test scenes)"

    def split(self, name) -> Split:
        """The scenes of split `name` ("train", "val" or "test")."""
        if name not in SPLITS:
            raise ValueError(f"split {name!r}: one of {', '.join(SPLITS)}")
        t = self._t
        c = self.counts
        start = {"train": 0, "val": c["train"], "test": c["train"] + c["val"]}[name]
        end = start + c[name]
        p = self.scene_params
        history, window, cells = p["history"], p["history"] + p["future"], p["cells"]
        offsets = t["scene_offsets"].astype(np.int64)
        rows = np.arange(offsets[start], offsets[end])
        scene_of_row = np.repeat(np.arange(start, end), np.diff(offsets[start : end + 1]))
        track = t["row_track"][rows].astype(np.int64)
        target = t["row_track"][offsets[scene_of_row]].astype(np.int64)
        step = t["scene_step"][scene_of_row]
        track_start = t["track_offsets"].astype(np.int64)
        first = t["track_first_step"]
        xy = t["track_xy"]
        origin = xy[track_start[target] + step - first[target]]
        points = track_start[track][:, None] + (step - history + 1 - first[track])[:, None] + np.arange(window)
        d = xy[points] - origin[:, None, :]
        forward = t["scene_forward"][scene_of_row]
        fx, fy = forward[:, 0:1], forward[:, 1:2]
        dx, dy = d[..., 0], d[..., 1]
        # The same float32 operations in the same order as grtp's `SceneSet::position`.
        windows = np.stack([dx * fy - dy * fx, dx * fx + dy * fy], axis=-1).astype(np.float32)
        grid = t["row_grid"][rows]
        mid = np.float32(cells // 2)
        conditions = np.stack(
            [
                (grid // cells).astype(np.float32) - np.float32(1.0),
                ((grid % cells).astype(np.float32) - mid) / mid,
            ],
            axis=-1,
        )
        return Split(
            name,
            windows,
            offsets[start : end + 1] - offsets[start],
            grid,
            conditions,
            t["track_vehicle_id"][track],
            t["time_s"][start:end],
            t["lane_changes"][start:end],
            history,
        )


def load(task_dir, check_hash=True) -> Task:
    """Reads the task store `task_dir` (`grtp ingest` output), checking its format
    version, the tensor file's BLAKE3 hash against the manifest, and every shape."""
    task_dir = os.fspath(task_dir)
    mpath = os.path.join(task_dir, "manifest.json")
    tpath = os.path.join(task_dir, "scenes.safetensors")
    if not os.path.isdir(task_dir):
        raise StoreError(f"{task_dir}: not a task directory (make one with `grtp ingest`)")
    try:
        with open(mpath, "rb") as f:
            manifest = json.load(f)
    except (OSError, ValueError) as e:
        raise StoreError(f"{mpath}: not a readable grtp task manifest ({e})") from e
    version = manifest.get("store_version") if isinstance(manifest, dict) else None
    if version != STORE_VERSION:
        raise StoreError(f"{mpath}: store version {version} is not supported (this package reads {STORE_VERSION})")
    try:
        with open(tpath, "rb") as f:
            data = f.read()
    except OSError as e:
        raise StoreError(f"{tpath}: cannot read ({e})") from e
    if check_hash and blake3_hex(data) != manifest.get("tensors_blake3"):
        raise StoreError(f"{tpath}: contents do not match the manifest's hash (file damaged or replaced)")
    try:
        tensors = _load_safetensors(data)
    except Exception as e:  # safetensors raises its own error types
        raise StoreError(f"{tpath}: not a safetensors file ({e})") from e
    for name, dtype in _TENSORS.items():
        if name not in tensors:
            raise StoreError(f"{tpath}: tensor {name!r} missing")
        if tensors[name].dtype != np.dtype(dtype):
            raise StoreError(f"{tpath}: tensor {name!r} has dtype {tensors[name].dtype}, expected {dtype}")
    _check_record(data, manifest, tpath, mpath)
    _check(tensors, manifest, tpath, mpath)
    return Task(task_dir, manifest, tensors)


def _check_record(data, manifest, tpath, mpath):
    """The tensor file records the manifest's counts and scene parameters (so that its
    hash covers them); they must agree."""
    try:
        size = int.from_bytes(data[:8], "little")
        header = json.loads(data[8 : 8 + size])
        record = json.loads(header["__metadata__"]["grtp_manifest"])
    except (ValueError, KeyError, TypeError) as e:
        raise StoreError(f"{tpath}: no record of its manifest ({e})") from e
    mine = {"counts": manifest.get("counts"), "scene_params": manifest.get("scene_params")}
    if record != mine:
        raise StoreError(f"{mpath}: keys counts and scene_params differ from what {tpath} records (the manifest was edited)")


def _check(t, manifest, tpath, mpath):
    n = len(t["scene_offsets"]) - 1
    counts = manifest.get("counts", {})
    if sum(counts.get(s, -1) for s in SPLITS) != n:
        raise StoreError(f"{mpath}: split counts {counts} do not add up to the {n} scenes stored")
    labels = t["split"]
    for i, s in enumerate(SPLITS):
        if int((labels == i).sum()) != counts[s]:
            raise StoreError(f"{mpath}: counts {s} = {counts[s]}, the split tensor holds {int((labels == i).sum())}")
    if np.any(np.diff(labels.astype(np.int16)) < 0):
        raise StoreError(f"{tpath}: scenes are not grouped by split")
    p = manifest["scene_params"]
    history, future = p["history"], p["future"]
    tracks = len(t["track_offsets"]) - 1
    rows = len(t["row_track"])
    if int(t["scene_offsets"][-1]) != rows or np.any(np.diff(t["scene_offsets"].astype(np.int64)) <= 0):
        raise StoreError(f"{tpath}: scene offsets do not index the vehicle rows")
    if rows and int(t["row_track"].max()) >= tracks:
        raise StoreError(f"{tpath}: a row points past the {tracks} tracks")
    offsets = t["scene_offsets"].astype(np.int64)
    scene_of_row = np.repeat(np.arange(n), np.diff(offsets))
    track = t["row_track"].astype(np.int64)
    length = np.diff(t["track_offsets"].astype(np.int64))
    first = t["track_first_step"][track]
    k = t["scene_step"][scene_of_row]
    if np.any(k - history + 1 < first) or np.any(k + future > first + length[track] - 1):
        raise StoreError(f"{tpath}: a scene's window lies outside one of its tracks")


class Results:
    """A lifelong run's `results.json` (`grtp lifelong`, `grtp demo`)."""

    def __init__(self, data):
        #: The whole file as a dict.
        self.data = data
        self.tasks = list(data["tasks"])
        self.horizons_s = list(data["horizons_s"])
        self.strategies = [s["name"] for s in data["strategies"]]
        #: {strategy: {task: RMSE at 5 s after the last task}}.
        self.final_rmse = data["final_rmse"]
        #: {task: RMSE at 5 s of the Kalman constant-velocity baseline}.
        self.cv_rmse = {t: e["rmse_m"][-1] for t, e in zip(self.tasks, data["cv"])}
        #: The report's headline as fields: closest_to_jt, grtp_worst_task,
        #: ft_forgetting, jt_vs_cv, sentences.
        self.summary = dict(data["summary"])

    def _strategy(self, name):
        for s in self.data["strategies"]:
            if s["name"] == name:
                return s
        raise KeyError(f"strategy {name!r} is not in this run ({', '.join(self.strategies)})")

    def error_matrix(self, strategy) -> np.ndarray:
        """[stages, tasks]: RMSE at the last horizon on task j after stage i (m)."""
        return np.asarray(self._strategy(strategy)["error_matrix_m"], dtype=np.float64)

    def metrics(self, strategy) -> dict:
        """The strategy's continual-learning metrics (BWT, forgetting, FWT, …)."""
        return dict(self._strategy(strategy)["metrics"])

    def records(self):
        """One dict per (strategy, stage, task, horizon) with its RMSE, ready for
        `pandas.DataFrame(results.records())`."""
        out = []
        for s in self.data["strategies"]:
            for st in s["stages"]:
                for task, err in zip(self.tasks, st["errors"]):
                    for h, r in zip(self.horizons_s, err["rmse_m"]):
                        out.append(
                            {"strategy": s["name"], "stage": st["stage"], "task": task, "horizon_s": h, "rmse_m": r}
                        )
        return out


def read_results(path) -> Results:
    """Reads `results.json` of a lifelong run (give the file or the run directory)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "results.json")
    try:
        with open(path, "rb") as f:
            return Results(json.load(f))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise StoreError(f"{path}: not a readable grtp results.json ({e!r})") from e
