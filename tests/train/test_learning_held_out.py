"""Learning that generalizes: a short run on some poses of a body matches poses of it that it never saw.

Eight gait poses of one synthetic person at half the sampled joint angles (the shipped 2757-vertex body
model, decimated to 500 vertices for the network): the run trains on the first six; every ordered pair that
involves one of the last two is held out, so no held-out pair was ever a training pair and two of them
consist of unseen shapes only. A user needs a trained network to do clearly better than leaving the source
where it is on such pairs, so the bar is C_De at most 0.8 x the identity's, on the held-out pairs only.
"""

import itertools

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import ShapeList, body_shapes, deformed_source, tiny_config
from ud2e.config import ModelConfig
from ud2e.core.checkpoint import load_checkpoint
from ud2e.core.inference import prepare_shape
from ud2e.core.metrics import deformation_error
from ud2e.nn.model import UD2ENet
from ud2e.train.loop import train

pytestmark = pytest.mark.slow

POSES, TRAINED, STEPS, AMPLITUDE = 8, 6, 400, 0.5
SMALL = ModelConfig(channels=(16, 16, 32, 32), global_dim=64, canonical_dim=10, intrinsic_hidden=32,
                    extrinsic_hidden=(32, 32), decoder_channels=32, head_hidden=32, aligned_ei_ae=True,
                    lookup=True)
CONFIG = tiny_config(model=SMALL, steps=STEPS, val_every=STEPS, checkpoint_every=STEPS, log_every=50,
                     cycle_min_steps=STEPS, cycle_patience=3, cycle_max_fraction=1.0)


@pytest.fixture(scope="module")
def shapes():
    return body_shapes(POSES, mode="gait", seed=1, decimate_to=500, amplitude=AMPLITUDE)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, shapes):
    out = tmp_path_factory.mktemp("held_out")
    torch.set_num_threads(1)
    torch.manual_seed(0)
    train(CONFIG, ShapeList(shapes[:TRAINED]), out, progress=False)
    model = UD2ENet(SMALL)
    model.load_state_dict(load_checkpoint(out / "checkpoint.pt")["model"])
    return model.eval()


@torch.no_grad()
def held_out_c_de(model: UD2ENet | None, shapes) -> float:
    """Mean full-resolution C_De over the ordered pairs that involve an unseen pose; None: the identity."""
    gen = torch.Generator().manual_seed(0)
    prepared = [prepare_shape(s.verts, s.faces, CONFIG.geometry, network_prepare=UD2ENet.prepare, generator=gen,
                              decimation=s.decimated) for s in shapes]
    errors = []
    for i, j in itertools.permutations(range(len(shapes)), 2):
        if max(i, j) < TRAINED:
            continue  # a training pair
        src, tgt = prepared[i], prepared[j]
        deformed = deformed_source(model, src, tgt)
        every = np.arange(len(src.verts))  # one topology: vertex k of every body is the same body point
        errors.append(deformation_error(deformed, tgt.verts, every, every))
    return float(np.mean(errors))


def test_held_out_poses_are_matched_clearly_better_than_the_identity(trained, shapes):
    identity = held_out_c_de(None, shapes)
    c_de = held_out_c_de(trained, shapes)
    print(f"held-out pairs: identity C_De {identity:.4f} m, trained {c_de:.4f} m ({c_de / identity:.2f} x)")
    assert identity > 0.03  # the poses differ enough for the test to mean something
    assert c_de < 0.8 * identity
