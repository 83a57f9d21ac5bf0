"""Tests for ud2e.data.curriculum and the PairStream curriculum: near pairs first, then uniform pairs."""

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import body_dataset
from ud2e.config import GeometryConfig
from ud2e.data.curriculum import PairCurriculum, distance_field_descriptor, nearest_shapes
from ud2e.train.pair_stream import PairStream


def test_descriptor_is_the_distance_from_the_probes_to_the_nearest_vertex():
    verts = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = distance_field_descriptor(verts)
    from ud2e.data.curriculum import _PROBES

    centred = verts - verts.mean(0)
    expected = np.min(np.linalg.norm(_PROBES[:, None] - centred[None], axis=2), axis=1)
    np.testing.assert_allclose(d, expected, rtol=1e-6)
    np.testing.assert_allclose(distance_field_descriptor(verts + 5.0), d, rtol=1e-6)  # centred


def test_nearest_shapes_match_a_naive_sort():
    rng = np.random.default_rng(0)
    desc = rng.standard_normal((40, 7))
    got = nearest_shapes(desc, 5)
    for i in range(40):
        dist = np.linalg.norm(desc - desc[i], axis=1)
        dist[i] = np.inf
        np.testing.assert_array_equal(got[i], np.argsort(dist, kind="stable")[:5])
    with pytest.raises(ValueError, match=r"k must be in \[1, 39\]"):
        nearest_shapes(desc, 40)


def test_candidates_grow_from_start_to_all():
    curriculum = PairCurriculum(np.zeros((10, 512), dtype=np.int64), start=8, until=1000)
    counts = [curriculum.candidates(i) for i in (0, 250, 500, 999, 1000, 5000)]
    assert counts[0] == 8 and counts[1] < counts[2] < counts[3] <= 512 and counts[4:] == [0, 0]
    assert curriculum.candidates(500) == pytest.approx(8 * 64**0.5, abs=1)
    with pytest.raises(ValueError, match="start must be"):
        PairCurriculum(np.zeros((10, 4), dtype=np.int64), start=5, until=10)


def test_the_stream_draws_near_pairs_first_and_is_unchanged_after():
    data = body_dataset(8, mode="random", seed=3, decimate_to=300)
    geometry = GeometryConfig(decimate_to=300)
    plain = PairStream(data, geometry, seed=4)
    near = PairStream(data, geometry, seed=4, near_pairs=(1, 100))
    neighbours = near.curriculum.neighbours
    for i in range(20):
        s, t = near.pair(i)
        if near.curriculum.candidates(i) == 1:
            assert t == neighbours[s, 0]  # the nearest shape
    assert all(near.pair(i) == plain.pair(i) for i in range(100, 130))
    # The nearest shape is nearer in Chamfer than a typical other shape.
    from ud2e.core.metrics import chamfer_error

    chamfer = lambda a, b: chamfer_error(near.mesh(int(a))[0], near.mesh(int(b))[0])  # noqa: E731
    nearest = np.mean([chamfer(s, neighbours[s, 0]) for s in range(8)])
    typical = np.mean([chamfer(s, t) for s in range(8) for t in range(8) if t != s])
    assert nearest < 0.8 * typical


def test_yaw_waits_for_the_warm_up():
    data = body_dataset(4, decimate_to=300)
    stream = PairStream(data, GeometryConfig(decimate_to=300), yaw_deg=90.0, yaw_after=10)
    assert all(stream.yaw(i) == 0.0 for i in range(10)) and any(stream.yaw(i) != 0.0 for i in range(10, 20))


def test_self_pairs_take_the_source_as_target_at_the_given_rate():
    data = body_dataset(4, decimate_to=300)
    stream = PairStream(data, GeometryConfig(decimate_to=300), self_pairs=0.25)
    same = [s == t for s, t in (stream.pair(i) for i in range(400))]
    assert 0.18 < np.mean(same) < 0.32
    s, t = stream[next(i for i, flag in enumerate(same) if flag)]
    assert torch.equal(s.verts, t.verts) and not torch.equal(s.hierarchy.clusters[0], t.hierarchy.clusters[0])
    with pytest.raises(ValueError, match="self_pairs must be in"):
        PairStream(data, GeometryConfig(decimate_to=300), self_pairs=1.5)
