"""UD2E-Net: Siamese encoders, EI-AE (or the GE baseline) and the deformation decoder, both directions.

`UD2ENet.prepare` turns a `MeshHierarchy` into the index tables the network reads (constants of the mesh, built
without gradient, cheap enough for data-loader workers); `forward` encodes source and target once each with the
same weights and decodes source -> target and, by default, target -> source. Source batch i pairs with target
batch i; the two sides may have different vertex and node counts. The mesh encoder E_g normalizes with
`MeshNorm` over the nodes of each mesh (the level's batch vector reaches each one). Everything after it uses
`nn.LayerNorm` over the channels of each node instead: per-mesh statistics remove whatever is constant over a
mesh's nodes, which is W_h h in every layer that sees a global feature h concatenated to the nodes (the EI-AE,
the deformation decoder: the deformation would not depend on the target) and the mesh's position in E_g's
output (E_p: h would not see where the target is). Either way a mesh's outputs do not depend on the other
meshes packed with it, and train and eval mode compute the same function.

Shapes: hierarchy (levels V_0 > ... > V_{L-1} = N) -> GraphInputs; batches[l] (V_l,); X (N, c), h (B, d),
C (N, e), Y (N, c), rot (N, 3, 3), trans (N, 3).
"""

from __future__ import annotations

from typing import NamedTuple, get_args

import torch
from jaxtyping import Float
from torch import Tensor, nn

from ud2e.config import ModelConfig, Variant
from ud2e.deform.embedded import NodeTransforms
from ud2e.mesh.hierarchy import MeshHierarchy
from ud2e.nn.deformation_decoder import DeformationDecoder
from ud2e.nn.edge_conv import neighbor_table
from ud2e.nn.ei_autoencoder import ExtrinsicIntrinsicAutoencoder, broadcast_global
from ud2e.nn.encoders import GlobalEncoder, MeshEncoder
from ud2e.nn.lookup import LookupRefiner
from ud2e.nn.pooling import member_table

__all__ = ["DecodeOutput", "Encoding", "GraphInputs", "ModelOutput", "UD2ENet", "count_parameters"]


class GraphInputs(NamedTuple):
    """What the network reads of a packed batch of meshes (see `UD2ENet.prepare`).

    Attributes:
        feats: (V_0, C_in) input features of the finest level (xyz).
        neighbors: L tables, `neighbors[l]` (V_l, K_l) from `neighbor_table`; the last is the deformation graph's.
        members: L - 1 tables, `members[l]` (V_{l+1}, P_l) from `member_table(clusters[l])`.
        batches: L vectors, `batches[l]` (V_l,) sorted mesh id of every level-l vertex (for the normalization);
            the last is `graph_batch`.
        graph_members: (B, P) nodes of each mesh, for the global max pool.
        positions: (N, 3) deformation-graph node positions (read by the lookup stage), or None.
    """

    feats: Tensor
    neighbors: tuple[Tensor, ...]
    members: tuple[Tensor, ...]
    batches: tuple[Tensor, ...]
    graph_members: Tensor
    positions: Tensor | None = None

    @property
    def num_graphs(self) -> int:
        return self.graph_members.shape[0]

    @property
    def graph_batch(self) -> Tensor:
        """(N,) mesh id of every deformation-graph node."""
        return self.batches[-1]

    def to(self, device: torch.device | str) -> GraphInputs:
        """The same inputs on `device`."""
        return GraphInputs(
            self.feats.to(device),
            tuple(t.to(device) for t in self.neighbors),
            tuple(t.to(device) for t in self.members),
            tuple(t.to(device) for t in self.batches),
            self.graph_members.to(device),
            None if self.positions is None else self.positions.to(device),
        )


