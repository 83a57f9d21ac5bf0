"""Checkpoints: round trip under weights_only=True, atomic writes, clear errors for bad files, RNG states."""

import random

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import TINY_MODEL, assert_same_weights, tiny_config
from ud2e.core.checkpoint import (
    FORMAT,
    capture_rng,
    load_checkpoint,
    remove_stale_temporaries,
    restore_rng,
    save_checkpoint,
)
from ud2e.nn.model import UD2ENet


def model_and_optimizer():
    torch.manual_seed(0)
    model = UD2ENet(TINY_MODEL)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    for p in model.parameters():  # give Adam some state to save
        p.grad = torch.randn_like(p)
    optimizer.step()
    return model, optimizer


def write(tmp_path, name="checkpoint.pt", **extra):
    model, optimizer = model_and_optimizer()
    path = tmp_path / name
    tracker = {"phase": "chamfer", "best": float("inf"), "bad_checks": 2}
    save_checkpoint(path, model, optimizer, 17, tracker, tiny_config(), extra=extra or None)
    return path, model, optimizer


def test_round_trip(tmp_path):
    path, model, optimizer = write(tmp_path, progress={"window_steps": 3})
    state = load_checkpoint(path)
    assert state["format"] == FORMAT and state["step"] == 17
    assert state["tracker"] == {"phase": "chamfer", "best": float("inf"), "bad_checks": 2}
    assert state["config"] == tiny_config()
    assert state["progress"] == {"window_steps": 3}
    assert_same_weights(state["model"], model.state_dict())
    restored = torch.optim.Adam(UD2ENet(TINY_MODEL).parameters(), lr=1e-3)
    restored.load_state_dict(state["optimizer"])
    for a, b in zip(restored.state.values(), optimizer.state.values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])


def test_plain_weights_only_load_works(tmp_path):
    path, _, _ = write(tmp_path, rng=capture_rng())
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == FORMAT and isinstance(payload["config"], dict)


def test_write_is_atomic_when_saving_fails(tmp_path, monkeypatch):
    path, model, optimizer = write(tmp_path)
    before = path.read_bytes()

    def half_write(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", half_write)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, model, optimizer, 18, {"phase": "cycle", "best": 1.0, "bad_checks": 0}, tiny_config())
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_stale_temporaries_are_removed(tmp_path):
    path, _, _ = write(tmp_path)
    (tmp_path / ".checkpoint.pt.12345.tmp").write_bytes(b"killed mid-write")
    (tmp_path / ".other.pt.1.tmp").write_bytes(b"not ours")
    remove_stale_temporaries(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.pt.1.tmp", "checkpoint.pt"]


class Foreign:
    """A pickled class, which weights_only=True must refuse to build."""


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p, good: p.write_bytes(good[: len(good) // 2]), "corrupt or not a torch file"),
        (lambda p, good: p.write_bytes(good[:100]), "corrupt or not a torch file"),
        (lambda p, good: p.write_bytes(np.random.default_rng(0).bytes(5000)), "corrupt or not a torch file"),
        (lambda p, good: p.write_bytes(b""), "corrupt or not a torch file"),
        (lambda p, good: torch.save({"model": {"w": torch.zeros(2)}}, p), "not a ud2e checkpoint"),
        (lambda p, good: torch.save(torch.zeros(3), p), "not a ud2e checkpoint"),
        (lambda p, good: torch.save({"format": "other-v9"}, p), "format 'other-v9'"),
        (lambda p, good: torch.save({"format": FORMAT, "step": 1}, p), "lacks model, optimizer, tracker, config"),
        (lambda p, good: torch.save({"format": FORMAT, "obj": Foreign()}, p), "corrupt or not a torch file"),
    ],
    ids=["half", "head", "random", "empty", "no-format", "tensor", "other-format", "missing-keys", "pickled-class"],
)
def test_bad_files_are_clear_value_errors(tmp_path, make, match):
    good, _, _ = write(tmp_path, name="good.pt")
    bad = tmp_path / "bad.pt"
    make(bad, good.read_bytes())
    with pytest.raises(ValueError, match=match) as info:
        load_checkpoint(bad)
    assert str(bad) in str(info.value) and "\n" not in str(info.value)


def test_unreadable_config_and_missing_file(tmp_path):
    path, model, _ = write(tmp_path)
    payload = torch.load(path, weights_only=True)
    payload["config"]["train"]["nonsense"] = 1
    torch.save(payload, path)
    with pytest.raises(ValueError, match="unreadable config: unknown TrainConfig option 'nonsense'"):
        load_checkpoint(path)
    with pytest.raises(ValueError, match="does not exist"):
        load_checkpoint(tmp_path / "absent.pt")


def test_rng_states_round_trip_through_a_checkpoint(tmp_path):
    torch.manual_seed(3)
    np.random.seed(4)
    random.seed(5)
    state = capture_rng()
    expected = (torch.rand(4), np.random.rand(3), [random.random() for _ in range(3)])
    path, _, _ = write(tmp_path, rng=state)
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    restore_rng(load_checkpoint(path)["rng"])
    got = (torch.rand(4), np.random.rand(3), [random.random() for _ in range(3)])
    assert torch.equal(got[0], expected[0]) and np.array_equal(got[1], expected[1]) and got[2] == expected[2]


def test_state_dict_order_and_dtypes_survive(tmp_path):
    model, optimizer = model_and_optimizer()
    model.decoder.double()  # a float64 part and a float16 part: a silent cast to float32 would show
    model.global_encoder.half()
    save_checkpoint(tmp_path / "mixed.pt", model, optimizer, 3, {}, tiny_config())
    state = load_checkpoint(tmp_path / "mixed.pt")["model"]
    expected = model.state_dict()
    assert list(state) == list(expected)
    dtypes = {v.dtype for v in state.values()}
    assert {torch.float16, torch.float32, torch.float64} <= dtypes
    for key, value in expected.items():
        assert state[key].dtype == value.dtype and torch.equal(state[key], value), key
    fresh = UD2ENet(TINY_MODEL)
    fresh.decoder.double()
    fresh.global_encoder.half()
    fresh.load_state_dict(state, strict=True)  # the loaded state fits a freshly built network as it is
    assert_same_weights(fresh.state_dict(), expected)
