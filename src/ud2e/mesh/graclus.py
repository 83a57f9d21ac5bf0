"""Randomized Graclus: a greedy matching that pairs neighbours with a large normalized cut.

Supplementary B of the paper: merge pairs of unmatched neighbours that maximize
`w_ij (1/d_i + 1/d_j)`, `d` the weighted degree, until no two neighbours are both unmatched; the
graph then has about half its vertices.

Vectorized as rounds of handshakes instead of a loop over vertices. Every undirected edge gets a
score and a unique rank (score descending, a per-edge random key breaking ties and near-ties);
each round every unmatched vertex points at its best edge to an unmatched neighbour, and edges
chosen from both ends are matched. The best remaining edge is always chosen from both ends, so
each round matches something and the result is maximal. With distinct scores and no jitter the
result is exactly the global greedy matching by decreasing score (locally dominant edges).

Packed batches work unchanged: no edge joins two graphs, so no cluster does.

Shapes: edge_index (2, E), edge_weight (E,) -> cluster (N,) with ids 0..C-1, C ~ N / 2.
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor

__all__ = ["graclus_cluster", "DEFAULT_JITTER", "MAX_ROUNDS"]

# Relative score perturbation from the random key: reorders exact ties and scores within ~1%.
DEFAULT_JITTER = 1e-2
# Handshake rounds before giving up on maximality (meshes need ~10-20; leftovers stay singletons).
MAX_ROUNDS = 256


def graclus_cluster(
    edge_index: Int[Tensor, "2 E"],
    num_nodes: int,
    edge_weight: Float[Tensor, " E"] | None = None,
    *,
    generator: torch.Generator | None = None,
    jitter: float = DEFAULT_JITTER,
) -> Int[Tensor, " N"]:
    """Greedy normalized-cut matching of a graph's vertices into singletons and pairs.

    Args:
        edge_index: (2, E) undirected edges with both directions present (only the copies with
            source < target are read, self loops are ignored).
        num_nodes: number of vertices N.
        edge_weight: (E,) positive weights, symmetric; None means all ones.
        generator: random source of the tie-breaking key; None uses torch's global generator.
        jitter: relative perturbation of the scores by the random key; 0 gives a deterministic
            order (ties broken by edge position), which is the global greedy matching.

    Returns:
        (N,) long cluster id of every vertex, consecutive from 0 and ordered by each cluster's
        smallest vertex; every cluster is one vertex or two vertices joined by an edge.
    """
    src, dst, weight = _validate(edge_index, num_nodes, edge_weight, jitter)
    device = edge_index.device
    upper = src < dst
    a, b = src[upper], dst[upper]
    weight = torch.ones(a.shape[0], dtype=torch.float64, device=device) if weight is None else weight[upper].double()

    degree = torch.zeros(num_nodes, dtype=torch.float64, device=device)
    degree.index_add_(0, torch.cat([a, b]), torch.cat([weight, weight]))
    score = weight * (degree[a].reciprocal() + degree[b].reciprocal())
    if jitter > 0:
        gen_device = generator.device if generator is not None else device
        key = torch.rand(a.shape[0], generator=generator, dtype=torch.float64, device=gen_device)
        score = score * (1 + jitter * key.to(device))
    # Put the edges in rank order, so an edge's rank is its position (stable: ties by position).
    order = torch.argsort(score, descending=True, stable=True)
    a, b = a[order], b[order]
    rank = torch.arange(a.shape[0], device=device)

    matched = torch.zeros(num_nodes, dtype=torch.bool, device=device)
    partner = torch.arange(num_nodes, device=device)
    best = torch.empty(num_nodes, dtype=torch.long, device=device)
    no_edge = a.shape[0]  # larger than every rank
    for _ in range(MAX_ROUNDS):
        if a.numel() == 0:
            break
        # Each vertex's best edge to an unmatched neighbour: the lowest rank it touches.
        best.fill_(no_edge)
        best.scatter_reduce_(0, torch.cat([a, b]), torch.cat([rank, rank]), "amin")
        win = (best[a] == rank) & (best[b] == rank)
        win_a, win_b = a[win], b[win]
        partner[win_a] = win_b
        partner[win_b] = win_a
        matched[win_a] = True
        matched[win_b] = True
        # Keep only edges whose both ends are still free.
        free = ~(matched[a] | matched[b])
        a, b, rank = a[free], b[free], rank[free]
    return _consecutive(partner)


def _consecutive(partner: Tensor) -> Tensor:
    """Cluster ids from a partner array (partner[i] = i for singletons), ordered by smallest vertex."""
    vertex = torch.arange(partner.shape[0], device=partner.device)
    representative = torch.minimum(vertex, partner)
    new_id = torch.cumsum(representative == vertex, dim=0) - 1
    return new_id[representative]


def _validate(
    edge_index: Tensor, num_nodes: int, edge_weight: Tensor | None, jitter: float
) -> tuple[Tensor, Tensor, Tensor | None]:
    if num_nodes < 0:
        raise ValueError(f"num_nodes must be >= 0, got {num_nodes}")
    if not 0 <= jitter < 1:
        raise ValueError(f"jitter must be in [0, 1), got {jitter}")
    src, dst = edge_index[0].long(), edge_index[1].long()
    if edge_index.shape[1] == 0:
        return src, dst, edge_weight
    low, high = torch.aminmax(edge_index)
    if int(low) < 0 or int(high) >= num_nodes:
        raise ValueError(f"edge_index holds vertices in [{int(low)}, {int(high)}], but num_nodes is {num_nodes}")
    forward, backward = int((src < dst).sum()), int((src > dst).sum())
    if forward != backward:
        raise ValueError(
            f"edge_index must hold both directions of every edge, got {forward} edges with source < target "
            f"and {backward} with source > target"
        )
    if edge_weight is not None and not bool((edge_weight > 0).all()):
        raise ValueError(f"edge_weight must be positive, got minimum {float(edge_weight.min())}")
    return src, dst, edge_weight
