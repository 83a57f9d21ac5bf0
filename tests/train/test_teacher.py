"""The teacher cache of self-training: pairs, ud2e match's maps both ways, resume after a kill, the filter."""

import json
import shutil
import subprocess
import sys
from typing import NamedTuple

import numpy as np
import pytest

from ud2e.train.teacher import (SHARD_DIR, TeacherCache, TeacherFilter, TeacherSettings, generate_teacher,
                                select_pairs, shard_name, teach_pair)

SETTINGS = TeacherSettings(pairs=12, seed=3, spectral_k=16, spectral_samples=150, shard_size=5)


@pytest.fixture(scope="module")
def cache(tmp_path_factory, folder, checkpoint):
    out = tmp_path_factory.mktemp("teacher") / "cache"
    summary = generate_teacher(out, checkpoint, f"folder:{folder[0]}", 4, SETTINGS, progress=False)
    assert summary["pairs"] == 12 and summary["shards"] == 3 and summary["generated_shards"] == 3
    return out


def test_pairs_are_distinct_ordered_pairs_of_distinct_shapes():
    pairs = select_pairs(10, 60, seed=1)
    assert pairs.shape == (60, 2) and np.all(pairs[:, 0] != pairs[:, 1])
    assert len({tuple(p) for p in pairs}) == 60 and pairs.min() >= 0 and pairs.max() < 10
    np.testing.assert_array_equal(pairs, select_pairs(10, 60, seed=1))
    assert not np.array_equal(pairs, select_pairs(10, 60, seed=2))
    assert len({tuple(p) for p in select_pairs(4, 12, seed=0)}) == 12  # every ordered pair
    with pytest.raises(ValueError, match="13 pairs asked of 4 shapes"):
        select_pairs(4, 13, seed=0)


def test_the_maps_of_a_renumbered_copy_recover_the_renumbering(cache, folder):
    """The route from a body onto its renumbered copy, read back from the cache: vertex k of the copy is
    vertex perm[k] of the body, both ways round, and the round trip confirms it."""
    _, perm = folder
    goals = TeacherCache(cache, TeacherFilter(min_orientation=-1.0))
    forward = goals.goals(0, 1)  # body -> copy: vertex i of the body is vertex inverse[i] of the copy
    assert np.mean(perm[forward.forward] == np.arange(len(perm))) > 0.95
    assert np.mean(forward.backward == perm) > 0.95
    assert forward.forward_weight.mean() > 0.95
    reverse = goals.goals(1, 0)
    assert np.mean(reverse.forward == perm) > 0.95


def test_a_pair_read_the_other_way_round_swaps_its_maps(cache):
    goals = TeacherCache(cache, TeacherFilter(min_orientation=-1.0))
    index = json.loads((cache / "index.json").read_text())
    s, t = index["pairs"][0]
    there, back = goals.goals(s, t), goals.goals(t, s)
    for a, b in zip(there.swapped(), back):
        np.testing.assert_array_equal(a, b)
    assert goals.goals(0, 0) is None  # never cached: no goals


