"""The files a training run logs to: `log.csv` (one row per `log_every` steps), `validation.jsonl` and
TensorBoard events under `tb/` (`ud2e.train.loop`), trimmed to a checkpoint's step on resume.

Shapes: none (rows of named scalars).
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ud2e.core.objective import TERMS

LOG_COLUMNS = ("step", "pairs", "phase", "time_s", *TERMS, "total")
LOGGED = (*TERMS, "total")  # the logged terms, in the order every rank sends them


def read_rows(path: Path) -> list[dict[str, str]]:
    """Complete rows of a CSV log (a row cut short by a kill has missing fields and is dropped)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames or []
    good = []
    for row in rows:
        for column in LOG_COLUMNS:  # a log written before a term existed: that term read 0 then
            if column not in header and None not in row:
                row[column] = "0"
        if None in row or any(row.get(c) in (None, "") for c in LOG_COLUMNS):
            continue
        try:
            int(row["step"])
        except ValueError:
            continue
        good.append(row)
    return good


def trim_logs(out: Path, step: int) -> None:
    """Drop log rows past the checkpoint, so that after a resume every step is logged exactly once."""
    log = out / "log.csv"
    if log.exists():
        rows = [r for r in read_rows(log) if int(r["step"]) <= step]
        tmp = log.with_name(".log.csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, log)
    val = out / "validation.jsonl"
    if val.exists():
        kept = []
        for line in val.read_text().splitlines():
            try:
                if json.loads(line)["step"] <= step:
                    kept.append(line + "\n")
            except (json.JSONDecodeError, KeyError, TypeError):
                continue
        tmp = val.with_name(".validation.jsonl.tmp")
        tmp.write_text("".join(kept))
        os.replace(tmp, val)


@dataclass
class RunLog:
    """Rank 0's outputs of the steps: log.csv, TensorBoard and the progress bar (all None on other ranks)."""

    log_file: Any = None
    writer: csv.DictWriter | None = None
    tb: Any = None
    bar: Any = None

    def open(self, out: Path, start: int, steps: int, progress: bool, *, rank: int = 0) -> None:
        """Rank 0: the logs trimmed to the checkpoint's step and opened to append (what opened before an error
        is still closed by `close`)."""
        if rank != 0:
            return
        trim_logs(out, start)
        new_log = not (out / "log.csv").exists()
        self.log_file = (out / "log.csv").open("a", newline="")
        self.writer = csv.DictWriter(self.log_file, fieldnames=LOG_COLUMNS)
        if new_log:
            self.writer.writeheader()
        from torch.utils.tensorboard import SummaryWriter

        self.tb = SummaryWriter(str(out / "tb"), purge_step=start)
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=steps, initial=start, desc="train", unit="step", dynamic_ncols=True)

    def close(self) -> None:
        for handle in (self.bar, self.log_file, self.tb):
            if handle is not None:
                handle.close()
