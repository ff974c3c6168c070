"""A `torch.utils.data.Dataset` over one split of a grtp task, and the collate
function for its variable neighbour counts (needs torch)."""

import numpy as np
import torch

from . import Task


class SceneDataset(torch.utils.data.Dataset):
    """Scenes of `split` of `task` as tensors: each item is a dict with `history`
    [16, 2] and `future` [25, 2] of the target, `neighbours` [k, 16, 2] (their
    histories), `grid` [k] and `conditions` [k, 2] (metres, scene frame)."""

    def __init__(self, task: Task, split: str = "train"):
        self.split = task.split(split)
        self.history = self.split.history

    def __len__(self):
        return len(self.split)

    def __getitem__(self, i):
        s = self.split[i]
        h = self.history
        return {
            "history": torch.from_numpy(s.target[:h].copy()),
            "future": torch.from_numpy(s.target[h:].copy()),
            "neighbours": torch.from_numpy(s.neighbours[:, :h].copy()),
            "grid": torch.from_numpy(s.grid.astype(np.int64)),
            "conditions": torch.from_numpy(s.conditions.copy()),
        }


def collate(items):
    """Stacks targets to [B, …] and concatenates the neighbours of every scene to
    [N, 16, 2] with `neighbour_offsets` [B + 1] (scene i's are `offsets[i]:offsets[i+1]`)
    and `neighbour_scene` [N], as grtp's own batches hold them."""
    counts = torch.tensor([len(it["grid"]) for it in items], dtype=torch.int64)
    offsets = torch.zeros(len(items) + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(counts, 0)
    return {
        "history": torch.stack([it["history"] for it in items]),
        "future": torch.stack([it["future"] for it in items]),
        "neighbours": torch.cat([it["neighbours"] for it in items]),
        "grid": torch.cat([it["grid"] for it in items]),
        "conditions": torch.cat([it["conditions"] for it in items]),
        "neighbour_offsets": offsets,
        "neighbour_scene": torch.repeat_interleave(torch.arange(len(items)), counts),
    }