def test_the_filter_keeps_only_trusted_goals(cache):
    loose = TeacherCache(cache, TeacherFilter(cycle_tolerance=10.0, min_orientation=-1.0))
    assert len(loose.pairs) == 12  # every ordered pair of the 4 shapes was cached (each stored both ways)
    assert loose.goals(2, 3).forward_weight.min() == 1.0
    # two different poses: some round trips do not come back exactly, and a zero tolerance drops those
    strict = TeacherCache(cache, TeacherFilter(cycle_tolerance=0.0, min_orientation=-1.0)).goals(2, 3)
    assert 0.0 < strict.forward_weight.mean() < 1.0
    assert set(np.unique(strict.forward_weight)) == {0.0, 1.0}
    scores = sorted(entry[4] for entry in loose._maps.values())
    middle = TeacherCache(cache, TeacherFilter(min_orientation=scores[len(scores) // 2]))
    assert 0 < len(middle.pairs) < 12  # the orientation test drops whole pairs
    with pytest.raises(ValueError, match="no teacher pair passes the filter"):
        TeacherCache(cache, TeacherFilter(min_orientation=1.5))


def test_a_killed_run_resumes_with_only_the_missing_shard(cache, folder, checkpoint):
    shard = cache / SHARD_DIR / shard_name(1)
    with np.load(shard) as data:
        before = {k: data[k] for k in data.files if k != "seconds"}
    other = (cache / SHARD_DIR / shard_name(0)).stat().st_mtime_ns
    shard.unlink()
    (cache / SHARD_DIR / ".teacher_00002.npz.123.tmp").write_bytes(b"half")  # what a kill leaves
    with pytest.raises(ValueError, match="shard teacher_00001.npz is missing"):
        TeacherCache(cache)
    summary = generate_teacher(cache, checkpoint, f"folder:{folder[0]}", 4, SETTINGS, progress=False)
    assert summary["generated_shards"] == 1
    with np.load(shard) as data:  # the same settings make the same maps (all but the timings)
        assert set(data.files) - {"seconds"} == set(before)
        for key, value in before.items():
            np.testing.assert_array_equal(data[key], value)
    assert (cache / SHARD_DIR / shard_name(0)).stat().st_mtime_ns == other
    assert not list((cache / SHARD_DIR).glob(".*.tmp"))


def test_other_settings_are_refused(cache, folder, checkpoint):
    changed = TeacherSettings(pairs=12, seed=4, spectral_k=16, spectral_samples=150, shard_size=5)
    with pytest.raises(ValueError, match="other settings.*seed"):
        generate_teacher(cache, checkpoint, f"folder:{folder[0]}", 4, changed, progress=False)


def test_settings_are_checked():
    with pytest.raises(ValueError, match="spectral_samples"):
        TeacherSettings(spectral_k=100, spectral_samples=50)
    with pytest.raises(ValueError, match="pairs must be an integer >= 1"):
        TeacherSettings(pairs=0)


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, folder):
    out = subprocess.run([sys.executable, "-m", "ud2e", "teach", "--data", f"folder:{folder[0]}", "--out",
                          str(tmp_path / "c"), "--pairs", "0"], capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "--pairs must be an integer >= 1" in out.stderr


# --- the teacher is ud2e match ----------------------------------------------------------------------------------

def test_the_cached_maps_are_those_of_ud2e_match(cache, folder, checkpoint):
    """The first cached pair against `Matcher.match` on the same training meshes, with the options the teacher
    names (--frame given, metres, the pair's seed, the settings' ZoomOut): the same maps both ways, the same
    orientation score and map gap, the round trips of those maps (as stored: int16 maps, float16 distances)."""
    from ud2e.core.checkpoint import load_model
    from ud2e.data.spec import open_dataset
    from ud2e.match.matcher import Matcher
    from ud2e.match.options import MatchOptions
    from ud2e.train.pair_stream import training_mesh
    from ud2e.train.teacher import read_pairs

    model, config = load_model(checkpoint)
    dataset = open_dataset(f"folder:{folder[0]}")
    first = next(read_pairs(cache))
    src, tgt = (training_mesh(dataset[i], config.geometry) for i in first.pair)
    options = MatchOptions(picture=False, units="m", frame="given", seed=SETTINGS.seed * 1_000_003 + 0,
                           spectral_k=SETTINGS.spectral_k, spectral_samples=SETTINGS.spectral_samples)
    result = Matcher(model, config).match(src, tgt, options)
    np.testing.assert_array_equal(first.forward, result.correspondence)
    np.testing.assert_array_equal(first.backward, result.target_to_source)
    assert result.report["fit"]["map_gap_after"] > 0  # the route ran and refitted: both values are its own
    assert first.orientation == pytest.approx(result.report["spectral"]["orientation_score"], abs=1e-6)
    assert first.map_gap == pytest.approx(result.report["fit"]["map_gap_after"], rel=1e-6)
    s_verts, t_verts = np.asarray(src[0], np.float64), np.asarray(tgt[0], np.float64)
    forward, backward = result.correspondence, result.target_to_source
    np.testing.assert_allclose(first.forward_cycle, np.linalg.norm(s_verts - s_verts[backward[forward]], axis=1),
                               atol=1e-3)
    np.testing.assert_allclose(first.backward_cycle, np.linalg.norm(t_verts - t_verts[forward[backward]], axis=1),
                               atol=1e-3)


class _Result(NamedTuple):
    correspondence: np.ndarray
    target_to_source: np.ndarray
    report: dict


class _NoRoute:
    """A matcher whose route found no eigenbasis: the network's maps, a report without "spectral" or "fit"."""

    def __init__(self, sizes):
        self.sizes, self.options = sizes, []

    def match(self, source, target, options):
        self.options.append(options)
        return _Result(np.zeros(self.sizes[0], np.int64), np.zeros(self.sizes[1], np.int64), {"warnings": []})


def test_a_pair_without_a_route_has_no_score_and_no_gap():
    src = (np.random.default_rng(0).normal(size=(5, 3)), np.array([[0, 1, 2]]))
    tgt = (np.random.default_rng(1).normal(size=(4, 3)), np.array([[0, 1, 2]]))
    matcher = _NoRoute((5, 4))
    made = teach_pair(matcher, src, tgt, SETTINGS, seed=11)
    assert np.isnan(made["orientation"]) and np.isnan(made["map_gap"])
    assert made["forward"].shape == (5,) and made["backward_cycle"].shape == (4,)
    (options,) = matcher.options  # what the teacher asks of ud2e match
    assert (options.frame, options.units, options.seed, options.picture) == ("given", "m", 11, False)
    assert (options.spectral_k, options.spectral_samples) == (SETTINGS.spectral_k, SETTINGS.spectral_samples)
    with pytest.raises(ValueError, match="vertex counts"):
        teach_pair(_NoRoute((4, 4)), src, tgt, SETTINGS, seed=11)


def test_the_route_settings_are_ud2e_matchs_defaults(monkeypatch, cache, folder, checkpoint):
    """No literal K in the teacher: its settings follow `ud2e.core.route`'s defaults, as `ud2e match`'s do, and a
    cache made under other defaults is refused on resume."""
    from ud2e.core import route
    from ud2e.match.options import MatchOptions
    from ud2e.train.rounds import RoundPlan

    defaults = MatchOptions()
    assert (TeacherSettings().spectral_k, TeacherSettings().spectral_samples) == (defaults.spectral_k,
                                                                                 defaults.spectral_samples)
    monkeypatch.setattr(route, "DEFAULT_SPECTRAL_K", 16)
    monkeypatch.setattr(route, "DEFAULT_SPECTRAL_SAMPLES", 150)
    assert (TeacherSettings().spectral_k, TeacherSettings().spectral_samples) == (16, 150)
    assert (RoundPlan().spectral_k, RoundPlan().spectral_samples) == (16, 150)
    spec = f"folder:{folder[0]}"
    same = TeacherSettings(pairs=12, seed=3, shard_size=5)  # the fixture's settings, by default now
    assert generate_teacher(cache, checkpoint, spec, 4, same, progress=False)["generated_shards"] == 0
    monkeypatch.setattr(route, "DEFAULT_SPECTRAL_K", 18)
    with pytest.raises(ValueError, match="other settings.*spectral_k: existing 16 vs requested 18"):
        generate_teacher(cache, checkpoint, spec, 4, TeacherSettings(pairs=12, seed=3, shard_size=5),
                         progress=False)


def test_a_cache_of_the_former_format_is_refused(cache, tmp_path, folder, checkpoint):
    """A version-1 cache (the route alone, the former orientation score) is neither read nor resumed."""
    old = tmp_path / "old"
    shutil.copytree(cache, old)
    index = json.loads((old / "index.json").read_text())
    (old / "index.json").write_text(json.dumps({**index, "format_version": 1}))
    with pytest.raises(ValueError, match="format version 1 .*refine_route.*make the cache again"):
        TeacherCache(old)
    with pytest.raises(ValueError, match="format version 1"):
        TeacherCache([cache, old])  # never mixed with a new one's maps
    with pytest.raises(ValueError, match="format version 1"):
        generate_teacher(old, checkpoint, f"folder:{folder[0]}", 4, SETTINGS, progress=False)


# --- the filter ---------------------------------------------------------------------------------------------------

def test_the_filter_defaults_are_the_configs_and_the_routes_doubt(monkeypatch):
    from ud2e.config import TrainConfig
    from ud2e.core import route

    assert TeacherFilter() == TeacherFilter.from_train(TrainConfig())
    assert TeacherFilter().cycle_tolerance == TrainConfig().teacher_cycle_tolerance
    assert TeacherFilter().min_orientation == route.ORIENTATION_DOUBT  # the maps ud2e match would not doubt
    assert TeacherFilter.from_train(TrainConfig(teacher_min_orientation=-1.0)).min_orientation == -1.0
    monkeypatch.setattr(route, "ORIENTATION_DOUBT", 0.7)
    assert TeacherFilter().min_orientation == 0.7


def test_the_filter_settings_are_checked():
    from ud2e.config import TrainConfig, config_from_dict, config_to_dict

    with pytest.raises(ValueError, match="cycle_tolerance must be a finite number >= 0"):
        TeacherFilter(cycle_tolerance=-0.01)
    with pytest.raises(ValueError, match="min_orientation must be finite"):
        TeacherFilter(min_orientation=float("nan"))
    with pytest.raises(ValueError, match="teacher_min_orientation must be a finite number or null"):
        TrainConfig(teacher_min_orientation=float("inf"))
    data = json.loads(json.dumps(config_to_dict(config_from_dict({}))))  # as a config file holds it
    assert data["train"]["teacher_min_orientation"] is None
    assert config_from_dict(data).train.teacher_min_orientation is None
    data["train"]["teacher_min_orientation"] = 0.5
    assert config_from_dict(data).train.teacher_min_orientation == 0.5
    data["train"]["teacher_min_orientation"] = json.loads("-Infinity")
    with pytest.raises(ValueError, match="teacher_min_orientation must be a finite number or null, got -inf"):
        config_from_dict(data)
