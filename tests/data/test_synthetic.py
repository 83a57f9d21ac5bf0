"""Tests of ud2e.data.synth_store and ud2e.data.synthetic: generation, resume, settings checks, reader."""

import json
from pathlib import Path

import numpy as np
import pytest

from ud2e.data import body_model, hard_poses
from ud2e.data.synth_store import generate_dataset
from ud2e.data.synthetic import (
    HARD_SHARE,
    SyntheticHumans,
    draws_hard_pose,
    pose_bodies,
    sample_record,
    sample_seed,
)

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
        ({"n": 2, "poses": "weird"}, "poses must be one of"),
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


# Records computed before hard poses were added: a standard dataset's index regenerates exactly.
KNOWN_RECORD_5_0 = {
    "index": 0,
    "seed": 12631478326263854183,
    "phenotypes": {
        "gender": 0.5730779060675665,
        "age": 0.8138123489021661,
        "muscle": 0.5485343158191436,
        "weight": 0.7115668240063748,
        "height": 0.2866113794503002,
        "proportions": 0.7543670400613262,
    },
    "sex": "female",
    "pose_mode": "random",
}


def test_standard_records_are_unchanged():
    assert sample_record(5, 0) == KNOWN_RECORD_5_0
    assert sample_record(5, 0, "standard") == KNOWN_RECORD_5_0
    assert [sample_record(5, i)["seed"] for i in (1, 2)] == [17996766564426832300, 4160164373342109173]
    assert sample_record(5, 2)["sex"] == "male" and "pose_kind" not in sample_record(5, 2)


def test_pose_sets_choose_the_hard_samples():
    seeds = [sample_seed(9, i) for i in range(400)]
    assert not any(draws_hard_pose(s, "standard") for s in seeds)
    assert all(draws_hard_pose(s, "hard") for s in seeds)
    mixed = [draws_hard_pose(s, "mixed") for s in seeds]
    assert mixed == [draws_hard_pose(s, "mixed") for s in seeds]  # seeded
    assert abs(np.mean(mixed) - HARD_SHARE) < 0.06
    for i in range(12):
        standard, chosen = sample_record(9, i), sample_record(9, i, "mixed")
        assert chosen["phenotypes"] == standard["phenotypes"]  # the shape draws are the sample's own
        if mixed[i]:
            assert chosen["pose_mode"] == "hard" and chosen["pose_kind"] in hard_poses.HARD_KINDS
        else:
            assert chosen == standard
    hard = sample_record(9, 0, "hard")
    assert hard["pose_mode"] == "hard" and hard["pose_kind"] in hard_poses.HARD_KINDS
    with pytest.raises(ValueError, match="poses must be one of"):
        draws_hard_pose(seeds[0], "odd")


def test_hard_dataset_generates_resumes_and_refuses_other_pose_sets(tmp_path):
    root = tmp_path / "hard"
    generate_dataset(root, 6, seed=3, workers=1, resolution="small", shard_size=3, poses="hard", progress=False)
    data = SyntheticHumans(root)
    assert data.pose_set == "hard" and data.settings["poses"] == "hard"
    assert all(r["pose_mode"] == "hard" and r["pose_kind"] in hard_poses.HARD_KINDS for r in data.samples)
    assert data.samples[4] == sample_record(3, 4, "hard")
    body = body_model.load_body_model("small")
    expected, _ = pose_bodies(body, [data.samples[4]["seed"]], [True])
    np.testing.assert_array_equal(data[4].verts, expected[0])
    standard, _ = pose_bodies(body, [data.samples[4]["seed"]])
    assert np.abs(standard[0] - expected[0]).max() > 0.05  # a hard pose, not the standard one

    (root / "shards" / "shard_00001.npz").unlink()
    again = generate_dataset(root, 6, seed=3, workers=1, resolution="small", shard_size=3, poses="hard", progress=False)
    assert again["generated_shards"] == 1
    np.testing.assert_array_equal(SyntheticHumans(root)[4].verts, expected[0])
    for other in ("standard", "mixed"):
        with pytest.raises(ValueError, match=f"poses: existing 'hard' vs requested '{other}'"):
            generate_dataset(root, 6, seed=3, resolution="small", shard_size=3, poses=other, progress=False)
    with pytest.raises(ValueError, match="pose flags"):
        pose_bodies(body, [1, 2], [True])


def test_mixed_dataset_records_match_the_choice(tmp_path):
    root = tmp_path / "mixed"
    generate_dataset(root, 8, seed=11, workers=1, resolution="small", shard_size=8, poses="mixed", progress=False)
    data = SyntheticHumans(root)
    for i, record in enumerate(data.samples):
        assert (record["pose_mode"] == "hard") == draws_hard_pose(record["seed"], "mixed")
        assert record == sample_record(11, i, "mixed")


def test_an_index_from_before_pose_sets_resumes_as_standard(tmp_path):
    root = tmp_path / "old"
    generate_dataset(root, 4, seed=2, workers=1, resolution="small", shard_size=2, progress=False)
    before = _shard_bytes(root)
    index = json.loads((root / "index.json").read_text())
    del index["settings"]["poses"]  # as written before hard poses existed
    (root / "index.json").write_text(json.dumps(index) + "\n")
    (root / "shards" / "shard_00001.npz").unlink()
    summary = generate_dataset(root, 4, seed=2, workers=1, resolution="small", shard_size=2, progress=False)
    assert summary["generated_shards"] == 1 and _shard_bytes(root) == before
    assert SyntheticHumans(root).pose_set == "standard"
    with pytest.raises(ValueError, match="poses: existing 'standard' vs requested 'hard'"):
        generate_dataset(root, 4, seed=2, resolution="small", shard_size=2, poses="hard", progress=False)