class Encoding(NamedTuple):
    """Output of the Siamese encoders for one side.

    Attributes:
        feats: X (N, c) deformation-graph node features.
        global_feat: h (B, d) one global feature per mesh.
        batch: (N,) mesh id of every node.
        neighbors: (N, K) neighbour table of the deformation graph (the decoder runs on it).
        positions: (N, 3) node positions, or None when the inputs carry none.
    """

    feats: Tensor
    global_feat: Tensor
    batch: Tensor
    neighbors: Tensor
    positions: Tensor | None = None


class DecodeOutput(NamedTuple):
    """One direction: transforms of the source nodes, and the EI-AE's C and Y (None for GE).

    With the lookup stage, `transforms` are the refined ones and `coarse` the paper decoder's (else None).
    """

    transforms: NodeTransforms
    canonical: Tensor | None
    synth: Tensor | None
    coarse: NodeTransforms | None = None


class ModelOutput(NamedTuple):
    """Everything the losses read, by name (s = source, t = target).

    Attributes:
        transforms_st: node transforms deforming the source onto the target (N_s nodes).
        transforms_ts: target onto source (N_t nodes), None unless both directions were decoded.
        feats_s, feats_t: X_s (N_s, c), X_t (N_t, c).
        global_s, global_t: h_s (B, d), h_t (B, d).
        batch_s, batch_t: (N_s,), (N_t,) mesh id of every node.
        synth_t: Y_t (N_s, c), target features synthesized on the source nodes (GE: None).
        synth_s: Y_s (N_t, c), source features on the target nodes (reverse direction; else None).
        canonical_s, canonical_t: C_s (N_s, e), C_t (N_t, e) (GE: None).
        coarse_st, coarse_ts: with the lookup stage, the paper decoder's transforms before refinement.
    """

    transforms_st: NodeTransforms
    transforms_ts: NodeTransforms | None
    feats_s: Tensor
    feats_t: Tensor
    global_s: Tensor
    global_t: Tensor
    batch_s: Tensor
    batch_t: Tensor
    synth_t: Tensor | None
    synth_s: Tensor | None
    canonical_s: Tensor | None
    canonical_t: Tensor | None
    coarse_st: NodeTransforms | None = None
    coarse_ts: NodeTransforms | None = None


