"""Run configurations: presets, JSON round trip, partial files, bad keys and values, parameter counts."""

import dataclasses
import json

import pytest

from ud2e.config import (
    PRESETS,
    GeometryConfig,
    LossWeights,
    ModelConfig,
    RunConfig,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    load_config,
    save_config,
)
from ud2e.nn.model import UD2ENet, count_parameters


def test_paper_weights_schedule_and_optimizer():
    config = PRESETS["paper"]
    losses = config.losses
    paper = (losses.chamfer, losses.cycle, losses.edge, losses.laplacian, losses.arap, losses.mmd, losses.mmd_beta)
    assert paper == (1.0, 1.0, 0.005, 0.005, 0.005, 0.008, 0.01)
    assert not losses.uses_spectral and not config.model.lookup  # nothing beyond the paper is on
    assert config.train.lr == 1e-3
    assert config.model.variant == "full" and len(config.model.channels) == config.geometry.levels == 4
    assert config.geometry.decimate_to == 2757


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_frozen_and_named(name):
    config = PRESETS[name]
    assert config.name == name and load_config(name) is config
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.train.steps = 1  # type: ignore[misc]


@pytest.mark.parametrize("name, expected, tolerance", [("paper", 3.26e6, 0.05), ("cpu", 0.436e6, 0.05)])
def test_preset_parameter_counts(name, expected, tolerance):
    count = count_parameters(UD2ENet(PRESETS[name].model))
    print(f"{name} preset: {count:,} parameters")
    assert abs(count - expected) / expected < tolerance


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_round_trip_through_a_file(tmp_path, name):
    path = tmp_path / "config.json"
    save_config(PRESETS[name], path)
    assert load_config(path) == PRESETS[name]
    assert config_from_dict(json.loads(path.read_text())) == PRESETS[name]
    assert not list(tmp_path.glob(".*.tmp"))


def test_round_trip_of_a_changed_config(tmp_path):
    config = RunConfig(
        name="custom",
        model=ModelConfig(channels=(4, 5, 6), global_dim=7, variant="ge"),
        geometry=GeometryConfig(decimate_to=321, levels=3, assignment="knn", knn_anchors=5),
        losses=LossWeights(cycle=0.0, mmd=0.0, mmd_beta=0.5),
        train=TrainConfig(steps=12, lr=3e-4, workers=0, seed=9),
    )
    save_config(config, tmp_path / "c.json")
    loaded = load_config(tmp_path / "c.json")
    assert loaded == config and isinstance(loaded.model.channels, tuple)


def test_partial_file_overrides_only_its_keys(tmp_path):
    path = tmp_path / "partial.json"
    path.write_text(json.dumps({"name": "cpu", "train": {"steps": 77, "lr": 1}, "losses": {"mmd": 0}}))
    config = load_config(path)
    cpu = PRESETS["cpu"]
    assert config.train == dataclasses.replace(cpu.train, steps=77, lr=1.0)
    assert config.losses == dataclasses.replace(cpu.losses, mmd=0.0)
    assert config.model == cpu.model and config.geometry == cpu.geometry
    assert isinstance(config.train.lr, float)


def test_partial_file_without_name_starts_from_paper(tmp_path):
    path = tmp_path / "partial.json"
    path.write_text(json.dumps({"geometry": {"decimate_to": 1000}}))
    config = load_config(path)
    assert config.geometry.decimate_to == 1000 and config.model == PRESETS["paper"].model


@pytest.mark.parametrize(
    "content, match",
    [
        ({"train": {"stpes": 5}}, "unknown TrainConfig option 'stpes'"),
        ({"colour": "red"}, "unknown RunConfig option 'colour'"),
        ({"model": {"variant": "big"}}, "variant must be one of"),
        ({"train": {"lr_schedule": "step"}}, "lr_schedule must be one of"),
        ({"train": {"lr": 1e-3, "lr_final": 2e-3}}, "lr_final must be in"),
        ({"train": {"yaw_deg": 270}}, "yaw_deg must be in"),
        ({"train": {"steps": "many"}}, "steps must be an integer"),
        ({"train": {"steps": 0}}, "steps must be an integer >= 1"),
        ({"losses": {"edge": -1}}, "edge must be a finite number >= 0"),
        ({"model": {"channels": [8, 8]}}, "channels has 2 levels but geometry.levels is 4"),
        ({"train": 5}, "TrainConfig must be a JSON object"),
    ],
)
def test_bad_files_raise_value_error(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ValueError, match=match):
        load_config(path)


def test_unknown_preset_and_broken_json(tmp_path):
    with pytest.raises(ValueError, match="neither a preset"):
        load_config("huge")
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_config(tmp_path / "broken.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="must hold a JSON object"):
        load_config(tmp_path / "list.json")


def test_with_train_and_replace_copy():
    config = PRESETS["cpu"]
    shorter = config.with_train(steps=10)
    assert shorter.train.steps == 10 and config.train.steps != 10
    assert shorter.replace(losses=LossWeights(mmd=0.0)).losses.mmd == 0.0
    with pytest.raises(ValueError, match="workers"):
        config.with_train(workers=-1)


def test_dict_round_trip_keeps_every_field():
    data = config_to_dict(PRESETS["paper"])
    assert set(data) == {"name", "model", "geometry", "losses", "train"}
    assert set(data["losses"]) == {f.name for f in dataclasses.fields(LossWeights)}
    assert config_from_dict(data) == PRESETS["paper"]
