"""Training throughput of `ud2e train` as a user runs it, against an earlier commit, in one run.

Each row runs the real command (data loading and preparation included) for `--steps` steps on the same
synthetic data, from a fresh run directory, and reads the pairs per hour off its log.csv (the time between the
first and the last logged step, so start-up is left out). The baseline rows run the code of `--baseline-ref`
(a git worktree, imported through PYTHONPATH) with the same interpreter and packages.

    .venv/bin/python benchmarks/throughput.py --data runs/synth6k --baseline-ref de682cd --steps 80

Rows (each `ud2e train --config cpu`): the baseline with its defaults and with --threads 1; this tree with its
defaults and with the settings given by `--variant` (extra `ud2e train` arguments, repeatable).
"""

from __future__ import annotations

import argparse
import csv
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def pairs_per_hour(log: Path) -> tuple[float, int]:
    """Pairs per hour between the first and the last row of a log.csv (its "pairs" column, all ranks
    together, where it has one; one pair per step before it had)."""
    rows = list(csv.DictReader(log.open()))
    if len(rows) < 2:
        raise RuntimeError(f"{log} has {len(rows)} rows; run more steps")
    count = "pairs" if "pairs" in rows[0] else "step"
    pairs = int(rows[-1][count]) - int(rows[0][count])
    seconds = float(rows[-1]["time_s"]) - float(rows[0]["time_s"])
    return 3600.0 * pairs / seconds, pairs


def run(label: str, src: Path, args: list[str], data: str, steps: int, work: Path) -> dict:
    out = work / label.replace(" ", "_").replace("/", "_")
    env = {**os.environ, "PYTHONPATH": str(src)}
    check = subprocess.run([sys.executable, "-c", "import ud2e; print(ud2e.__file__)"], env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    if not check.startswith(str(src)):
        raise RuntimeError(f"{label}: imported {check}, not the code under {src}")
    command = [sys.executable, "-m", "ud2e", "train", "--config", "cpu", "--data", data, "--out", str(out),
               "--steps", str(steps), "--quiet", *args]
    proc = subprocess.run(command, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{label} failed: {proc.stderr.strip().splitlines()[-1:]}")
    rate, counted = pairs_per_hour(out / "log.csv")
    return {"label": label, "args": " ".join(args) or "(defaults)", "pairs_per_hour": rate, "pairs": counted}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a synth directory (ud2e synth)")
    parser.add_argument("--baseline-ref", default="de682cd", help="git commit to compare against (default de682cd)")
    parser.add_argument("--steps", type=int, default=80, help="steps per row (default 80; log rows every 10)")
    parser.add_argument("--variant", action="append", default=[],
                        help="extra `ud2e train` arguments for one more row of this tree, e.g. '--threads 1'")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        baseline = work / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(baseline), args.baseline_ref],
                       check=True, capture_output=True)
        try:
            rows = [
                run(f"{args.baseline_ref} defaults", baseline / "src", [], args.data, args.steps, work),
                run(f"{args.baseline_ref} 1 thread", baseline / "src", ["--threads", "1"], args.data, args.steps, work),
                run("this tree defaults", ROOT / "src", [], args.data, args.steps, work),
            ]
            for k, extra in enumerate(args.variant):
                rows.append(run(f"this tree variant {k}", ROOT / "src", shlex.split(extra), args.data, args.steps, work))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(baseline)], check=False,
                           capture_output=True)
    base = rows[0]["pairs_per_hour"]
    print(f"ud2e train --config cpu, {args.steps} steps per row, data {args.data}\n")
    print("| code | arguments | pairs / hour | x baseline defaults |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['label']} | {r['args']} | {r['pairs_per_hour']:,.0f} | {r['pairs_per_hour'] / base:.2f} |")


if __name__ == "__main__":
    main()
