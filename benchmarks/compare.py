"""The side-by-side comparison of benchmarks/README.md: one run alternating the commands, round by round.

    python benchmarks/compare.py --shared REFS --torch-python torch-venv/bin/python [--rounds 5]

REFS is the folder of the three reference scripts, which are not part of this repository
(benchmarks/README.md says what each one times).

Each round runs, one after the other: the plain PyTorch update (``torch_maddpg.py``), the tuned one
(``torch_maddpg_batched.py``), the NumPy GEMM floor as shipped (``numpy_floor.py``, OpenBLAS's
default threads) and pinned to one thread, and ``python -m formation_np.bench --json``. It prints
every round's numbers, the median of the rounds and the ratios of the medians; ``--out FILE``
keeps the raw JSON lines. Alternating the commands is what makes the ratios fair on a noisy shared
machine: drift between rounds hits every command of a round alike.

PyTorch is only ever run in its own interpreter (``--torch-python``, a separate virtual
environment); without it the two PyTorch rows are skipped. Standard library only.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path


def last_json(cmd: list[str], env: dict | None = None) -> dict:
    """Run ``cmd`` and parse the last line of its output that is a JSON object."""
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    lines = [l for l in p.stdout.splitlines() if l.startswith("{")]
    if not lines:
        raise SystemExit(f"{' '.join(cmd)} printed no JSON line")
    return json.loads(lines[-1])


def commands(shared: Path, torch_python: str | None) -> dict:
    """name -> (argv, environment, the JSON key of its ms per update)."""
    one_thread = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    floor = [sys.executable, str(shared / "numpy_floor.py"), "--dtype", "float32", "--no-peak"]
    out = {}
    if torch_python:
        out["torch plain"] = ([torch_python, str(shared / "torch_maddpg.py")], None, "ms_per_update_median")
        out["torch tuned"] = ([torch_python, str(shared / "torch_maddpg_batched.py")], None,
                              "ms_per_update_median")
    out["floor (as shipped)"] = (floor, None, "ms_per_update_median")
    out["floor (1 thread)"] = (floor, one_thread, "ms_per_update_median")
    out["formation_np"] = ([sys.executable, "-m", "formation_np.bench", "--json"], None, "update_ms_median")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, required=True, help="the folder of the reference scripts numpy_floor.py, torch_maddpg.py and torch_maddpg_batched.py (not part of this repository; see benchmarks/README.md)")
    ap.add_argument("--torch-python", default=None, help="the interpreter of a virtual environment with torch")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="append the raw JSON lines here")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    if not (args.shared / "numpy_floor.py").is_file():
        ap.error(f"--shared {args.shared} holds no numpy_floor.py")
    cmds = commands(args.shared, args.torch_python)
    ms = {name: [] for name in cmds}
    ours = []
    for r in range(1, args.rounds + 1):
        for name, (cmd, env, key) in cmds.items():
            res = last_json(cmd, env)
            ms[name].append(res[key])
            if name == "formation_np":
                ours.append(res)
            if args.out:
                with args.out.open("a") as f:
                    f.write(json.dumps({"round": r, "cmd": name, "result": res}) + "\n")
        print(f"round {r}: " + ", ".join(f"{n} {v[-1]:.3f} ms" for n, v in ms.items()), flush=True)
    med = {n: statistics.median(v) for n, v in ms.items()}
    print(f"\n{'ms per update':24s} {'median':>8s}   rounds")
    for n, v in ms.items():
        print(f"{n:24s} {med[n]:8.3f}   {min(v):.3f}-{max(v):.3f}")
    extra = {"update_ms_median_one_process": "formation_np in one process, ms per update",
             "update_over_floor": "interleaved with the floor in the bench (ratio)",
             "update_ms_median_shipped": "shipped size (obs 20, batch 256), ms per update",
             "update_ms_median_shipped_one_process": "shipped size in one process, ms per update",
             "env_agent_steps_per_s_b256": "environment agent-steps/s, B = 256",
             "train_env_steps_per_s": "training transitions/s",
             "train_env_steps_per_s_one_process": "training transitions/s in one process",
             "train_update_share": "training: share of the loop's time in updates",
             "train_env_share": "training: share of the loop's time in environment steps"}
    for key, what in extra.items():
        v = [o[key] for o in ours if key in o]
        if not v:
            continue
        print(f"{what}: median {statistics.median(v):.4g} (rounds {min(v):.4g}-{max(v):.4g})")
    ours_ms = ms["formation_np"]
    print("\nratios of the medians (round by round in brackets):")
    for n in cmds:
        if n == "formation_np":
            continue
        # plain PyTorch as a speed-up (the target is >= 10x), the rest as formation_np / reference
        speedup = n == "torch plain"
        ratio = lambda ref, us: ref / us if speedup else us / ref
        rounds = ", ".join(f"{ratio(ref, us):.2f}" for ref, us in zip(ms[n], ours_ms))
        label = f"{n} / formation_np (speed-up)" if speedup else f"formation_np / {n}"
        print(f"  {label}: {ratio(med[n], med['formation_np']):.2f} ({rounds})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
