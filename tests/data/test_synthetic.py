"""Tests of ud2e.data.synth_store and ud2e.data.synthetic: generation, resume, settings checks, reader."""

from pathlib import Path

import numpy as np
import pytest

from ud2e.data.synth_store import generate_dataset
from ud2e.data.synthetic import SyntheticHumans, sample_record

N, SHARD = 10, 5


def _shard_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / "shards").glob("shard_*.npz"))}


@pytest.fixture(scope="module")
def two_worker_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "two"
    summary = generate_dataset(root, N, seed=3, workers=2, resolution="small", shard_size=SHARD, preview=True, progress=False)
    return root, summary


def test_generated_dataset_reads_back(two_worker_set):
    root, summary = two_worker_set
    assert summary["shards"] == 2 and summary["generated_shards"] == 2 and summary["n"] == N
    assert sorted(_shard_bytes(root)) == ["shard_00000.npz", "shard_00001.npz"]
    assert (root / "preview.png").stat().st_size > 10_000
    data = SyntheticHumans(root)
    assert len(data) == N and data.name == "synth:two" and data.subject(4) == 4
    for i in (0, 4, 5, 9, -1):
        shape = data[i]
        assert shape.verts.shape == (2757, 3) and shape.verts.dtype == np.float32
        assert shape.faces.shape == (5510, 3)
        np.testing.assert_array_equal(shape.gt_index, np.arange(2757))
        assert 1.4 < float(data.sample_arrays(i)["stature"]) < 2.1
    assert data[0].name == "synth_000000" and not np.allclose(data[0].verts, data[1].verts)
    assert data.samples[7] == sample_record(3, 7)  # any sample regenerates from (seed, i) alone
    with pytest.raises(IndexError):
        data[N]


def test_one_worker_and_resume_give_the_same_bytes(two_worker_set, tmp_path):
    root, _ = two_worker_set
    one = tmp_path / "one"
    generate_dataset(one, N, seed=3, workers=1, resolution="small", shard_size=SHARD, progress=False)
    assert _shard_bytes(one) == _shard_bytes(root)
    before = _shard_bytes(one)
    (one / "shards" / "shard_00001.npz").unlink()
    (one / "shards" / ".shard_00001.npz.123.tmp").write_bytes(b"half a shard")  # left by a killed worker
    summary = generate_dataset(one, N, seed=3, workers=1, resolution="small", shard_size=SHARD, progress=False)
    assert summary["generated_shards"] == 1
    assert _shard_bytes(one) == before
    assert not list((one / "shards").glob(".*.tmp"))
    again = generate_dataset(one, N, seed=3, workers=1, resolution="small", shard_size=SHARD, progress=False)
    assert again["generated_shards"] == 0


def test_mismatched_settings_are_refused(two_worker_set, tmp_path):
    root, _ = two_worker_set
    with pytest.raises(ValueError, match="seed: existing 3 vs requested 4"):
        generate_dataset(root, N, seed=4, resolution="small", shard_size=SHARD, progress=False)
    with pytest.raises(ValueError, match="n: existing 10 vs requested 11"):
        generate_dataset(root, 11, seed=3, resolution="small", shard_size=SHARD, progress=False)
    with pytest.raises(ValueError, match="resolution"):
        generate_dataset(root, N, seed=3, resolution="full", shard_size=SHARD, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty and has no index.json"):
        generate_dataset(other, N, resolution="small", progress=False)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n": 0}, "n must be a positive"),
        ({"n": -3}, "n must be a positive"),
        ({"n": 2, "seed": -1}, "seed must be"),
        ({"n": 2, "workers": 0}, "workers must be"),
        ({"n": 2, "resolution": "huge"}, "resolution must be"),
        ({"n": 2, "shard_size": 0}, "shard_size must be"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        generate_dataset(tmp_path / "x", progress=False, **kwargs)


def test_reader_reports_missing_shards(tmp_path):
    root = tmp_path / "part"
    generate_dataset(root, 4, resolution="small", shard_size=2, workers=1, progress=False)
    (root / "shards" / "shard_00001.npz").unlink()
    with pytest.raises(ValueError, match="1 of 2 shards are missing"):
        SyntheticHumans(root)
    with pytest.raises(ValueError, match="index.json is missing"):
        SyntheticHumans(tmp_path)


def _full_model_cached() -> bool:
    from anny.paths import get_anny_cache_path

    return any(get_anny_cache_path().glob("**/build_compact_model_data_*.safetensors"))


@pytest.mark.slow
@pytest.mark.skipif(not _full_model_cached(), reason="anny's full model is not built here (no build in tests)")
def test_full_resolution_decimated_per_sample(tmp_path):
    root = tmp_path / "full"
    generate_dataset(root, 2, seed=1, resolution="full", shard_size=2, workers=1, progress=False)
    data = SyntheticHumans(root)
    a, b = data[0], data[1]
    assert abs(len(a.verts) - 2757) <= 5 and a.gt_index.shape == (13348,)
    assert not np.array_equal(a.faces, b.faces) or not np.allclose(a.verts, b.verts)
    full = data.full_resolution(0)
    assert full.verts.shape == (13348, 3)
    np.testing.assert_array_equal(full.decimated.vertex_map, a.gt_index)
    gap = np.linalg.norm(full.verts - a.verts[a.gt_index], axis=1)
    assert gap.mean() < 0.02  # a full-resolution vertex lies near the decimated vertex it collapsed into
