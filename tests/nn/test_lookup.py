"""Tests for ud2e.nn.lookup and the lookup stage of UD2ENet."""

import dataclasses

import pytest
import torch

from tests.synthetic_pairs import TINY_MODEL
from ud2e.config import GeometryConfig
from ud2e.core.prepare import prepare_batch
from ud2e.nn.lookup import attend_target
from ud2e.nn.model import UD2ENet

LOOKUP = dataclasses.replace(TINY_MODEL, lookup=True)


def blob_inputs(seed, stretch=(1.0, 0.7, 0.5)):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2)
    gen = torch.Generator().manual_seed(seed)
    verts = torch.tensor(mesh.vertices, dtype=torch.float32) * torch.tensor(stretch)
    verts = verts + 0.02 * torch.randn(verts.shape, generator=gen)
    return prepare_batch([(verts.numpy(), mesh.faces)], GeometryConfig(decimate_to=1000, levels=4),
                         generator=gen, network_prepare=UD2ENet.prepare).inputs


def test_attention_stays_inside_each_pair():
    logits = torch.zeros(3, 4)
    weights = attend_target(logits, torch.tensor([0, 0, 1]), torch.tensor([0, 1, 1, 1]))
    torch.testing.assert_close(weights, torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [0, 1 / 3, 1 / 3, 1 / 3]]))


def test_at_initialization_the_refinement_is_the_identity_on_the_coarse_prediction():
    torch.manual_seed(0)
    model = UD2ENet(LOOKUP)
    with torch.no_grad():
        for head in (model.decoder.rotation_head[-1], model.decoder.translation_head[-1]):
            head.weight.copy_(0.1 * torch.randn(head.weight.shape))
        out = model(blob_inputs(0), blob_inputs(1))
    assert out.coarse_st is not None and out.coarse_ts is not None
    torch.testing.assert_close(out.transforms_st.trans, out.coarse_st.trans)
    torch.testing.assert_close(out.transforms_st.rot, out.coarse_st.rot)
    assert out.transforms_st.trans.abs().max() > 1e-3  # the coarse prediction itself moves


def test_the_refinement_reads_the_target_and_decoding_a_global_feature_alone_gives_the_coarse_prediction():
    torch.manual_seed(0)
    model = UD2ENet(LOOKUP).eval()
    with torch.no_grad():
        for head in (model.refiner.decoder.rotation_head[-1], model.refiner.decoder.translation_head[-1]):
            head.weight.copy_(0.1 * torch.randn(head.weight.shape))
        src, tgt, other = (model.encode(blob_inputs(s)) for s in (0, 1, 2))
        a = model.decode(src, None, tgt)
        b = model.decode(src, tgt.global_feat, other)  # same h_t, another shape to look at
        coarse = model.decode(src, tgt.global_feat)
    assert not torch.allclose(a.transforms.trans, b.transforms.trans)
    torch.testing.assert_close(a.coarse.trans, b.coarse.trans)
    assert coarse.coarse is None
    torch.testing.assert_close(coarse.transforms.trans, a.coarse.trans)


def test_the_lookup_stage_needs_the_ei_ae():
    with pytest.raises(ValueError, match="needs variant 'full'"):
        UD2ENet(dataclasses.replace(LOOKUP, variant="ge"))
