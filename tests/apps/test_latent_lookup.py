"""Applications with a network that has the lookup stage: interpolation ends on the matches."""

import numpy as np
import torch
import trimesh

from ud2e import apps
from ud2e.config import GeometryConfig, ModelConfig
from ud2e.core.inference import predict_pair
from ud2e.nn.model import UD2ENet

TINY = ModelConfig(channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16,
                   extrinsic_hidden=(16, 8), decoder_channels=8, head_hidden=8, aligned_ei_ae=True, lookup=True)
GEOMETRY = GeometryConfig(decimate_to=300)


def lookup_model() -> UD2ENet:
    """Both decoders' last layers random, so the coarse prediction and the refinement both move things."""
    torch.manual_seed(0)
    model = UD2ENet(TINY).eval()
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for decoder in (model.decoder, model.refiner.decoder):
            for head in (decoder.rotation_head, decoder.translation_head):
                head[-1].weight.copy_(0.3 * torch.randn(head[-1].weight.shape, generator=generator))
    return model


def test_interpolation_reproduces_the_matches_at_both_ends():
    model = lookup_model()
    sphere = trimesh.creation.icosphere(subdivisions=2)
    capsule = trimesh.creation.capsule(height=1.5, radius=0.4, count=[12, 12])
    box = trimesh.creation.box(extents=(1.0, 0.5, 2.0)).subdivide().subdivide()
    source, t0, t1 = (apps.prepare_mesh(np.asarray(m.vertices), np.asarray(m.faces), GEOMETRY)
                      for m in (sphere, capsule, box))
    h0, h1 = apps.global_embedding(model, t0), apps.global_embedding(model, t1)
    frames = apps.interpolate(model, source, h0, h1, [0.0, 0.5, 1.0], centers=(t0.center, t1.center),
                              targets=(t0, t1))
    for frame, target in ((frames[0], t0), (frames[2], t1)):
        matched, _ = predict_pair(model, source, target)
        np.testing.assert_allclose(frame, matched, atol=1e-5)
    # Without the shapes only the coarse prediction is decoded, which is not the match.
    coarse = apps.interpolate(model, source, h0, h1, [0.0], centers=(t0.center, t1.center))[0]
    assert np.abs(coarse - predict_pair(model, source, t0)[0]).max() > 1e-3
    assert np.abs(frames[1] - frames[0]).max() > 1e-3
