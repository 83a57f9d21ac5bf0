"""Evidence that training learns: a short run on posed bodies beats the identity on Chamfer and on C_De.

Two gait poses of one synthetic person (the shipped 2757-vertex body model, decimated to 500 vertices for
the network), a small network, a few hundred steps on one thread. Errors are measured at full resolution on
every ordered training pair against the ground truth (one shared topology), next to the identity baseline
(the undeformed source, centred on the target) and next to the untrained network, which must fail.

The network is evaluated in eval mode, as inference runs it (and as ud2e.train.validation does). This needs
BatchNorm without running statistics (ud2e.nn.edge_conv.batch_norm): with running averages over meshes, the
eval-mode predictions of a one-pair-per-step run were worse than the identity (C_De 0.12 m against 0.07 m
here, while the same weights with per-mesh statistics reached 0.008 m).
"""

import itertools

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import ShapeList, body_shapes, deformed_source, tiny_config
from ud2e.config import ModelConfig
from ud2e.core.checkpoint import load_checkpoint
from ud2e.core.inference import prepare_shape
from ud2e.core.metrics import chamfer_error, deformation_error
from ud2e.nn.model import UD2ENet
from ud2e.train.loop import train
from ud2e.train.validation import ValidationSet, validate

pytestmark = pytest.mark.slow

# Two poses at half the sampled joint angles: with three or more, or wider poses, a few hundred steps of
# a network this small lower Chamfer but only reach 0.55-0.95 x the identity's C_De (legs matched to the
# wrong leg), too close to the threshold for a robust test; this pair reaches about 0.1 x.
POSES, STEPS, SEED, AMPLITUDE = 2, 300, 0, 0.5
SMALL = ModelConfig(channels=(16, 16, 32, 32), global_dim=64, canonical_dim=10, intrinsic_hidden=32,
                    extrinsic_hidden=(32, 32), decoder_channels=32, head_hidden=32)
CONFIG = tiny_config(model=SMALL, steps=STEPS, val_every=50, checkpoint_every=STEPS, log_every=25,
                     cycle_min_steps=STEPS // 4, cycle_patience=3, cycle_max_fraction=0.5)


@pytest.fixture(scope="module")
def shapes():
    return body_shapes(POSES, mode="gait", seed=SEED, decimate_to=500, amplitude=AMPLITUDE)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, shapes):
    out = tmp_path_factory.mktemp("learn")
    torch.set_num_threads(1)
    train(CONFIG, ShapeList(shapes), out, progress=False)
    model = UD2ENet(SMALL)
    model.load_state_dict(load_checkpoint(out / "checkpoint.pt")["model"])
    return model


@pytest.fixture(scope="module")
def pairs(shapes):
    gen = torch.Generator().manual_seed(0)
    prepared = [prepare_shape(s.verts, s.faces, CONFIG.geometry, network_prepare=UD2ENet.prepare, generator=gen,
                              decimation=s.decimated) for s in shapes]
    return list(itertools.permutations(prepared, 2))


@torch.no_grad()
def errors(model: UD2ENet | None, pairs) -> tuple[float, float]:
    """Mean full-resolution (Chamfer R_Ch, C_De) over the pairs; model None: the identity baseline."""
    if model is not None:
        model.eval()
    chamfers, c_des = [], []
    for src, tgt in pairs:
        deformed = deformed_source(model, src, tgt)
        every = np.arange(len(src.verts))  # one topology: vertex k of every body is the same body point
        chamfers.append(chamfer_error(deformed, tgt.verts))
        c_des.append(deformation_error(deformed, tgt.verts, every, every))
    return float(np.mean(chamfers)), float(np.mean(c_des))


def test_training_beats_the_identity(trained, pairs):
    chamfer_0, c_de_0 = errors(None, pairs)
    chamfer, c_de = errors(trained, pairs)
    print(f"identity R_Ch {chamfer_0:.4f} C_De {c_de_0:.4f} | trained R_Ch {chamfer:.4f} C_De {c_de:.4f} (m)")
    assert c_de_0 > 0.03  # the poses differ enough for the test to mean something
    assert chamfer < 0.7 * chamfer_0
    assert c_de < 0.7 * c_de_0


def test_an_untrained_network_fails_the_same_test(pairs):
    torch.manual_seed(0)
    chamfer_0, c_de_0 = errors(None, pairs)
    chamfer, c_de = errors(UD2ENet(SMALL), pairs)
    assert chamfer == pytest.approx(chamfer_0, rel=1e-4) and c_de == pytest.approx(c_de_0, rel=1e-4)
    assert not (chamfer < 0.7 * chamfer_0 and c_de < 0.7 * c_de_0)


def test_the_validation_metric_sees_it_too(trained, shapes):
    val = ValidationSet.build(ShapeList(shapes), CONFIG.with_train(val_pairs=2), seed=3)
    metrics = validate(trained, val)
    assert metrics["c_de"] < 0.7 * metrics["identity_c_de"]
