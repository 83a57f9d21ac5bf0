"""Seconds of the whole `ud2e match` command, as a user runs it, against `python -c 'import torch'`, as tables.

Each run is a fresh process on the same pair (no picture), `--repeats` times, interleaved row by row so that a
change in the machine's speed touches every row alike. The first table gives each row's whole command; the
second splits the default route's command into its stages, read from each run's report.json (`timings_s`:
import of the package and its dependencies, checkpoint load, mesh load, preparation, network, spectral
refinement, refit, write); "start-up" is what remains (the interpreter, the command line, outside timers).
The issue's budget: the default route at most 1.5 s above `import torch`, medians of 5 runs, 2 threads.

    .venv/bin/python benchmarks/match_speed.py [--source S.ply --target T.ply] [--threads 2] [--repeats 5]

Default pair: FAUST registrations 001 -> 013 from ../shared/data (6890 vertices each); without them, the
bundled demo pair (13348 and 6000 vertices).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FAUST = ROOT.parent / "shared" / "data" / "faust" / "registrations"
ROUTES = {"--network-only": ["--network-only"], "default route": [], "--turns 8": ["--turns", "8"]}
STAGES = ("import", "checkpoint", "load", "prepare", "network", "spectral", "fit", "write")


def default_pair() -> tuple[Path, Path]:
    if (FAUST / "tr_reg_001.ply").is_file():
        return FAUST / "tr_reg_001.ply", FAUST / "tr_reg_013.ply"
    assets = ROOT / "src" / "ud2e" / "assets"
    return assets / "demo_source.ply", assets / "demo_target.ply"


def timed(command: list[str], threads: int) -> float:
    clock = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": str(threads)})
    return time.perf_counter() - clock


def match_command(source: Path, target: Path, extra: list[str], threads: int, out: Path) -> list[str]:
    return [sys.executable, "-m", "ud2e", "match", str(source), str(target), "-o", str(out), "--overwrite",
            "--no-picture", "--quiet", "--threads", str(threads), *extra]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=None)
    parser.add_argument("--target", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-turns", action="store_true", help="leave out the --turns 8 row")
    args = parser.parse_args()
    source, target = (args.source, args.target) if args.source else default_pair()
    routes = {k: v for k, v in ROUTES.items() if not (args.skip_turns and k == "--turns 8")}
    seconds: dict[str, list[float]] = {"python -c 'import torch'": [], **{name: [] for name in routes}}
    stages: dict[str, list[float]] = {name: [] for name in (*STAGES, "start-up")}
    torch_only = [sys.executable, "-c", "import torch"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        for _ in range(args.repeats):
            seconds["python -c 'import torch'"].append(timed(torch_only, args.threads))
            for name, extra in routes.items():
                seconds[name].append(timed(match_command(source, target, extra, args.threads, out), args.threads))
                if name == "default route":
                    timings = json.loads((out / "report.json").read_text())["timings_s"]
                    parts = {k: sum(v for t, v in timings.items() if t == k or (k == "spectral" and t == "turns"))
                             for k in STAGES}
                    for k, v in parts.items():
                        stages[k].append(v)
                    stages["start-up"].append(seconds[name][-1] - sum(timings.values()))
    print(f"`ud2e match {source.name} {target.name}`, whole command, --threads {args.threads}, no picture, "
          f"{args.repeats} runs per row interleaved; load average {os.getloadavg()[0]:.2f} at the end\n")
    base = float(np.median(seconds["python -c 'import torch'"]))
    print("| command | min s | median s | max s | median - import torch, s |")
    print("|---|---|---|---|---|")
    for name, values in seconds.items():
        v = np.array(values)
        print(f"| {name} | {v.min():.2f} | {np.median(v):.2f} | {v.max():.2f} | {np.median(v) - base:+.2f} |")
    print("\n| default route, stage | median s |")
    print("|---|---|")
    for name, values in stages.items():
        print(f"| {name} | {np.median(values):.3f} |")


if __name__ == "__main__":
    main()
