"""Spectral refinement of a vertex map between two shapes: functional maps and ZoomOut (Melzi et al. 2019).

A pointwise map from the target to the source (for every target vertex, a source vertex) induces a
functional map C (k x k) that takes a function's coefficients in the source's Laplace-Beltrami basis to its
coefficients in the target's: C = pinv(Phi_t) Pi Phi_s. ZoomOut alternates between that conversion and its
inverse (every target vertex goes to the source vertex whose spectral embedding Phi_s C^T is nearest to its
own Phi_t) while k grows, which turns a coarse map into a precise one. The map is blind to intrinsic
symmetries (left and right): it converges to whichever one the seed map is nearest to, so the seed comes from
the network, which knows left from right.

The iterations run on farthest-point samples of both shapes (fast and, measured on FAUST_r pairs, as accurate
as the full meshes); the final map is read at full resolution, both ways, from the last functional map.

Shapes: source (V, 3), target (W, 3), seed (W,), samples (S,), fmap (k, k).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import torch
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from ud2e.mesh.sampling import farthest_point_samples
from ud2e.mesh.spectral import interpolate_functions, interpolated_basis, laplace_beltrami_basis

__all__ = ["ANCHOR_WEIGHT", "SpectralMap", "anchor_features", "anchor_scale", "functional_map", "nearest_rows", "read_map", "refine_map_spectrally", "refine_map_through_decimation",
           "zoomout"]


# Weight of the deformation's positions (on a unit-area surface) against the spectral embedding in every
# nearest-row query of `refine_map_spectrally`. Measured by `benchmarks/route_constants.py` on 20 held-out
# synthetic pairs (docs/BENCHMARKS.md "The default route's constants"): mean map error 3.51 cm at 4 with K 70,
# 4.02 at 2, 3.52 at 8 (one pair above 10 cm); at K 40 and K 100 the best weight is 4 too (3.81, 3.42).
ANCHOR_WEIGHT = 4.0


class SpectralMap(NamedTuple):
    """A refined map between two shapes.

    Attributes:
        source_to_target: (V,) for every source vertex, its target vertex.
        target_to_source: (W,) for every target vertex, its source vertex (None when not asked for).
        fmap: (k, k) the final functional map (source coefficients -> target coefficients).
        seconds: {"basis": ..., "zoomout": ..., "full_resolution": ...} wall time of each part.
        bases: (phi_source (V, k), phi_target (W, k)) at full resolution, for `read_map` with another anchor.
        samples: (source (S,), target (S,)) the vertices ZoomOut iterated on.
    """

    source_to_target: np.ndarray
    target_to_source: np.ndarray | None
    fmap: np.ndarray
    seconds: dict
    bases: tuple[np.ndarray, np.ndarray] | None = None
    samples: tuple[np.ndarray, np.ndarray] | None = None


def nearest_rows(queries: Float[np.ndarray, "Q D"], points: Float[np.ndarray, "P E"],
                 chunk: int = 2048) -> Int[np.ndarray, " Q"]:
    """For every row of `queries`, the index of the nearest row of `points` (Euclidean, brute force).

    k-d trees are slow in the 30-150 dimensions of spectral embeddings; a chunked matrix product is not. Not
    `ud2e.losses.nearest.nearest_indices`: its exact cdist (no matrix-product form, kept for 3-D ties) took
    2.6 s and its k-d tree 8.2 s for 5000 x 5000 rows of 100-D, this 0.28 s, with the same answers.
    """
    q, p = _tensor(queries), _tensor(points)
    if q.ndim != 2 or p.ndim != 2 or q.shape[1] != p.shape[1] or len(p) == 0:
        raise ValueError(f"queries (Q, D) and points (P, D) must share D, got {tuple(q.shape)}, {tuple(p.shape)}")
    return _nearest(q, p, chunk).numpy().astype(np.int64)


def functional_map(phi_source: Float[np.ndarray, "V k"], phi_target: Float[np.ndarray, "W k"],
                   target_to_source: Int[np.ndarray, " W"]) -> Float[np.ndarray, "k k"]:
    """The functional map a pointwise map induces: C = pinv(Phi_t) Phi_s[target_to_source] (least squares)."""
    return np.linalg.lstsq(phi_target, phi_source[target_to_source], rcond=None)[0]


def zoomout(phi_source: Float[np.ndarray, "V K"], phi_target: Float[np.ndarray, "W L"],
            target_to_source: Int[np.ndarray, " W"], k_start: int = 4, step: int = 1,
            anchor: tuple[np.ndarray, np.ndarray] | None = None,
            ) -> tuple[Float[np.ndarray, "K K"], Int[np.ndarray, " W"]]:
    """ZoomOut from `k_start` eigenfunctions up to all K of the bases, `step` at a time.

    Each iteration solves the least squares of `functional_map` through one QR factorization of the target
    basis (its first k columns are Q[:, :k] R[:k, :k]): 15x faster than a fresh lstsq at k = 100.

    Args:
        phi_source: (V, K) source eigenfunctions (rows: the points the map is between).
        phi_target: (W, K) target eigenfunctions.
        target_to_source: (W,) the seed map, indices into the source rows.
        k_start: size of the first functional map.
        step: how many eigenfunctions each iteration adds.
        anchor: optional (source (V, D), target (W, D)) features appended to the spectral embeddings in every
            nearest-row query (e.g. weighted positions of the deformed source and of the target).

    Returns:
        (fmap (K, K), target_to_source (W,)): the last functional map and the map read from it.
    """
    total = phi_source.shape[1]
    if phi_target.shape[1] != total:
        raise ValueError(f"the bases differ in size: {phi_source.shape[1]} and {phi_target.shape[1]}")
    if not 1 <= k_start <= total or step < 1:
        raise ValueError(f"need 1 <= k_start <= {total} and step >= 1, got k_start={k_start}, step={step}")
    _check_anchor(anchor, len(phi_source), len(phi_target))
    sizes = list(range(k_start, total, step)) + [total]
    # One BLAS for the whole loop: numpy's and torch's thread pools, interleaved, measured 3x slower on 2 cores.
    phi_s, phi_t = _tensor(phi_source), _tensor(phi_target)
    anchor = None if anchor is None else (_tensor(anchor[0]), _tensor(anchor[1]))
    q, r = torch.linalg.qr(phi_t)
    t2s = torch.as_tensor(np.asarray(target_to_source, dtype=np.int64))
    for k in sizes:
        fmap = torch.linalg.solve_triangular(r[:k, :k], q[:, :k].T @ phi_s[t2s, :k], upper=True)
        t2s = _nearest(*_embeddings(phi_s[:, :k] @ fmap.T, phi_t[:, :k], anchor)[::-1])
    return fmap.numpy().astype(np.float64), t2s.numpy().astype(np.int64)


def _tensor(array: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32)


def _nearest(queries: torch.Tensor, points: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """`nearest_rows` on float32 tensors."""
    sq = (points * points).sum(dim=1)[None]
    pt = points.T.contiguous()
    # |q - p|^2 = |q|^2 - 2 q.p + |p|^2; |q|^2 does not change the argmin.
    out = [torch.argmin(torch.addmm(sq, queries[i:i + chunk], pt, alpha=-2.0), dim=1)
           for i in range(0, len(queries), chunk)]
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.int64)


def _check_anchor(anchor: tuple | None, num_source: int, num_target: int) -> None:
    if anchor is not None and (len(anchor[0]) != num_source or len(anchor[1]) != num_target):
        raise ValueError(f"anchor features need {num_source} source and {num_target} target rows, got "
                         f"{len(anchor[0])} and {len(anchor[1])}")


def _embeddings(source: torch.Tensor, target: torch.Tensor, anchor: tuple | None) -> tuple:
    """Source and target rows of a nearest-row query, with the anchor features appended."""
    if anchor is None:
        return source, target
    return torch.hstack([source, anchor[0]]), torch.hstack([target, anchor[1]])


def refine_map_spectrally(
    source_verts: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
    target_verts: Float[np.ndarray, "W 3"], target_faces: Int[np.ndarray, "G 3"],
    seed_target_to_source: Int[np.ndarray, " W"], *, k: int = 100, samples: int | tuple = 1500, step: int = 1,
    anchor: Float[np.ndarray, "V 3"] | None = None, anchor_weight: float = ANCHOR_WEIGHT,
    source_coarse: tuple | None = None, target_coarse: tuple | None = None, both_ways: bool = True,
    source_rows: Int[np.ndarray, " R"] | None = None, bases: tuple[np.ndarray, np.ndarray] | None = None,
    k_start: int = 4,
) -> SpectralMap:
    """Refine a seed map by ZoomOut on Laplace-Beltrami bases of both shapes.

    Args:
        source_verts, source_faces: the source mesh.
        target_verts, target_faces: the target mesh; (0, 3) faces for a point cloud.
        seed_target_to_source: (W,) the seed map (e.g. the network's: each target vertex's nearest vertex of
            the deformed source).
        k: eigenfunctions of the final functional map (capped below each shape's vertex count).
        samples: farthest-point samples per shape on which ZoomOut iterates.
        step: eigenfunctions added per ZoomOut iteration. Measured on 12 FAUST_r pairs from the bundled
            network's seed, without anchor (geodesic x100, mean / median): step 4 6.18 / 3.32, step 2 5.91 /
            2.72, step 1 5.55 / 2.45, at twice the cost of step 2.
        anchor: (V, 3) the source deformed onto the target, in the target's frame, or None. Its positions,
            scaled to a unit-area surface and weighted by `anchor_weight`, join the spectral embeddings of
            every nearest-row query, against the target's positions: the map stays where the deformation put
            it (which knows left from right and front from back) and takes its precision from the bases.
        anchor_weight: weight of the anchor (see ANCHOR_WEIGHT).
        source_coarse, target_coarse: optional `(verts, faces)` decimations of the shapes (same frames): the
            bases are computed on them and interpolated to full resolution (`ud2e.mesh.spectral.
            interpolated_basis`), 2.5x cheaper for a 7k-vertex body at 2757 vertices.
        both_ways: also read the map from target to source at full resolution (as costly as the other way);
            False leaves `SpectralMap.target_to_source` None.
        source_rows: read the source -> target map only at these source vertices (`SpectralMap.
            source_to_target` then has one entry per row; `read_map` reads the rest later).
        bases: (phi_source (V, k), phi_target (W, k)) computed before (`SpectralMap.bases` of an earlier
            refinement of the same shapes, in any pose: bases are intrinsic); k then comes from them.
            `SpectralMap.samples` of that refinement can be passed as `samples` (instead of a count) too.
        k_start: the eigenfunctions ZoomOut starts from (capped at k): a low start is robust to a rough seed,
            a high one keeps more of a precise seed.

    Returns:
        SpectralMap, both directions at full resolution.
    """
    seed = np.asarray(seed_target_to_source, dtype=np.int64)
    if seed.shape != (len(target_verts),) or (len(seed) and (seed.min() < 0 or seed.max() >= len(source_verts))):
        raise ValueError(f"the seed map must give each of the {len(target_verts)} target vertices a source "
                         f"vertex in [0, {len(source_verts)}), got shape {seed.shape}")
    sizes = [len(source_verts), len(target_verts)]
    sizes += [len(c[0]) for c in (source_coarse, target_coarse) if c is not None]
    k = int(min(k, min(sizes) - 1))
    if k < 2:
        raise ValueError(f"spectral refinement needs shapes of at least 3 vertices, got {len(source_verts)} "
                         f"and {len(target_verts)}")
    clock = time.perf_counter()
    if bases is not None:
        phi_s, phi_t = bases
        if phi_s.shape[0] != len(source_verts) or phi_t.shape[0] != len(target_verts) or phi_s.shape[1] != phi_t.shape[1]:
            raise ValueError(f"bases {phi_s.shape} and {phi_t.shape} do not fit {len(source_verts)} and "
                             f"{len(target_verts)} vertices")
        k = phi_s.shape[1]
    else:
        phi_s = _basis(source_verts, source_faces, k, source_coarse)
        phi_t = _basis(target_verts, target_faces, k, target_coarse)
    anchors = None if anchor is None else anchor_features(anchor, source_faces, target_verts, anchor_weight)
    seconds = {"basis": time.perf_counter() - clock}

    clock = time.perf_counter()
    if isinstance(samples, tuple):
        src_samples, tgt_samples = samples
    else:
        src_samples = _samples(source_verts, source_coarse, samples)
        tgt_samples = _samples(target_verts, target_coarse, samples)
    # The seed on the samples: each target sample's source vertex, moved to the nearest source sample.
    seed_on_samples = cKDTree(source_verts[src_samples]).query(source_verts[seed[tgt_samples]])[1]
    sampled = None if anchors is None else (anchors[0][src_samples], anchors[1][tgt_samples])
    fmap, _ = zoomout(phi_s[src_samples], phi_t[tgt_samples], seed_on_samples, k_start=min(k_start, k), step=step,
                      anchor=sampled)
    seconds["zoomout"] = time.perf_counter() - clock

    clock = time.perf_counter()
    s2t, t2s = read_map(phi_s, phi_t, fmap, anchors, both_ways=both_ways, source_rows=source_rows)
    seconds["full_resolution"] = time.perf_counter() - clock
    return SpectralMap(s2t, t2s, fmap.astype(np.float32), seconds, (phi_s, phi_t), (src_samples, tgt_samples))


def anchor_features(anchor: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
                    target_verts: Float[np.ndarray, "W 3"], weight: float = ANCHOR_WEIGHT
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The anchor's rows for the nearest-row queries: the deformed source (V, 3) and the target (W, 3), scaled
    to the deformed source's unit area and weighted."""
    anchor = np.asarray(anchor, dtype=np.float64)
    scale = anchor_scale(anchor, source_faces, weight)
    return scale * anchor, scale * np.asarray(target_verts, dtype=np.float64)


def anchor_scale(anchor: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
                 weight: float = ANCHOR_WEIGHT) -> float:
    """The factor `anchor_features` multiplies positions by: the weight over the deformed source's sqrt(area)."""
    anchor = np.asarray(anchor, dtype=np.float64)
    if anchor.ndim != 2 or anchor.shape[1] != 3 or len(anchor) == 0:
        raise ValueError(f"the anchor must be (V, 3), got {anchor.shape}")
    corners = np.asarray(anchor, dtype=np.float64)[np.asarray(source_faces)]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
    return float(weight / np.sqrt(area))


def read_map(phi_source: Float[np.ndarray, "V k"], phi_target: Float[np.ndarray, "W k"], fmap: Float[np.ndarray, "k k"],
             anchor: tuple[np.ndarray, np.ndarray] | None = None, *, both_ways: bool = True,
             source_rows: Int[np.ndarray, " R"] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The pointwise maps a functional map gives at full resolution: (source -> target (V,), or (R,) at
    `source_rows`; target -> source (W,) or None), each vertex to the nearest row of the other shape in the
    target's basis, joined by the anchor's features (`anchor_features`) when given."""
    _check_anchor(anchor, len(phi_source), len(phi_target))
    tensors = None if anchor is None else (_tensor(anchor[0]), _tensor(anchor[1]))
    # The source embedded in the target's basis.
    mapped_source, target = _embeddings(_tensor(phi_source) @ _tensor(fmap).T, _tensor(phi_target), tensors)
    t2s = _nearest(target, mapped_source).numpy().astype(np.int64) if both_ways else None
    if source_rows is not None:
        mapped_source = mapped_source[torch.as_tensor(np.asarray(source_rows, dtype=np.int64))]
    return _nearest(mapped_source, target).numpy().astype(np.int64), t2s


def _samples(verts: np.ndarray, coarse: tuple | None, count: int) -> np.ndarray:
    """Farthest-point samples of a shape: on its coarse copy when there is one (2.5x cheaper for a 7k-vertex
    body), moved to the nearest full-resolution vertices."""
    if coarse is None:
        return farthest_point_samples(verts, count)
    chosen = np.asarray(coarse[0])[farthest_point_samples(coarse[0], count)]
    return np.unique(cKDTree(verts).query(chosen)[1])


def _basis(verts: np.ndarray, faces: np.ndarray, k: int, coarse: tuple | None) -> np.ndarray:
    if coarse is None:
        return laplace_beltrami_basis(verts, faces, k).evecs.astype(np.float64)
    return interpolated_basis(verts, coarse[0], coarse[1], k)


def refine_map_through_decimation(
    source_verts: Float[np.ndarray, "V 3"], source_coarse: tuple, target_verts: Float[np.ndarray, "W 3"],
    target_coarse: tuple, seed_target_to_source: Int[np.ndarray, " W"], *, k: int = 100, samples: int = 1500,
    step: int = 1, anchor: Float[np.ndarray, "V 3"] | None = None, anchor_weight: float = ANCHOR_WEIGHT,
    bases: tuple[np.ndarray, np.ndarray] | None = None,
) -> SpectralMap:
    """`refine_map_spectrally` on decimated copies of two large shapes, read back at full resolution.

    For meshes too large for brute-force nearest rows between all their vertices (the cost grows with V x W):
    the map is refined between the decimated meshes; the coarse bases are then read at every full-resolution
    vertex (`ud2e.mesh.spectral.interpolate_functions`), and every full-resolution vertex goes to the nearest
    row, in the same embedding as the coarse map's (with the anchor), among the NEAR_CANDIDATES-times-the-
    decimation-ratio full-resolution vertices of the other shape nearest to the vertex the coarse map gives
    it. So the map is as fine as the full meshes (it reaches their vertices, not only those nearest to the
    decimated ones) at a cost linear in V + W.

    Args:
        source_verts, target_verts: full-resolution positions, in the same frames as the decimated ones.
        source_coarse, target_coarse: `(verts, faces, vertex_map)` of each decimation (`ud2e.mesh.decimate.
            Decimation`): vertex_map gives every full-resolution vertex its decimated vertex.
        seed_target_to_source: (W,) the full-resolution seed map.
        k, samples, step, anchor_weight: as in `refine_map_spectrally`.
        anchor: (V, 3) the full-resolution source deformed onto the target, or None.
        bases: (phi_source (V', k), phi_target (W', k)) of the decimated meshes, computed before, or None.

    Returns:
        SpectralMap at full resolution (its fmap and the basis and ZoomOut seconds are the decimated
        refinement's; no bases).
    """
    src_c, src_faces_c, src_map = source_coarse
    tgt_c, tgt_faces_c, tgt_map = target_coarse
    src_map, tgt_map = np.asarray(src_map), np.asarray(tgt_map)
    # Each decimated vertex is represented by the full-resolution vertex nearest to it.
    src_rep = cKDTree(source_verts).query(src_c)[1]
    tgt_rep = cKDTree(target_verts).query(tgt_c)[1]
    seed = src_map[np.asarray(seed_target_to_source)[tgt_rep]]
    coarse_anchor = None if anchor is None else np.asarray(anchor)[src_rep]
    coarse = refine_map_spectrally(src_c, src_faces_c, tgt_c, tgt_faces_c, seed, k=k, samples=samples, step=step,
                                   anchor=coarse_anchor, anchor_weight=anchor_weight, bases=bases)
    clock = time.perf_counter()
    phi_s = interpolate_functions(source_verts, src_c, src_faces_c, coarse.bases[0])
    phi_t = interpolate_functions(target_verts, tgt_c, tgt_faces_c, coarse.bases[1])
    mapped = phi_s @ coarse.fmap.T.astype(np.float64)  # the source in the target's basis
    if anchor is not None:  # the coarse map's anchor scale (its unit area) serves the full shapes too
        scale = anchor_scale(coarse_anchor, src_faces_c, anchor_weight)
        mapped = np.hstack([mapped, scale * np.asarray(anchor, dtype=np.float64)])
        phi_t = np.hstack([phi_t, scale * np.asarray(target_verts, dtype=np.float64)])
    s2t = _nearest_among(mapped, phi_t, target_verts, tgt_rep[coarse.source_to_target[src_map]], len(tgt_c))
    t2s = _nearest_among(phi_t, mapped, source_verts, src_rep[coarse.target_to_source[tgt_map]], len(src_c))
    seconds = {**coarse.seconds, "full_resolution": coarse.seconds["full_resolution"] + time.perf_counter() - clock}
    return SpectralMap(s2t.astype(np.int64), t2s.astype(np.int64), coarse.fmap, seconds)


NEAR_CANDIDATES = 3  # candidates per query: this many times the full vertices per decimated vertex (at least 16)


def _nearest_among(queries: np.ndarray, rows: np.ndarray, row_verts: np.ndarray, guess: np.ndarray,
                   num_coarse: int) -> np.ndarray:
    """For every query, the nearest row among the rows whose vertices lie nearest (in space) to its guessed
    row's vertex: a nearest-row search restricted to the guess's neighbourhood.

    The queries that share a guess share its candidates, so each such group is one small product of the
    group's queries with its candidates (squared distances expanded as in `_nearest`), not a gather of every
    query's candidate rows (20x faster on a 110k-vertex pair, whose 110k queries have 120 candidates each)."""
    count = int(min(len(row_verts), max(16, NEAR_CANDIDATES * -(-len(row_verts) // num_coarse))))
    guesses, which = np.unique(guess, return_inverse=True)
    candidates = cKDTree(row_verts).query(row_verts[guesses], k=count)[1].reshape(len(guesses), count)
    order = np.argsort(which, kind="stable")
    bounds = np.searchsorted(which[order], np.arange(len(guesses) + 1))
    rows_t, queries_t = _tensor(rows), _tensor(queries)
    row_sq = (rows_t * rows_t).sum(dim=1)
    out = np.empty(len(queries), dtype=np.int64)
    for group, (start, stop) in enumerate(zip(bounds[:-1], bounds[1:])):
        members = torch.as_tensor(order[start:stop])
        cand = torch.as_tensor(candidates[group])
        distance = row_sq[cand][None] - 2.0 * queries_t[members] @ rows_t[cand].T  # + |query|^2, the same per row
        out[order[start:stop]] = cand[distance.argmin(dim=1)].numpy()
    return out
