#!/usr/bin/env bash
# Checks grtp's CUDA path against its CPU path: `train`, `gan train` and `divergence`,
# about a minute each on the GPU, run on `--device cuda` and on `--device cpu` with the
# same seed. Prints the speed ratio and the difference in results of each, and fails
# when a difference exceeds its tolerance or when no GPU is visible.
#
#   scripts/gpu-check.sh [WORK_DIR]        (default: target/gpu-check)
#
# libtorch comes from scripts/with-torch.sh; PyPI's torch 2.13.0 wheel for Linux is
# built with CUDA, so the same build runs on both devices. Results need not be equal
# bit for bit (kernels sum in other orders); the tolerances are relative:
#   train:      test RMSE at 5 s within 5 %
#   gan train:  the last epoch's generated-scene spread and P(real) within 25 %
#   divergence: every off-diagonal CKLD entry within 15 % or 3 standard errors
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
work="${1:-$root/target/gpu-check}"
cd "$root"

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
  echo "gpu-check: no NVIDIA GPU is visible (nvidia-smi finds none); nothing to compare" >&2
  exit 1
fi
scripts/with-torch.sh cargo build --release --quiet
grtp() { scripts/with-torch.sh target/release/grtp -q "$@"; }
if ! grtp --version >/dev/null || ! scripts/with-torch.sh python3 -c \
  "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
  echo "gpu-check: a GPU is present but libtorch cannot use it (torch.cuda.is_available() is false)" >&2
  exit 1
fi
nvidia-smi -L
rm -rf "$work" && mkdir -p "$work"
grtp simulate --preset us-dense --minutes 10 --seed 1 --out "$work/raw/us-dense"
grtp simulate --preset autobahn --minutes 10 --seed 1 --out "$work/raw/autobahn"
grtp ingest --format ngsim "$work/raw/us-dense/trajectories-us-dense.txt" --out "$work/tasks/us-dense"
grtp ingest --format highd "$work/raw/autobahn/01_tracks.csv" --out "$work/tasks/autobahn"

seconds() { local s; s=$(date +%s.%N); "$@" >/dev/null; echo "$(date +%s.%N) - $s" | bc; }
rows=()
for dev in cuda cpu; do
  d="$work/$dev"
  t_train=$(seconds grtp train --task "$work/tasks/us-dense" --out "$d/model" --epochs 4 \
    --patience 4 --seed 1 --device "$dev")
  grtp evaluate --model "$d/model" --task "$work/tasks/us-dense" --json --device "$dev" >"$d/eval.json"
  t_gan=$(seconds grtp gan train --task "$work/tasks/us-dense" --out "$d/gan" --epochs 3 \
    --max-scenes 4096 --select-every 0 --seed 1 --device "$dev")
  t_ckld=$(seconds grtp divergence "$work/tasks/us-dense" "$work/tasks/autobahn" --out "$d/ckld" \
    --conditions 1024 --mc-samples 256 --device "$dev")
  rows+=("$dev $t_train $t_gan $t_ckld")
done

python3 - "$work" "${rows[@]}" <<'PY'
import json, sys
work, rows = sys.argv[1], [r.split() for r in sys.argv[2:]]
t = {r[0]: [float(x) for x in r[1:]] for r in rows}
def load(dev, path):
    with open(f"{work}/{dev}/{path}") as f:
        return json.load(f)
def rmse(dev):
    return load(dev, "eval.json")["rmse_m"][-1]
def gan(dev):
    last = load(dev, "gan/generator.json")["log"][-1]
    return last["fake_spread"], last["p_real"]
def ckld(dev):
    r = load(dev, "ckld/ckld.json")
    return r["matrix"], r["standard_error"]
rel = lambda a, b: abs(a - b) / max(abs(b), 1e-12)
checks = []
a, b = rmse("cuda"), rmse("cpu")
checks.append(("train", t["cpu"][0] / t["cuda"][0], f"RMSE@5s {a:.3f} vs {b:.3f} m", rel(a, b) <= 0.05))
(sa, pa), (sb, pb) = gan("cuda"), gan("cpu")
checks.append(("gan train", t["cpu"][1] / t["cuda"][1],
               f"spread {sa:.3f} vs {sb:.3f}, P(real) {pa:.3f} vs {pb:.3f}",
               rel(sa, sb) <= 0.25 and rel(pa, pb) <= 0.25))
(ma, ea), (mb, eb) = ckld("cuda"), ckld("cpu")
worst, ok = 0.0, True
for i in range(len(ma)):
    for j in range(len(ma)):
        if i != j:
            worst = max(worst, rel(ma[i][j], mb[i][j]))
            ok &= abs(ma[i][j] - mb[i][j]) <= max(0.15 * abs(mb[i][j]), 3 * (ea[i][j] ** 2 + eb[i][j] ** 2) ** 0.5)
checks.append(("divergence", t["cpu"][2] / t["cuda"][2], f"CKLD worst relative difference {worst:.1%}", ok))
print("| command | CPU s | CUDA s | CPU / CUDA | results, CUDA vs CPU | within tolerance |")
print("|---|---:|---:|---:|---|---|")
for (name, ratio, text, good), k in zip(checks, range(3)):
    print(f"| {name} | {t['cpu'][k]:.1f} | {t['cuda'][k]:.1f} | {ratio:.2f}x | {text} | {'yes' if good else 'NO'} |")
json.dump({"seconds": t, "checks": [{"command": c[0], "cpu_over_cuda": c[1], "results": c[2], "ok": c[3]} for c in checks]},
          open(f"{work}/gpu-check.json", "w"), indent=2)
sys.exit(0 if all(c[3] for c in checks) else 1)
PY
