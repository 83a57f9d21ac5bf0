"""benchmarks/throughput.py reads pairs per hour off a log.csv as `ud2e train` writes it."""

import pytest

from benchmarks.throughput import pairs_per_hour


def _log(path, rows):
    path.write_text("\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return path


def test_pairs_column_between_first_and_last_row(tmp_path):
    # 2 ranks x 4 pairs a step: the pairs column counts 8 a step; 80 pairs in 36 s is 8000 an hour
    log = _log(tmp_path / "log.csv", [("step", "pairs", "phase", "time_s"), (10, 80, "cycle", 4.0),
                                      (15, 120, "cycle", 20.0), (20, 160, "cycle", 40.0)])
    assert pairs_per_hour(log) == (pytest.approx(8000.0), 80)


def test_old_logs_count_one_pair_a_step(tmp_path):
    log = _log(tmp_path / "log.csv", [("step", "phase", "time_s"), (10, "cycle", 2.0), (30, "cycle", 12.0)])
    assert pairs_per_hour(log) == (pytest.approx(7200.0), 20)


def test_one_row_is_too_few(tmp_path):
    with pytest.raises(RuntimeError, match="run more steps"):
        pairs_per_hour(_log(tmp_path / "log.csv", [("step", "phase", "time_s"), (10, "cycle", 2.0)]))
