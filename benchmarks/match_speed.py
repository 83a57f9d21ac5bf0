"""Seconds of the whole `ud2e match` command, as a user runs it, for each route, in one run, as a table.

Each row runs the real command in a fresh process (imports, loading, preparation, the route, writing; no
picture) on the same pair, `--repeats` times, interleaved row by row so that a change in the machine's speed
touches every row alike. The issue's budget is 5 s for the default route on 7k-vertex bodies at 2 threads.

    .venv/bin/python benchmarks/match_speed.py [--source S.ply --target T.ply] [--threads 2] [--repeats 3]

Default pair: FAUST registrations 001 -> 013 from ../shared/data (6890 vertices each); without them, the
bundled demo pair (13348 and 6000 vertices).
"""

from __future__ import annotations

import argparse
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


def default_pair() -> tuple[Path, Path]:
    if (FAUST / "tr_reg_001.ply").is_file():
        return FAUST / "tr_reg_001.ply", FAUST / "tr_reg_013.ply"
    assets = ROOT / "src" / "ud2e" / "assets"
    return assets / "demo_source.ply", assets / "demo_target.ply"


def run_once(source: Path, target: Path, extra: list[str], threads: int, out: Path) -> float:
    command = [sys.executable, "-m", "ud2e", "match", str(source), str(target), "-o", str(out), "--overwrite",
               "--no-picture", "--quiet", "--threads", str(threads), *extra]
    clock = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env={**os.environ,
                   "OMP_NUM_THREADS": str(threads)})
    return time.perf_counter() - clock


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=None)
    parser.add_argument("--target", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-turns", action="store_true", help="leave out the --turns 8 row")
    args = parser.parse_args()
    source, target = (args.source, args.target) if args.source else default_pair()
    routes = {k: v for k, v in ROUTES.items() if not (args.skip_turns and k == "--turns 8")}
    seconds: dict[str, list[float]] = {name: [] for name in routes}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            for name, extra in routes.items():
                seconds[name].append(run_once(source, target, extra, args.threads, Path(tmp) / "out"))
    print(f"`ud2e match {source.name} {target.name}`, whole command, --threads {args.threads}, no picture, "
          f"{args.repeats} runs per row interleaved; load average {os.getloadavg()[0]:.2f} at the end\n")
    print("| route | min s | median s | max s | median / network-only |")
    print("|---|---|---|---|---|")
    base = float(np.median(seconds["--network-only"]))
    for name, values in seconds.items():
        v = np.array(values)
        print(f"| {name} | {v.min():.2f} | {np.median(v):.2f} | {v.max():.2f} | {np.median(v) / base:.2f} |")


if __name__ == "__main__":
    main()