def _validate_variant(variant: str) -> Variant:
    if variant not in get_args(Variant):
        raise ValueError(f"ModelConfig.variant must be one of {get_args(Variant)}, got {variant!r}")
    return variant  # type: ignore[return-value]


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters.

    Args:
        model: any module.

    Returns:
        The total number of elements of its parameters that require gradients.
    """
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class UD2ENet(nn.Module):
    """UD2E-Net (variant "full") or its global-embedding baseline (variant "ge").

    Args:
        config: model shape; `len(config.channels)` must equal the hierarchy's number of levels.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.variant = _validate_variant(config.variant)
        c, d = config.channels[-1], config.global_dim
        self.mesh_encoder = MeshEncoder(config.in_channels, config.channels)
        # One Linear + LayerNorm + ReLU (c -> d) before the max: X is already deep; see count_parameters in the tests.
        self.global_encoder = GlobalEncoder(c, (), d)
        if self.variant == "full":
            self.ei_ae: ExtrinsicIntrinsicAutoencoder | None = ExtrinsicIntrinsicAutoencoder(
                c, d, config.canonical_dim, config.intrinsic_hidden, config.extrinsic_hidden,
                aligned=config.aligned_ei_ae,
            )
            embedding_dim = 2 * c
        else:
            self.ei_ae = None
            embedding_dim = c + d
        self.decoder = DeformationDecoder(embedding_dim, config.decoder_channels, config.head_hidden)
        self.refiner: LookupRefiner | None = None
        if config.lookup:
            if self.variant != "full":
                raise ValueError("the lookup stage reads the EI-AE's canonical shape: it needs variant 'full'")
            self.refiner = LookupRefiner(c, config.decoder_channels, config.head_hidden)

    @staticmethod
    @torch.no_grad()
    def prepare(
        hierarchy: MeshHierarchy, feats: Float[Tensor, "V C"] | None = None, *, dtype: torch.dtype = torch.float32
    ) -> GraphInputs:
        """Index tables of a hierarchy: pure, no parameters, no gradient (constants of the meshes).

        Args:
            hierarchy: packed batch of mesh hierarchies (finest level first).
            feats: (V_0, C_in) input features; default the level-0 vertex positions.
            dtype: floating type of the features.

        Returns:
            GraphInputs for `encode` / `forward`.
        """
        levels = hierarchy.levels
        if len(hierarchy.clusters) != len(levels) - 1:
            raise ValueError(f"hierarchy has {len(levels)} levels but {len(hierarchy.clusters)} cluster maps")
        if feats is None:
            feats = levels[0].verts
        if feats.ndim != 2 or feats.shape[0] != levels[0].verts.shape[0]:
            raise ValueError(f"feats must be ({levels[0].verts.shape[0]}, C), got {tuple(feats.shape)}")
        sizes = [level.verts.shape[0] for level in levels]
        neighbors = tuple(neighbor_table(level.edge_index, n) for level, n in zip(levels, sizes))
        members = []
        for l, cluster in enumerate(hierarchy.clusters):
            if cluster.shape != (sizes[l],):
                raise ValueError(f"clusters[{l}] must be ({sizes[l]},), got {tuple(cluster.shape)}")
            members.append(member_table(cluster, sizes[l + 1]))
        batches = tuple(
            level.batch if level.batch is not None else level.verts.new_zeros(n, dtype=torch.long)
            for level, n in zip(levels, sizes)
        )
        graph_members = member_table(batches[-1], hierarchy.num_graphs)
        positions = levels[-1].verts.to(dtype)
        return GraphInputs(feats.to(dtype), neighbors, tuple(members), batches, graph_members, positions)

    def encode(self, inputs: GraphInputs) -> Encoding:
        """E_g then E_p on one side.

        Args:
            inputs: from `prepare`.

        Returns:
            Encoding with X (N, c), h (B, d), the node batch and the graph's neighbour table.
        """
        if inputs.feats.shape[1] != self.config.in_channels:
            raise ValueError(
                f"inputs.feats must have {self.config.in_channels} channels, got {tuple(inputs.feats.shape)}"
            )
        feats = self.mesh_encoder(inputs.feats, inputs.neighbors, inputs.members, inputs.batches)
        global_feat = self.global_encoder(feats, inputs.graph_members, inputs.graph_batch)
        return Encoding(feats, global_feat, inputs.graph_batch, inputs.neighbors[-1], inputs.positions)

    def canonical(self, enc: Encoding) -> Float[Tensor, "N E"]:
        """C = I(X + h) of one side (variant "full" only).

        Args:
            enc: from `encode`.

        Returns:
            (N, e) canonical coordinates of its nodes.
        """
        if self.ei_ae is None:
            raise ValueError("the 'ge' variant has no EI-AE and so no canonical shape")
        return self.ei_ae.encode(enc.feats, enc.global_feat, enc.batch)

    def decode(
        self,
        src_enc: Encoding,
        tgt_global: Float[Tensor, "B D"] | None,
        tgt_enc: Encoding | None = None,
        *,
        src_canonical: Float[Tensor, "N E"] | None = None,
        tgt_canonical: Float[Tensor, "M E"] | None = None,
    ) -> DecodeOutput:
        """Node transforms deforming each source mesh onto its target (pair i: source i, target i).

        Args:
            src_enc: source encoding.
            tgt_global: h_t (B, d); None to take it from `tgt_enc`.
            tgt_enc: target encoding, optional: supplies h_t, and its pair count is checked. With the lookup
                stage it is what the source nodes look at; without it only the coarse (paper) prediction is
                made (decoding a global feature alone, as pose transfer and interpolation do).
            src_canonical: C_s when already computed (e.g. by `forward`), else computed here.
            tgt_canonical: C_t likewise (lookup stage only).

        Returns:
            DecodeOutput: transforms (rot (N_s, 3, 3), trans (N_s, 3)), C_s and Y_t (None for GE).
        """
        if tgt_global is None:
            if tgt_enc is None:
                raise ValueError("decode needs tgt_global or tgt_enc")
            tgt_global = tgt_enc.global_feat
        num_pairs = src_enc.global_feat.shape[0]
        if tgt_global.shape[0] != num_pairs or (tgt_enc is not None and tgt_enc.global_feat.shape[0] != num_pairs):
            got = tgt_global.shape[0] if tgt_enc is None else (tgt_global.shape[0], tgt_enc.global_feat.shape[0])
            raise ValueError(f"{num_pairs} source meshes need as many targets, got {got}")
        if self.ei_ae is None:
            canonical = synth = None
            embedding = torch.cat([src_enc.feats, broadcast_global(tgt_global, src_enc.batch)], dim=1)
        else:
            canonical = self.canonical(src_enc) if src_canonical is None else src_canonical
            synth = self.ei_ae.decode(canonical, tgt_global, src_enc.batch)
            embedding = torch.cat([src_enc.feats, synth], dim=1)
        rot, trans = self.decoder(embedding, src_enc.neighbors, src_enc.batch)
        transforms = NodeTransforms(rot, trans)
        if self.refiner is None or tgt_enc is None:
            return DecodeOutput(transforms, canonical, synth)
        if src_enc.positions is None or tgt_enc.positions is None:
            raise ValueError("the lookup stage needs node positions in the inputs (UD2ENet.prepare adds them)")
        if tgt_canonical is None:
            tgt_canonical = self.canonical(tgt_enc)
        refined = self.refiner(
            src_enc.feats, synth, canonical, src_enc.positions, src_enc.batch, src_enc.neighbors, transforms,
            tgt_enc.feats, tgt_canonical, tgt_enc.positions, tgt_enc.batch,
        )
        return DecodeOutput(refined, canonical, synth, coarse=transforms)

    def forward(self, src_inputs: GraphInputs, tgt_inputs: GraphInputs, *, both_directions: bool = True) -> ModelOutput:
        """Encode both sides once (shared weights), decode s -> t and, if asked, t -> s.

        Args:
            src_inputs: prepared source batch (B meshes).
            tgt_inputs: prepared target batch (B meshes).
            both_directions: also decode target -> source (needed by the cycle loss).

        Returns:
            ModelOutput (C_t is computed in both cases for the full variant; it is cheap).
        """
        if src_inputs.num_graphs != tgt_inputs.num_graphs:
            raise ValueError(
                f"source batch has {src_inputs.num_graphs} meshes, target batch {tgt_inputs.num_graphs}"
            )
        src, tgt = self.encode(src_inputs), self.encode(tgt_inputs)
        c_s = c_t = None
        if self.ei_ae is not None:
            c_s, c_t = self.canonical(src), self.canonical(tgt)
        st = self.decode(src, tgt.global_feat, tgt, src_canonical=c_s, tgt_canonical=c_t)
        ts = self.decode(tgt, src.global_feat, src, src_canonical=c_t, tgt_canonical=c_s) if both_directions else None
        return ModelOutput(
            transforms_st=st.transforms,
            transforms_ts=None if ts is None else ts.transforms,
            feats_s=src.feats,
            feats_t=tgt.feats,
            global_s=src.global_feat,
            global_t=tgt.global_feat,
            batch_s=src.batch,
            batch_t=tgt.batch,
            synth_t=st.synth,
            synth_s=None if ts is None else ts.synth,
            canonical_s=c_s,
            canonical_t=c_t,
            coarse_st=st.coarse,
            coarse_ts=None if ts is None else ts.coarse,
        )
