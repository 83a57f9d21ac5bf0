"""Pairs per second of `ud2e match --pairs FILE` with one worker and with several, and whether their outputs agree.

Every row runs the real command in a fresh process on the same pairs file, one after the other, each into its
own folder: one worker at one thread, one worker at `--threads T`, and N workers sharing `--threads T` (T / N
threads each). The table gives each row's wall-clock seconds, pairs per second and the ratio to the first
row; the check compares every pair's correspondence.txt byte for byte between the first and the last row,
which compute with one thread per process alike (other thread counts round differently, and a few nearest
vertices of a tie can change).

    .venv/bin/python benchmarks/batch_speed.py [--pairs FILE] [--count 10] [--workers 2] [--threads 2]
    .venv/bin/python benchmarks/batch_speed.py --compare OTHER/src [--repeats 2] ...

`--compare` instead times the `--workers N --threads T` command of this checkout against the same command with
another checkout's `src` first on the import path (e.g. a `git worktree` of an earlier commit), alternately,
`--repeats` times each, and prints the mean seconds a pair of each and their ratio.

Default pairs: `--count` seeded inter-subject pairs of FAUST registrations from ../shared/data (written to a
temporary pairs file); without them, the bundled demo pair repeated. `--among N --data faust_r` instead draws
`--count` seeded ordered pairs of distinct shapes among N seeded FAUST_r shapes, so that every shape is in
several pairs (what a batch's shape cache is for).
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


def default_pairs(count: int, seed: int = 0) -> list[tuple[Path, Path]]:
    if not (FAUST / "tr_reg_000.ply").is_file():
        assets = ROOT / "src" / "ud2e" / "assets"
        return [(assets / "demo_source.ply", assets / "demo_target.ply")] * count
    rng, pairs = np.random.default_rng(seed), []
    while len(pairs) < count:
        a, b = (int(i) for i in rng.integers(0, 80, 2))
        if a // 10 != b // 10:
            pairs.append((FAUST / f"tr_reg_{a:03d}.ply", FAUST / f"tr_reg_{b:03d}.ply"))
    return pairs


def pairs_among(data: str, shapes: int, count: int, seed: int = 0) -> list[tuple[Path, Path]]:
    """`count` seeded ordered pairs of distinct shapes among `shapes` seeded shapes of FAUST or FAUST_r."""
    folder, name = ((FAUST, "tr_reg_{:03d}.ply") if data == "faust" else
                    (ROOT.parent / "shared" / "data" / "faust_r" / "train", "tr_reg_{:03d}.off"))
    rng = np.random.default_rng(seed)
    chosen = sorted(int(i) for i in rng.choice(80, size=shapes, replace=False))
    every = [(a, b) for a in chosen for b in chosen if a != b]
    picked = rng.choice(len(every), size=min(count, len(every)), replace=False)
    return [(folder / name.format(every[k][0]), folder / name.format(every[k][1])) for k in sorted(picked)]


def run(pairs_file: Path, out: Path, workers: int, threads: int, src: Path | None = None) -> float:
    command = [sys.executable, "-m", "ud2e", "match", "--pairs", str(pairs_file), "-o", str(out), "--no-picture",
               "--quiet", "--threads", str(threads), "--workers", str(workers)]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    if src is not None:
        env["PYTHONPATH"] = str(src)
    clock = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - clock


def compare(pairs_file: Path, count: int, tmp: Path, other: Path, workers: int, threads: int, repeats: int) -> None:
    """This checkout against `other` (a src folder), alternately, `repeats` times each."""
    seconds = {"this checkout": [], str(other): []}
    for k in range(repeats):
        seconds["this checkout"].append(run(pairs_file, tmp / f"this{k}", workers, threads, ROOT / "src"))
        seconds[str(other)].append(run(pairs_file, tmp / f"other{k}", workers, threads, other))
    print(f"`ud2e match --pairs` on {count} pairs, --workers {workers} --threads {threads}, {repeats} alternate runs "
          f"each; load average {os.getloadavg()[0]:.2f} at the end\n")
    print("| code | seconds per run | seconds a pair |\n|---|---|---|")
    for name, values in seconds.items():
        print(f"| {name} | {', '.join(f'{v:.1f}' for v in values)} | {np.mean(values) / count:.2f} |")
    print(f"\nratio this / other: {np.mean(seconds['this checkout']) / np.mean(seconds[str(other)]):.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=Path, default=None, help="a pairs file (default: seeded FAUST pairs)")
    parser.add_argument("--count", type=int, default=10)
    parser.add_argument("--among", type=int, default=None, metavar="N", help="pairs among N seeded shapes")
    parser.add_argument("--data", choices=("faust", "faust_r"), default="faust", help="with --among")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compare", type=Path, default=None, help="another checkout's src folder to time against")
    parser.add_argument("--repeats", type=int, default=2, help="with --compare: alternate runs of each")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pairs_file = args.pairs
        if pairs_file is None:
            pairs_file = tmp / "pairs.txt"
            pairs = (default_pairs(args.count) if args.among is None else
                     pairs_among(args.data, args.among, args.count))
            pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        count = sum(1 for line in pairs_file.read_text().splitlines() if line.strip() and not line.startswith("#"))
        if args.compare is not None:
            compare(pairs_file, count, tmp, args.compare, args.workers, args.threads, args.repeats)
            return
        rows = {(1, 1): run(pairs_file, tmp / "one", 1, 1),
                (1, args.threads): run(pairs_file, tmp / "threads", 1, args.threads),
                (args.workers, args.threads): run(pairs_file, tmp / "many", args.workers, args.threads)}
        folders = sorted(p.name for p in (tmp / "one").iterdir() if p.is_dir())
        same = all((tmp / "one" / f / "correspondence.txt").read_bytes() == (tmp / "many" / f / "correspondence.txt").read_bytes()
                   for f in folders)
    print(f"`ud2e match --pairs` on {count} pairs; load average {os.getloadavg()[0]:.2f} at the end\n")
    print("| workers | --threads | seconds | pairs / s | speed-up |")
    print("|---|---|---|---|---|")
    first = rows[(1, 1)]
    for (workers, threads), s in rows.items():
        print(f"| {workers} | {threads} | {s:.1f} | {count / s:.3f} | {first / s:.2f}x |")
    print(f"\ncorrespondence.txt identical (first and last row) in all {len(folders)} pair folders: "
          f"{'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
