"""Node transforms of an embedded deformation fitted to given vertex goals (a correspondence), with ARAP.

The energy is the one of embedded deformation (Sumner et al. 2007, with eq. 2's ARAP residuals squared):

    E = sum_i c_i |v'_i - y_i|^2 + smoothness * (V / E_count) * sum_(j,k) |R_j (g_k - g_j) + g_j + t_j - (g_k + t_k)|^2

with v'_i the deformed vertex (eq. 1), y_i its goal and c_i a robust weight. It is minimized by alternation,
as ARAP is (Sorkine and Alexa 2007): with the rotations fixed E is quadratic in the translations (one sparse
N x N solve, three right-hand sides), and with the translations fixed every node takes the rotation that best
carries its own vertices and graph neighbours onto their goals (a weighted Procrustes fit, batched over
nodes). The robust weights c_i = 1 / (1 + (r_i / sigma)^2), sigma = ROBUST_SCALE x the median residual r,
keep a few wrong goals (a map that jumps to the other leg) from dragging the surface along. NumPy and SciPy,
no autograd: 10 iterations took 0.2 s for 2757 vertices and 422 nodes (2 threads).

Shapes: verts (V, 3), nodes (N, 3), anchors (V, K), edge_index (2, E), goals (V, 3).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import torch
from jaxtyping import Float, Int

from ud2e.deform.assignment import Anchors
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation

__all__ = ["FitResult", "fit_to_goals"]

# sigma of the robust weights (module docstring), in medians of the residual. Measured with 10 iterations and
# smoothness 1 by `benchmarks/route_constants.py` on 20 held-out synthetic pairs: 1.5, 3 and 6 (and 5 or 20
# iterations, smoothness 0.3 or 3) all give 3.51-3.52 cm, so none is sensitive.
ROBUST_SCALE = 3.0


class FitResult(NamedTuple):
    """Outcome of `fit_to_goals`.

    Attributes:
        transforms: the fitted node transforms (float32 tensors, as the network's).
        deformed: (V, 3) the vertices deformed by them.
        residual_before, residual_after: mean |v'_i - y_i| with the initial and the fitted transforms.
        arap_before, arap_after: mean |r_jk| of eq. 2 over the directed graph edges, before and after.
    """

    transforms: NodeTransforms
    deformed: np.ndarray
    residual_before: float
    residual_after: float
    arap_before: float
    arap_after: float


def fit_to_goals(
    verts: Float[np.ndarray, "V 3"], nodes: Float[np.ndarray, "N 3"], anchors: Anchors,
    edge_index: Int[np.ndarray, "2 E"], init: NodeTransforms, goals: Float[np.ndarray, "V 3"], *,
    iterations: int = 10, smoothness: float = 1.0, robust: bool = True,
) -> FitResult:
    """Fit node rotations and translations so that the deformed vertices reach `goals` (see the module).

    Args:
        verts: (V, 3) rest positions of the vertices the deformation moves.
        nodes: (N, 3) rest positions g of the graph nodes.
        anchors: every vertex's control nodes and skinning weights (rows summing to 1).
        edge_index: (2, E) directed graph edges (both directions), as for `ud2e.losses.arap`.
        init: starting transforms (e.g. the network's), rot (N, 3, 3) and trans (N, 3).
        goals: (V, 3) where every vertex should go, in the frame of `verts`.
        iterations: alternations of the translation solve and the rotation fits (>= 1).
        smoothness: weight of the ARAP term per edge relative to the data term per vertex (> 0).
        robust: down-weight vertices whose goal stays far from the fit (see the module).

    Returns:
        FitResult.
    """
    verts, nodes, goals = (np.asarray(x, dtype=np.float64) for x in (verts, nodes, goals))
    index = anchors.index.detach().cpu().numpy().astype(np.int64)
    weight = anchors.weight.detach().cpu().numpy().astype(np.float64)
    edges = np.asarray(edge_index, dtype=np.int64)
    rot = init.rot.detach().cpu().numpy().astype(np.float64)
    trans = init.trans.detach().cpu().numpy().astype(np.float64)
    num_verts, num_nodes = len(verts), len(nodes)
    if goals.shape != verts.shape or index.shape[0] != num_verts or rot.shape != (num_nodes, 3, 3):
        raise ValueError(f"goals {goals.shape}, anchors {index.shape} and rotations {rot.shape} do not fit "
                         f"{num_verts} vertices and {num_nodes} nodes")
    if iterations < 1 or not smoothness > 0 or edges.shape[0] != 2 or edges.shape[1] == 0:
        raise ValueError(f"need iterations >= 1, smoothness > 0 and a (2, E) edge list with E > 0, got "
                         f"{iterations}, {smoothness}, {edges.shape}")
    src, dst = edges
    rows = np.repeat(np.arange(num_verts), index.shape[1])
    skin = scipy.sparse.csr_matrix((weight.ravel(), (rows, index.ravel())), shape=(num_verts, num_nodes))
    incidence = scipy.sparse.csr_matrix(
        (np.concatenate([np.ones(len(src)), -np.ones(len(src))]),
         (np.tile(np.arange(len(src)), 2), np.concatenate([src, dst]))), shape=(len(src), num_nodes))
    # Sums over each node's (vertex, slot) pairs and over its outgoing edges, as sparse products.
    gather_v = scipy.sparse.csr_matrix((np.ones(index.size), (index.ravel(), np.arange(index.size))),
                                       shape=(num_nodes, index.size))
    gather_e = scipy.sparse.csr_matrix((np.ones(len(src)), (src, np.arange(len(src)))), shape=(num_nodes, len(src)))
    lam = smoothness * num_verts / len(src)
    edge_offset = nodes[dst] - nodes[src]  # g_k - g_j
    local = verts[:, None, :] - nodes[index]  # (V, K, 3): v_i - g_j for each control node j

    verts_t, nodes_t = torch.from_numpy(verts), torch.from_numpy(nodes)

    def deform(rot, trans):  # eq. 1, as everywhere else
        return apply_embedded_deformation(verts_t, nodes_t, torch.from_numpy(rot), torch.from_numpy(trans),
                                          anchors).numpy()

    def arap(rot, trans):  # eq. 2's mean residual norm (`ud2e.losses.arap` lies downstream of this package)
        residual = np.einsum("eab,eb->ea", rot[src], edge_offset) - edge_offset + trans[src] - trans[dst]
        return float(np.linalg.norm(residual, axis=1).mean())

    start = deform(rot, trans)
    residual_before, arap_before = float(np.linalg.norm(start - goals, axis=1).mean()), arap(rot, trans)
    confidence = np.ones(num_verts)
    system_arap = lam * (incidence.T @ incidence)
    for step in range(iterations):
        # Translations, rotations fixed: min sum_i c_i |W t - (y - base)|^2 + lam |D t - e|^2.
        base = np.einsum("vk,vka->va", weight, np.einsum("vkab,vkb->vka", rot[index], local) + nodes[index])
        arap_rhs = edge_offset - np.einsum("eab,eb->ea", rot[src], edge_offset)  # t_j - t_k should equal this
        weighted_skin = scipy.sparse.diags(confidence) @ skin
        system = (skin.T @ weighted_skin + system_arap + 1e-9 * scipy.sparse.identity(num_nodes)).tocsc()
        rhs = weighted_skin.T @ (goals - base) + lam * (incidence.T @ arap_rhs)
        trans = scipy.sparse.linalg.splu(system).solve(rhs)
        if step == iterations - 1:
            break
        # Rotations, translations fixed: per node, Procrustes of its vertices' and neighbours' offsets.
        want_v = goals[:, None, :] - (nodes + trans)[index]  # where v_i - g_j should go under node j alone
        outer_v = (confidence[:, None] * weight)[..., None, None] * (want_v[..., :, None] * local[..., None, :])
        want_e = (nodes + trans)[dst] - (nodes + trans)[src]
        outer_e = lam * want_e[:, :, None] * edge_offset[:, None, :]
        cov = (gather_v @ outer_v.reshape(-1, 9) + gather_e @ outer_e.reshape(-1, 9)).reshape(num_nodes, 3, 3)
        u, _, vt = np.linalg.svd(cov)
        u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]  # a rotation, not a reflection
        rot = u @ vt
        if robust:
            residual = np.linalg.norm(deform(rot, trans) - goals, axis=1)
            sigma = ROBUST_SCALE * max(float(np.median(residual)), 1e-12)
            confidence = 1.0 / (1.0 + (residual / sigma) ** 2)
    deformed = deform(rot, trans)
    transforms = NodeTransforms(torch.as_tensor(rot, dtype=torch.float32), torch.as_tensor(trans, dtype=torch.float32))
    return FitResult(transforms, deformed, residual_before, float(np.linalg.norm(deformed - goals, axis=1).mean()),
                     arap_before, arap(rot, trans))
