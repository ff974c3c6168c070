"""The grtp task model in PyTorch, timed the way `cargo bench --bench predictor` times
grtp: training steps/s (forward + MSE + backward + clip 10 + Adam) at a given batch
size, and inference scenes/s (f32 and bfloat16), on synthetic tensors of the same shapes.

Usage: python bench/pytorch_task_model.py --threads 2 --batch 128 --neighbours 3.3 [--bf16 0]
Prints one JSON line.
"""
import argparse
import json
import time

import torch
from torch import nn


class TaskModel(nn.Module):
    def __init__(self, emb=32, enc=64, dyn=32, dec=128, hist=16, fut=25):
        super().__init__()
        self.fut = fut
        self.input = nn.Linear(2, emb)
        self.encoder = nn.LSTM(emb, enc, batch_first=True)
        self.dynamics = nn.Linear(enc, dyn)
        self.neighbour = nn.Linear(2 * hist, enc)
        self.decoder = nn.LSTM(2 * dyn, dec, batch_first=True)
        self.output = nn.Linear(dec, 2)
        self.act = nn.LeakyReLU(0.1)

    def forward(self, hist, nbrs, owner):
        b = hist.shape[0]
        _, (h, _) = self.encoder(self.act(self.input(hist)))
        dynamics = self.act(self.dynamics(h[0]))
        rel = (hist.index_select(0, owner) - nbrs).reshape(nbrs.shape[0], -1)
        codes = self.act(self.neighbour(rel))
        counts = torch.zeros(b, 1, dtype=codes.dtype).index_add(0, owner, torch.ones(codes.shape[0], 1, dtype=codes.dtype)).clamp_min(1.0)
        pooled = torch.zeros(b, codes.shape[1], dtype=codes.dtype).index_add(0, owner, codes) / counts
        code = torch.cat([dynamics, self.act(self.dynamics(pooled))], 1)
        out, _ = self.decoder(code.unsqueeze(1).expand(b, self.fut, code.shape[1]).contiguous())
        return self.output(out)


def synthetic(b, per_scene, gen):
    n = int(round(b * per_scene))
    owner = torch.randint(0, b, (n,), generator=gen)
    return (torch.randn(b, 16, 2, generator=gen), torch.randn(n, 16, 2, generator=gen), owner,
            torch.randn(b, 25, 2, generator=gen))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--neighbours", type=float, default=3.0)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--infer-scenes", type=int, default=65536)
    ap.add_argument("--bf16", type=int, default=1, help="0 skips the bf16 inference case")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    gen = torch.Generator().manual_seed(1)
    model = TaskModel()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batches = [synthetic(a.batch, a.neighbours, gen) for _ in range(8)]

    def step(batch):
        hist, nbrs, owner, fut = batch
        loss = (model(hist, nbrs, owner) - fut).square().sum(2).mean()
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        return loss.item()

    for i in range(10):
        step(batches[i % 8])
    times = []
    for i in range(a.steps):
        t = time.perf_counter()
        step(batches[i % 8])
        times.append(time.perf_counter() - t)
    times.sort()
    train_steps = 1.0 / times[len(times) // 2]

    chunk = 4096
    infer = [synthetic(chunk, a.neighbours, gen) for _ in range(4)]

    def scenes_per_s(dtype):
        m = model.to(dtype)
        batches = [(h.to(dtype), n.to(dtype), o) for h, n, o, _ in infer]
        with torch.no_grad():
            m(*batches[0])
            t = time.perf_counter()
            done = 0
            while done < a.infer_scenes:
                m(*batches[(done // chunk) % 4])
                done += chunk
            return done / (time.perf_counter() - t)

    scenes_s = scenes_per_s(torch.float32)
    scenes_bf16 = scenes_per_s(torch.bfloat16) if a.bf16 else None
    print(json.dumps({"train_steps_per_s": train_steps, "inference_scenes_per_s": scenes_s,
                      "inference_bf16_scenes_per_s": scenes_bf16,
                      "torch": torch.__version__, "threads": a.threads}))


if __name__ == "__main__":
    main()
