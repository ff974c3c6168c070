"""grtp's CKLD mixture density network in PyTorch, fitted the way `cargo bench --bench
mdn` fits grtp's: two tanh layers of 64, a 20-component diagonal Gaussian head
(softmax weights, free means, softplus sigma + 0.03), the mean negative log-likelihood
plus 0.1 x the heads' L2 norms, Adam 4e-4, batches of 1024 in a shuffled order, on
synthetic conditions of the CKLD shapes (47 inputs, 50 outputs).

Usage: python bench/pytorch_mdn.py --threads 2 --conditions 5000 --epochs 20
Prints one JSON line: epoch_ms (median), epoch_ms_all, peak_rss_mb, torch.
"""
import argparse
import json
import math
import resource
import time

import torch
import torch.nn.functional as F
from torch import nn

HALF_LN_2PI = 0.5 * math.log(2 * math.pi)


class Mdn(nn.Module):
    def __init__(self, inputs, outputs, hidden=64, components=20, min_sigma=0.03):
        super().__init__()
        self.m, self.d, self.min_sigma = components, outputs, min_sigma
        self.hidden1, self.hidden2 = nn.Linear(inputs, hidden), nn.Linear(hidden, hidden)
        self.weight = nn.Linear(hidden, components)
        self.sigma = nn.Linear(hidden, components * outputs)
        self.mean = nn.Linear(hidden, components * outputs)
        for head in (self.weight, self.sigma, self.mean):
            nn.init.xavier_uniform_(head.weight)

    def nll(self, x, y):
        z = torch.tanh(self.hidden2(torch.tanh(self.hidden1(x))))
        log_w = F.log_softmax(self.weight(z), -1)
        mean = self.mean(z).view(-1, self.m, self.d)
        sigma = F.softplus(self.sigma(z)).view(-1, self.m, self.d) + self.min_sigma
        u = (y.unsqueeze(1) - mean) / sigma
        per = log_w - (sigma.log() + HALF_LN_2PI + 0.5 * u.square()).sum(2)
        return -torch.logsumexp(per, 1).mean()

    def head_norm(self):
        return sum((h.weight.square().sum() + h.bias.square().sum()).sqrt()
                   for h in (self.weight, self.sigma, self.mean))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--conditions", type=int, default=5000)
    ap.add_argument("--inputs", type=int, default=47)
    ap.add_argument("--outputs", type=int, default=50)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--epochs", type=int, default=20)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(1)
    x = torch.randn(a.conditions, a.inputs)
    y = torch.tanh(x[:, : a.outputs % a.inputs + 1]).repeat(1, a.outputs)[:, : a.outputs] \
        + 0.1 * torch.randn(a.conditions, a.outputs)
    mdn = Mdn(a.inputs, a.outputs)
    adam = torch.optim.Adam(mdn.parameters(), lr=4e-4)
    times = []
    for _ in range(a.epochs + 1):
        start = time.perf_counter()
        order = torch.randperm(a.conditions)
        for ids in order.split(a.batch):
            nll = mdn.nll(x[ids], y[ids])
            loss = nll + 0.1 * mdn.head_norm()
            value = nll.item()
            adam.zero_grad()
            loss.backward()
            adam.step()
        times.append((time.perf_counter() - start) * 1e3)
    times = times[1:]
    assert math.isfinite(value)
    print(json.dumps({"epoch_ms": sorted(times)[len(times) // 2], "epoch_ms_all": times,
                      "conditions": a.conditions, "batch": a.batch,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "torch": torch.__version__, "threads": a.threads}))


if __name__ == "__main__":
    main()
