"""benchmarks/geometry.py says only what it measured about scaling."""

import pytest

from benchmarks.geometry import scaling_note


@pytest.mark.parametrize(
    "large_ms, says",
    [(100.0, "x10 the vertices took x10.0 the time (about linear)"),
     (230.0, "x10 the vertices took x23.0 the time (super-linear: 2.3 times the time per vertex at the larger size)"),
     (40.0, "x10 the vertices took x4.0 the time (sub-linear: 0.40 times the time per vertex at the larger size)")],
    ids=["linear", "super-linear", "sub-linear"],
)
def test_scaling_note_follows_the_measurement(large_ms, says):
    assert scaling_note(10.0, large_ms, 10) == says
