"""The training pair stream: pure function of (seed, rank, i), rank shards, yaw augmentation."""

import math

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import body_dataset
from ud2e.config import GeometryConfig
from ud2e.train.pair_stream import PairStream, yaw_rotation

GEOMETRY = GeometryConfig(decimate_to=400)


@pytest.fixture(scope="module")
def data():
    return body_dataset(6)


def test_items_are_a_pure_function_of_the_pair_number(data):
    a, b = PairStream(data, GEOMETRY, seed=3), PairStream(data, GEOMETRY, seed=3)
    for i in (0, 7, 123):
        (s1, t1), (s2, t2) = a[i], b[i]
        assert torch.equal(s1.verts, s2.verts) and torch.equal(t1.verts, t2.verts)
        assert torch.equal(s1.hierarchy.clusters[0], s2.hierarchy.clusters[0])
        src, tgt = a.pair(i)
        assert src != tgt
    assert [a.pair(i) for i in range(20)] != [PairStream(data, GEOMETRY, seed=4).pair(i) for i in range(20)]


def test_ranks_interleave_one_shared_stream(data):
    # Rank r's pair i is pair i * W + r of the one-process stream: W ranks together read what one process
    # reading W pairs per step would (hierarchies included).
    one = PairStream(data, GEOMETRY, seed=7)
    ranks = [PairStream(data, GEOMETRY, seed=7, rank=r, world_size=2) for r in range(2)]
    for i in range(10):
        for r, stream in enumerate(ranks):
            assert stream.pair(i) == one.pair(2 * i + r) and stream.yaw(i) == one.yaw(2 * i + r)
    (s0, _), (s1, _) = ranks[1][3], one[7]
    assert torch.equal(s0.hierarchy.clusters[0], s1.hierarchy.clusters[0])


def test_yaw_rotation_is_a_rotation_about_y():
    r = yaw_rotation(math.pi / 2)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 1.0, 0.0])


def test_yaw_augmentation_turns_only_the_target_within_range(data):
    plain, turned = PairStream(data, GEOMETRY, seed=1), PairStream(data, GEOMETRY, seed=1, yaw_deg=90.0)
    angles = [turned.yaw(i) for i in range(200)]
    assert max(abs(a) for a in angles) <= math.pi / 2 and np.std(angles) > 0.7  # uniform on +-90 deg: 0.91
    assert all(plain.yaw(i) == 0.0 for i in range(10))
    for i in range(3):
        (s0, t0), (s1, t1) = plain[i], turned[i]
        assert torch.equal(s0.verts, s1.verts)
        expected = t0.verts.double() @ torch.as_tensor(yaw_rotation(turned.yaw(i))).T
        torch.testing.assert_close(t1.verts.double(), expected, atol=1e-5, rtol=0)
        # the hierarchy depends on the shape only through rotation-invariant edge lengths
        assert torch.equal(t0.hierarchy.clusters[0], t1.hierarchy.clusters[0])


def test_bad_yaw_is_refused(data):
    with pytest.raises(ValueError, match="yaw_deg must be in"):
        PairStream(data, GEOMETRY, yaw_deg=-1.0)


def test_spectral_items_carry_the_basis_at_their_samples_and_nothing_else_changes(data):
    plain, spectral = PairStream(data, GEOMETRY, seed=2), PairStream(data, GEOMETRY, seed=2, spectral=True)
    for i in range(2):
        (s0, t0), (s1, t1) = plain[i], spectral[i]
        assert s0.spectral is None and len(s1.spectral) == 1
        assert torch.equal(s0.verts, s1.verts) and torch.equal(t0.hierarchy.clusters[0], t1.hierarchy.clusters[0])
        samples = s1.spectral[0]
        basis = spectral.basis(spectral.pair(i)[0])
        assert samples.index.shape == (GEOMETRY.spectral_samples,) and int(samples.index.max()) < len(s1.verts)
        np.testing.assert_array_equal(samples.evecs.numpy(), basis.evecs[samples.index.numpy()])
        torch.testing.assert_close(samples.pinv @ samples.evecs, torch.eye(GEOMETRY.spectral_k), atol=1e-4, rtol=0)


def test_batched_items_pack_the_same_pairs(data):
    single, packed = PairStream(data, GEOMETRY, seed=5), PairStream(data, GEOMETRY, seed=5, batch_pairs=3)
    src, tgt = packed[1]
    assert src.num_graphs == tgt.num_graphs == 3
    for b, k in enumerate(range(3, 6)):
        s, t = single.pair(k)
        torch.testing.assert_close(src.verts[src.batch == b], torch.as_tensor(single.mesh(s)[0]))
        torch.testing.assert_close(tgt.verts[tgt.batch == b], torch.as_tensor(single.mesh(t)[0]))
    with pytest.raises(ValueError, match="batch_pairs must be >= 1"):
        PairStream(data, GEOMETRY, batch_pairs=0)
