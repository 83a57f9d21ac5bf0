"""Carrying per-vertex attributes (labels, colours, UVs, any per-vertex array) through a vertex map.

A vertex map says, for every vertex of one shape, which vertex of another shape it corresponds to:
`MatchResult.correspondence` (V,) takes each source vertex to a target vertex, and
`MatchResult.target_to_source` (W,) each target vertex to a source vertex. Attributes travel against the
map's direction: a map of shape A into shape B carries B's values onto A, `values[vertex_map]`.

Shapes: values (W, ...) on the shape mapped into, vertex_map (V,), result (V, ...).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["carry_attributes"]


def carry_attributes(values: npt.ArrayLike, vertex_map: npt.ArrayLike, *, what: str = "values") -> np.ndarray:
    """Give every vertex of a shape the value of the vertex the map sends it to.

    Args:
        values: (W, ...) one row per vertex of the shape mapped into (labels (W,), colours (W, 3) or (W, 4),
            UVs (W, 2), ...); any dtype, kept.
        vertex_map: (V,) integer indices into `values`.
        what: how messages name `values`.

    Returns:
        (V, ...) `values[vertex_map]`, a new array.

    Raises:
        ValueError: a map that is not a 1-D integer array, or an index outside `values`.
    """
    values = np.asarray(values)
    index = np.asarray(vertex_map)
    if index.ndim != 1 or index.dtype.kind not in "iu":
        raise ValueError(f"vertex_map must be a 1-D integer array, got shape {index.shape} dtype {index.dtype}")
    if values.ndim == 0:
        raise ValueError(f"{what} must have one row per vertex, got a scalar")
    if len(index) and (index.min() < 0 or index.max() >= len(values)):
        raise ValueError(f"{what} has {len(values)} rows, but the map points at vertex "
                         f"{int(index.max() if index.max() >= len(values) else index.min())}")
    return values[index].copy()
