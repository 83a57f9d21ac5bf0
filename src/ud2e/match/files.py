"""The result folder of one match, written safely (`ud2e.outputs`): nothing of the user's is ever lost.

A result folder holds:

- `deformed.<ext>`: the source (its own vertex order and faces) deformed onto the target, in the target's
  frame and units; `<ext>` is the source file's format when it is one of PLY, OBJ, OFF, STL, else PLY, or
  the `mesh_format` asked for;
- `correspondence.txt` (and `correspondence.npy` with `npy=True`): per source vertex, the 0-based index of
  its target vertex, or -1 for a vertex without a counterpart in a partial target (`MatchResult.visible`);
- `correspondence_points.npz` (with `surface_points=True`; a target mesh, not a point cloud): per source
  vertex, its point on the target's surface (`MatchResult.surface_points`): `face` (V,) int64, `barycentric`
  (V, 3) and `points` (V, 3) float64, in the target's frame and units;
- `report.json`: everything `Matcher.match` reports, plus "files" (what this folder's result wrote);
- `match.png` (unless `picture=False`): see `ud2e.viz.match_picture`.

An existing folder is refused unless `overwrite=True`; then only these files are replaced, the earlier
result's own files that are not written again are removed (those its report.json lists, or the fixed
names of the first report format), and anything else in the folder stays.

Shapes: none.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ud2e.mesh.io import MESH_SUFFIXES, save_mesh
from ud2e.outputs import check_output_folder, write_folder

__all__ = ["RESULT_NAMES", "deformed_suffix", "earlier_report", "write_match_result", "written_map"]

RESULT_NAMES = (
    *(f"deformed{s}" for s in MESH_SUFFIXES), "correspondence.txt", "correspondence.npy", "correspondence_points.npz",
    "report.json", "match.png",
)
_FIRST_FORMAT_FILES = ("deformed.ply", "correspondence.txt", "report.json", "match.png")


def deformed_suffix(source_format: str | None, mesh_format: str | None) -> str:
    """The deformed mesh's suffix: `mesh_format` ("ply", ".obj", ...), else the source's when writable, else .ply."""
    if mesh_format is not None:
        suffix = "." + mesh_format.lower().lstrip(".")
        if suffix not in MESH_SUFFIXES:
            raise ValueError(f"format must be one of {', '.join(s[1:] for s in MESH_SUFFIXES)}; got {mesh_format!r}")
        return suffix
    return source_format if source_format in MESH_SUFFIXES else ".ply"


def earlier_report(folder: str | os.PathLike[str]) -> dict | None:
    """The report.json of an earlier match result in `folder`, or None (no folder, no report, unreadable)."""
    path = Path(folder) / "report.json"
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    is_match = isinstance(report, dict) and str(report.get("format", "")).startswith("ud2e-match-")
    return report if is_match else None


def _owned_files(folder: Path) -> tuple[str, ...]:
    """The files an earlier result in `folder` wrote (only ever names of RESULT_NAMES)."""
    report = earlier_report(folder)
    if report is None:
        return ()
    listed = report.get("files", _FIRST_FORMAT_FILES)
    return tuple(name for name in listed if name in RESULT_NAMES)


def write_match_result(
    result, out_dir: str | os.PathLike[str], *, overwrite: bool = False, picture: bool = True,
    mesh_format: str | None = None, npy: bool = False, surface_points: bool = False, errors: np.ndarray | None = None,
    error_unit: str = "",
) -> Path:
    """Write a `MatchResult` as a result folder (see the module docstring).

    Args:
        result: the `MatchResult`.
        out_dir: the folder.
        overwrite: replace an earlier result's files in an existing folder (other files are kept).
        picture: render match.png.
        mesh_format: "ply", "obj", "off" or "stl" for the deformed mesh (default: the source's format).
        npy: also write correspondence.npy (int64).
        surface_points: also write correspondence_points.npz (`MatchResult.surface_points`; timed in
            report.json as "surface_points").
        errors: (V,) per source vertex, the error of its match against a ground truth, drawn in match.png.
        error_unit: the unit of `errors` for the picture ("cm", say).

    Returns:
        `out_dir`.

    Raises:
        OutputError: the folder cannot be written, or holds files and `overwrite` is False.
        ValueError: an unknown `mesh_format`, or `surface_points` onto a point-cloud target (nothing written).
    """
    from ud2e.viz.match_picture import render_match_picture
    from ud2e.viz.render import position_colors

    out_dir = Path(out_dir)
    suffix = deformed_suffix(result.report.get("source_format"), mesh_format)
    if surface_points and result.target.is_point_cloud:
        raise ValueError(f"surface points need a target mesh with faces; the target is a point cloud "
                         f"({len(result.target.verts)} points)")
    check_output_folder(out_dir, overwrite=overwrite)
    owned = _owned_files(out_dir) if out_dir.is_dir() else ()
    timings = {"write": 0.0, "picture": 0.0}

    def timed(key, write):
        def run(path: Path) -> None:
            clock = time.perf_counter()
            write(path)
            timings[key] += time.perf_counter() - clock
        return run

    colors = position_colors(result.source.verts)
    files = {
        f"deformed{suffix}": timed("write", lambda p: save_mesh(p, result.deformed, result.source.faces, colors)),
        "correspondence.txt": timed("write", lambda p: np.savetxt(p, written_map(result), fmt="%d")),
    }
    if npy:
        files["correspondence.npy"] = timed("write", lambda p: np.save(p, written_map(result)))
    if surface_points:
        timings["surface_points"] = 0.0
        files["correspondence_points.npz"] = timed("surface_points", lambda p: _save_surface_points(p, result))
    if picture:
        title = f"{Path(result.report['source']).name} -> {Path(result.report['target']).name}"
        files["match.png"] = timed("picture", lambda p: render_match_picture(
            p, result.source, result.target, result.deformed, result.correspondence, title=title,
            frame=result.report.get("frame"), errors=errors, error_unit=error_unit, visible=result.visible,
        ))

    def write_report(path: Path) -> None:
        report = dict(result.report, timings_s={**result.report["timings_s"], **timings},
                      files=list(dict.fromkeys([*files, "report.json"])))
        path.write_text(json.dumps(report, indent=2) + "\n")

    files["report.json"] = write_report
    return write_folder(out_dir, files, overwrite=overwrite, owned=owned, last="report.json")


def written_map(result) -> np.ndarray:
    """(V,) int64 the map as correspondence.txt holds it: -1 for a source vertex without a counterpart in a
    partial target (`MatchResult.visible`)."""
    correspondence = result.correspondence.astype(np.int64)
    if result.visible is None:
        return correspondence
    return np.where(result.visible, correspondence, -1)


def _save_surface_points(path: Path, result) -> None:
    """correspondence_points.npz: the result's surface points (computed here, on first use), uncompressed."""
    face, barycentric, points = result.surface_points
    with open(path, "wb") as stream:  # a stream: np.savez appends ".npz" to a path without it
        np.savez(stream, face=face.astype(np.int64), barycentric=barycentric, points=points)
