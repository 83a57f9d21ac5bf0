"""UD2ENet end to end on small real hierarchies: shapes, identity at start, gradients, variants, pairing."""

import dataclasses
import inspect
from pathlib import Path

import pytest
import torch
import trimesh

from ud2e.config import PRESETS, ModelConfig
from ud2e.deform.rotation import IDENTITY_6D
from ud2e.mesh.graph import batch_graphs, mesh_edge_index
from ud2e.mesh.hierarchy import build_hierarchy
from ud2e.nn.deformation_decoder import DeformationDecoder
from ud2e.nn.edge_conv import neighbor_table
from ud2e.nn.model import GraphInputs, UD2ENet, count_parameters

# Widths that put the networks at the paper's 3.26M parameters and at ~0.35M (see the report to the lead).
PAPER = dataclasses.replace(PRESETS["paper"].model, decoder_channels=128, head_hidden=128)
CPU = dataclasses.replace(PRESETS["cpu"].model, decoder_channels=64)
TINY = ModelConfig(channels=(8, 12, 16, 16), global_dim=24, canonical_dim=4, intrinsic_hidden=16,
                   extrinsic_hidden=(16, 16), decoder_channels=12, head_hidden=8)


def sphere(subdivisions: int, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts = torch.as_tensor(mesh.vertices, dtype=torch.float32) * torch.tensor([1.0, scale, 1.0])
    return verts, mesh_edge_index(torch.as_tensor(mesh.faces, dtype=torch.long), len(verts))


def inputs(*meshes: tuple[int, float], seed: int = 0, levels: int = 4) -> GraphInputs:
    verts, edge_index, batch = batch_graphs(*zip(*(sphere(s, k) for s, k in meshes)))
    generator = torch.Generator().manual_seed(seed)
    hier = build_hierarchy(verts, edge_index, levels=levels, batch=batch, generator=generator)
    return UD2ENet.prepare(hier)


def num_nodes(graph: GraphInputs) -> int:
    return graph.graph_batch.shape[0]


def scalar_loss(out) -> torch.Tensor:
    terms = [out.transforms_st.rot, out.transforms_st.trans, out.feats_s, out.feats_t, out.global_s, out.global_t]
    terms += [out.transforms_ts.rot, out.transforms_ts.trans]
    terms += [t for t in (out.synth_t, out.synth_s, out.canonical_s, out.canonical_t) if t is not None]
    generator = torch.Generator().manual_seed(0)
    return sum((t * torch.randn(t.shape, generator=generator)).sum() for t in terms)


@pytest.mark.parametrize("config", [PAPER, CPU, PRESETS["paper"].model, PRESETS["cpu"].model],
                         ids=["paper-proposed", "cpu-proposed", "paper-preset", "cpu-preset"])
def test_output_shapes(config):
    torch.manual_seed(0)
    src, tgt = inputs((2, 1.0)), inputs((2, 0.7), seed=1)
    out = UD2ENet(config)(src, tgt)
    c, d, e = config.channels[-1], config.global_dim, config.canonical_dim
    n_s, n_t = num_nodes(src), num_nodes(tgt)
    assert out.transforms_st.rot.shape == (n_s, 3, 3) and out.transforms_st.trans.shape == (n_s, 3)
    assert out.transforms_ts.rot.shape == (n_t, 3, 3) and out.transforms_ts.trans.shape == (n_t, 3)
    assert out.feats_s.shape == (n_s, c) and out.feats_t.shape == (n_t, c)
    assert out.global_s.shape == (1, d) and out.global_t.shape == (1, d)
    assert out.synth_t.shape == (n_s, c) and out.synth_s.shape == (n_t, c)
    assert out.canonical_s.shape == (n_s, e) and out.canonical_t.shape == (n_t, e)


def test_parameter_counts():
    assert abs(count_parameters(UD2ENet(PAPER)) - 3.26e6) / 3.26e6 < 0.01
    paper_layers = UD2ENet(dataclasses.replace(CPU, lookup=False))
    assert 0.3e6 < count_parameters(paper_layers) < 0.4e6
    assert CPU.lookup and 0.4e6 < count_parameters(UD2ENet(CPU)) < 0.45e6  # the lookup stage: about 0.1M
    frozen = UD2ENet(TINY)
    frozen.decoder.requires_grad_(False)
    assert count_parameters(frozen) == count_parameters(UD2ENet(TINY)) - count_parameters(UD2ENet(TINY).decoder)


@pytest.mark.parametrize("train", [True, False])
def test_identity_at_initialization(train):
    torch.manual_seed(0)
    model = UD2ENet(TINY).train(train)
    out = model(inputs((2, 1.0)), inputs((1, 0.5), seed=3))
    for transforms in (out.transforms_st, out.transforms_ts):
        assert torch.equal(transforms.rot, torch.eye(3).expand_as(transforms.rot))
        assert torch.equal(transforms.trans, torch.zeros_like(transforms.trans))


def test_decoder_heads_reset_to_identity_codes():
    decoder = DeformationDecoder(10, 6, 4)
    assert torch.equal(decoder.rotation_head[-1].bias, torch.tensor(IDENTITY_6D))
    assert not decoder.rotation_head[-1].weight.any() and not decoder.translation_head[-1].weight.any()


@pytest.mark.parametrize("variant", ["full", "ge"])
def test_gradient_reaches_every_parameter(variant):
    torch.manual_seed(0)
    model = UD2ENet(dataclasses.replace(TINY, variant=variant)).train()
    src, tgt = inputs((2, 1.0), (1, 1.3)), inputs((1, 0.8), (2, 0.6), seed=2)
    scalar_loss(model(src, tgt)).backward()
    for name, param in model.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
    # Away from the zero-initialized head outputs, every parameter gets a non-zero gradient.
    with torch.no_grad():
        for head in (model.decoder.rotation_head, model.decoder.translation_head):
            head[-1].weight.normal_(0.0, 0.1)
    model.zero_grad()
    scalar_loss(model(src, tgt)).backward()
    for name, param in model.named_parameters():
        assert param.grad.abs().sum() > 0, name


def test_ge_variant_has_no_ei_autoencoder():
    torch.manual_seed(0)
    config = dataclasses.replace(TINY, variant="ge")
    model = UD2ENet(config)
    assert model.ei_ae is None
    assert not any(name.startswith("ei_ae") for name, _ in model.named_parameters())
    assert model.decoder.block.conv1.in_channels == config.channels[-1] + config.global_dim
    out = model(inputs((2, 1.0)), inputs((2, 0.5), seed=1))
    assert out.synth_t is None and out.synth_s is None and out.canonical_s is None and out.canonical_t is None
    assert out.transforms_st.rot.shape[1:] == (3, 3)
    with pytest.raises(ValueError, match="'ge' variant has no EI-AE"):
        model.canonical(model.encode(inputs((1, 1.0))))


def test_canonical_dim_3():
    model = UD2ENet(dataclasses.replace(TINY, canonical_dim=3))
    src = inputs((2, 1.0))
    out = model(src, inputs((1, 1.0)))
    assert out.canonical_s.shape == (num_nodes(src), 3)


def test_pairs_of_different_sizes_in_one_batch():
    """Source mesh i is decoded against target mesh i only, whatever the sizes on each side."""
    torch.manual_seed(0)
    model = UD2ENet(TINY).eval()
    with torch.no_grad():  # leave the identity start so that the transforms depend on the targets
        for head in (model.decoder.rotation_head, model.decoder.translation_head):
            head[-1].weight.normal_(0.0, 0.1)
    src = inputs((2, 1.0), (1, 1.0))
    tgt = inputs((1, 0.5), (3, 0.8), seed=1)
    second_target = torch.arange(tgt.feats.shape[0]) >= 42  # icosphere(1) has 42 vertices
    tgt_changed = tgt._replace(feats=tgt.feats + second_target[:, None] * torch.tensor([0.3, -0.2, 0.1]))
    out = model(src, tgt)
    assert out.transforms_st.rot.shape[0] == num_nodes(src) != num_nodes(tgt)
    assert out.transforms_ts.trans.shape[0] == num_nodes(tgt) and out.synth_s.shape[0] == num_nodes(tgt)
    assert out.global_t.shape[0] == 2 and torch.equal(out.batch_s, src.graph_batch)
    changed = model(src, tgt_changed)
    first = src.graph_batch == 0
    torch.testing.assert_close(out.transforms_st.trans[first], changed.transforms_st.trans[first])
    assert not torch.allclose(out.transforms_st.trans[~first], changed.transforms_st.trans[~first])


def test_one_direction_and_decode():
    torch.manual_seed(0)
    model = UD2ENet(TINY).eval()
    src, tgt = inputs((2, 1.0)), inputs((1, 1.0))
    out = model(src, tgt, both_directions=False)
    assert out.transforms_ts is None and out.synth_s is None
    enc_s, enc_t = model.encode(src), model.encode(tgt)
    direct = model.decode(enc_s, None, enc_t)
    torch.testing.assert_close(direct.synth, out.synth_t)
    torch.testing.assert_close(direct.canonical, out.canonical_s)
    with pytest.raises(ValueError, match="1 source meshes need as many targets, got 2"):
        model.decode(enc_s, torch.zeros(2, TINY.global_dim))
    with pytest.raises(ValueError, match="source batch has 1 meshes, target batch 2"):
        model(src, inputs((1, 1.0), (1, 1.0)))


def test_siamese_encoder_runs_once_per_side():
    model = UD2ENet(TINY)
    calls = []
    model.mesh_encoder.register_forward_hook(lambda *args: calls.append(1))
    model(inputs((2, 1.0)), inputs((1, 1.0)))
    assert len(calls) == 2


def test_eval_mode_is_deterministic():
    torch.manual_seed(0)
    model = UD2ENet(TINY).eval()
    src, tgt = inputs((2, 1.0)), inputs((2, 0.5), seed=1)
    a, b = model(src, tgt), model(src, tgt)
    for x, y in zip(a, b):
        if isinstance(x, tuple):
            for xx, yy in zip(x, y):
                assert torch.equal(xx, yy)
        elif x is not None:
            assert torch.equal(x, y)


def test_prepare_tables():
    verts, edge_index = sphere(2)
    hier = build_hierarchy(verts.double(), edge_index, generator=torch.Generator().manual_seed(0))
    graph = UD2ENet.prepare(hier)
    assert graph.feats.dtype == torch.float32 and torch.equal(graph.feats, verts)
    assert len(graph.neighbors) == 4 and len(graph.members) == 3
    for level, table in zip(hier.levels, graph.neighbors):
        assert torch.equal(table, neighbor_table(level.edge_index, level.verts.shape[0]))
    for l, table in enumerate(graph.members):
        assert table.shape[0] == hier.levels[l + 1].verts.shape[0]
        assert torch.equal(hier.clusters[l][table], torch.arange(table.shape[0])[:, None].expand_as(table))
    assert graph.num_graphs == 1 and graph.graph_members.shape == (1, hier.graph.verts.shape[0])
    moved = graph.to("cpu")
    assert isinstance(moved, GraphInputs) and all(torch.equal(a, b) for a, b in zip(moved.neighbors, graph.neighbors))
    with pytest.raises(ValueError, match=r"feats must be \(162, C\), got \(5, 3\)"):
        inspect.unwrap(UD2ENet.prepare)(hier, torch.zeros(5, 3))


def test_rejects_bad_configs_and_inputs():
    unknown = ModelConfig()
    object.__setattr__(unknown, "variant", "global")  # as from an unchecked caller; the annotation stops it here
    with pytest.raises(ValueError, match="variant must be one of .* got 'global'"):
        UD2ENet(unknown)
    with pytest.raises(ValueError, match="4 levels; got 3 neighbour tables and 2 member tables"):
        UD2ENet(TINY).encode(inputs((1, 1.0), levels=3))
    with pytest.raises(ValueError, match="3 channels"):
        UD2ENet(TINY).encode(inputs((1, 1.0))._replace(feats=torch.zeros(42, 4)))


def test_runs_on_another_device_without_code_changes():
    """Everything the model creates follows its inputs and parameters (checked on the meta device)."""
    model = UD2ENet(TINY).to("meta")
    out = model(inputs((2, 1.0)).to("meta"), inputs((1, 1.0)).to("meta"))
    assert out.transforms_st.rot.device.type == "meta" and out.canonical_t.device.type == "meta"
    assert all(name.endswith(("running_mean", "running_var", "num_batches_tracked")) for name, _ in
               model.named_buffers())
    source = "".join(p.read_text() for p in (Path(__file__).parents[2] / "src/ud2e/nn").glob("*.py"))
    assert ".cuda(" not in source and '"cuda"' not in source


def test_training_and_inference_compute_the_same_function():
    """Normalization uses the batch's own statistics in both modes, so eval() changes nothing."""
    torch.manual_seed(3)
    model = UD2ENet(TINY)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    src, tgt = inputs((2, 1.0)), inputs((1, 1.0))
    with torch.no_grad():
        model.train()
        a = model(src, tgt)
        model.eval()
        b = model(src, tgt)
    assert torch.allclose(a.transforms_st.trans, b.transforms_st.trans)
    assert torch.allclose(a.transforms_st.rot, b.transforms_st.rot)
    assert not torch.allclose(a.transforms_st.trans, torch.zeros_like(a.transforms_st.trans))


@pytest.mark.parametrize("variant", ["full", "ge"])
@pytest.mark.parametrize("train", [True, False])
def test_deformation_follows_the_target_alone(variant, train):
    """One pair per batch: changing only the target changes the source's deformation (per-mesh statistics after
    the concatenated h_t erased it), and train() and eval() give identical outputs."""
    torch.manual_seed(1)
    model = UD2ENet(dataclasses.replace(TINY, variant=variant))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    src, tgt = inputs((2, 1.0)), inputs((1, 0.5), seed=1)
    tgt_changed = tgt._replace(feats=tgt.feats * torch.tensor([1.3, 0.8, 1.0]) + torch.tensor([0.1, 0.0, -0.2]))
    with torch.no_grad():
        out = model.train(train)(src, tgt, both_directions=False)
        changed = model(src, tgt_changed, both_directions=False)
        other_mode = model.train(not train)(src, tgt, both_directions=False)
    assert not torch.allclose(out.global_t, changed.global_t)
    assert torch.equal(out.feats_s, changed.feats_s) and torch.equal(out.global_s, changed.global_s)
    for name in ("rot", "trans"):
        a, b = getattr(out.transforms_st, name), getattr(changed.transforms_st, name)
        assert (a - b).abs().max() > 1e-3, name
        assert torch.equal(a, getattr(other_mode.transforms_st, name)), name
    if variant == "full":
        assert (out.synth_t - changed.synth_t).abs().max() > 1e-3
        assert torch.equal(out.canonical_s, changed.canonical_s)


# Recorded with the BatchNorm1d(track_running_stats=False) model before MeshNorm replaced it: keys and shapes of
# the "cpu" preset's state_dict, and (batchnorm_reference.pt) a one-mesh pair through a small model in training
# mode: REF after torch.manual_seed(5) and p += 0.3 * randn for every parameter, source icosphere(1), target
# icosphere(1) with y scaled by 0.7, hierarchies with generator seeds 0 and 1; outputs in float32 and float64.
REF = ModelConfig(channels=(4, 6, 8, 8), global_dim=8, canonical_dim=3, intrinsic_hidden=8,
                  extrinsic_hidden=(8, 8), decoder_channels=6, head_hidden=4)
RECORDED = Path(__file__).parent


def test_state_dict_keys_and_shapes_are_unchanged():
    recorded = (RECORDED / "state_dict_keys_cpu.txt").read_text().split("\n")
    state = UD2ENet(PRESETS["cpu"].model).state_dict()
    assert [f"{k} {','.join(map(str, state[k].shape))}" for k in sorted(state)] == [r for r in recorded if r]


def unflatten(flat: torch.Tensor, shapes) -> list[torch.Tensor]:
    sizes = [int(torch.Size(s).numel()) for s in shapes]
    return [t.reshape(s) for t, s in zip(flat.split(sizes), shapes)]


def recorded_inputs(side: dict, dtype: torch.dtype) -> GraphInputs:
    tables = [t.long() for t in unflatten(side["tables"], side["shapes"])]
    neighbors, members = tables[: side["levels"]], tables[side["levels"] :]
    batches = tuple(torch.zeros(t.shape[0], dtype=torch.long) for t in neighbors)
    graph_members = torch.arange(neighbors[-1].shape[0])[None]
    return GraphInputs(side["feats"].to(dtype), tuple(neighbors), tuple(members), batches, graph_members)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_one_mesh_encoders_match_the_batchnorm_reference(dtype):
    """The mesh encoder E_g of a BatchNorm-era state_dict loads, and on a one-mesh batch E_g (MeshNorm) computes
    what that model computed. E_p, the EI-AE and the decoder have changed since (LayerNorm, where BatchNorm over
    one mesh erased the target's h and position; the EI-AE's standardized C and signed Y), so only E_g's
    parameters are loaded and only its outputs compared."""
    ref = torch.load(RECORDED / "batchnorm_reference.pt")
    model = UD2ENet(REF).train()
    recorded = dict(zip(ref["keys"], unflatten(ref["params"], ref["param_shapes"])))
    encoder = {k: v for k, v in recorded.items() if k.startswith("mesh_encoder.")}
    assert encoder and all(k in model.state_dict() for k in encoder)
    model.load_state_dict(encoder, strict=False)
    model.to(dtype)
    with torch.no_grad():
        out = model(recorded_inputs(ref["src"], dtype), recorded_inputs(ref["tgt"], dtype))
    got = {"feats_s": out.feats_s, "feats_t": out.feats_t}
    expected = ref["out32" if dtype == torch.float32 else "out64"]
    atol = 5e-5 if dtype == torch.float32 else 1e-9
    recorded = dict(zip(expected["names"], unflatten(expected["values"], expected["shapes"])))
    assert set(got) <= set(recorded)
    for name in got:
        torch.testing.assert_close(got[name], recorded[name], atol=atol, rtol=0, msg=name)
