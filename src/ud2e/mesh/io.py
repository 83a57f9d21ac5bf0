"""Reading and writing triangle meshes and point clouds, keeping the file's vertex order.

Vertex order is the whole point of this module: ground-truth correspondences and our outputs are both
"one row per input vertex", so a loader that merges, drops or reorders vertices silently breaks every
downstream number. Hence trimesh is always called with ``process=False`` and ``maintain_order=True``, the
vertex count is checked against the count the file declares (PLY and OFF headers), and OBJ files are parsed
here: for an OBJ with texture coordinates, trimesh 5.2 splits vertices along texture seams (reordering them)
without ``maintain_order``, and drops unreferenced vertices with it.

Polygons are fan-triangulated on load, the same way trimesh does for PLY and OFF: a k-gon
``(v0, ..., v{k-1})`` becomes the k-2 triangles ``(v0, vi, v{i+1})``.

Formats without shared vertices are the one exception to "vertex order as in the file": an STL file stores
each triangle's three corners on their own, so its coincident corners are merged on load
(:mod:`ud2e.mesh.weld`: vertices in order of first appearance over the triangles, faces in file order), and
so is a triangle soup in any other format trimesh reads. PLY, OBJ and OFF always keep their vertices exactly
as stored, soup or not. STL is also written (binary, float32, no colours), one triangle per face in order.

Shapes:
    verts (V, 3) float64, faces (F, 3) int64 ((0, 3) for a point cloud), vertex_colors (V, 3|4) uint8.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Literal, get_args

import numpy as np
from jaxtyping import Float, Int

from ud2e.mesh.weld import is_triangle_soup, merge_duplicate_vertices

__all__ = ["MESH_SUFFIXES", "Mesh", "load_mesh", "load_mesh_with_notes", "save_mesh"]

_WRITERS_BY_SUFFIX = (".ply", ".obj", ".off", ".stl")
MESH_SUFFIXES = _WRITERS_BY_SUFFIX  # the formats save_mesh writes
_INDEXED_SUFFIXES = (".ply", ".obj", ".off")  # vertex order is kept exactly, never merged
MergeChoice = Literal["auto", "always", "never"]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh, or a point cloud when it has no faces.

    Arrays are converted to contiguous float64 / int64 copies on construction, and every face index is
    checked to lie in ``[0, V)``; it does not check geometry (see :func:`ud2e.mesh.validate.validate_mesh`).

    Attributes:
        verts: ``(V, 3)`` vertex positions, in file order.
        faces: ``(F, 3)`` vertex indices per triangle; ``(0, 3)`` for a point cloud.
    """

    verts: Float[np.ndarray, "V 3"]
    faces: Int[np.ndarray, "F 3"]

    def __post_init__(self) -> None:
        verts = np.array(self.verts, dtype=np.float64, order="C")  # copies: the caller keeps its arrays
        faces = np.array(self.faces, dtype=np.int64, order="C")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
            bad = int(np.flatnonzero(((faces < 0) | (faces >= len(verts))).any(axis=1))[0])
            raise ValueError(
                f"Mesh faces must index its {len(verts)} vertices; face {bad} is {faces[bad].tolist()}"
            )
        object.__setattr__(self, "verts", verts)
        object.__setattr__(self, "faces", faces)

    @property
    def is_point_cloud(self) -> bool:
        """True when the mesh has no faces (only points)."""
        return len(self.faces) == 0


def load_mesh(path: str | os.PathLike[str], *, merge: str = "auto") -> Mesh:
    """Load a mesh or point cloud (PLY, OBJ, OFF, STL or any format trimesh reads), keeping vertex order.

    Args:
        path: file to read. The format is picked by suffix.
        merge: "auto" merges coincident corners of STL files and of triangle soups in formats other than
            PLY/OBJ/OFF (see the module docstring); "always" merges them for every format; "never" keeps
            every file vertex.

    Returns:
        The mesh, with polygons fan-triangulated and (unless merged, as above) no vertex merged, dropped or
        moved. A file without faces gives a point cloud (``faces`` of shape ``(0, 3)``). A multi-object file
        (a scene) gives the concatenation of its objects, in world coordinates, in the order trimesh lists them.

    Raises:
        ValueError: ``"cannot read mesh {path}: ..."`` when the file is missing, unreadable, garbled, holds no
            vertices, or trimesh changed its vertex count.
    """
    return load_mesh_with_notes(path, merge=merge)[0]


def load_mesh_with_notes(
    path: str | os.PathLike[str], *, merge: str = "auto"
) -> tuple[Mesh, tuple[str, ...]]:
    """:func:`load_mesh`, and one line per change made on load (today: merged corners), naming the file."""
    if merge not in get_args(MergeChoice):
        raise ValueError(f"merge must be one of {get_args(MergeChoice)}, got {merge!r}")
    mesh = _load_file(Path(path))
    suffix = Path(path).suffix.lower()
    soup = is_triangle_soup(mesh.faces, len(mesh.verts))
    wanted = merge == "always" or (
        merge == "auto" and (suffix == ".stl" or (soup and suffix not in _INDEXED_SUFFIXES))
    )
    if not wanted or mesh.is_point_cloud:
        return mesh, ()
    welded = merge_duplicate_vertices(mesh.verts, mesh.faces)
    if len(welded.verts) == len(mesh.verts):
        return mesh, ()
    kind = "an STL file stores no shared vertices" if suffix == ".stl" else "a triangle soup"
    note = (f"{Path(path).name}: {kind}; merged {len(mesh.verts)} corners at the same position into "
            f"{len(welded.verts)} vertices (in order of first appearance over the triangles)")
    return Mesh(welded.verts, welded.faces), (note,)


def _load_file(path: Path) -> Mesh:
    if not path.is_file():
        reason = "it is a directory" if path.is_dir() else "no such file"
        raise ValueError(f"cannot read mesh {path}: {reason}")
    try:
        suffix = path.suffix.lower()
        fast = _read_obj(path) if suffix == ".obj" else _FAST_READERS.get(suffix, lambda _: None)(path)
        if fast is not None:
            verts, faces = fast
        else:
            verts, faces = _read_with_trimesh(path)
            declared = _declared_vertex_count(path)
            if declared is not None and declared != len(verts):
                raise ValueError(f"the file declares {declared} vertices but {len(verts)} were loaded")
        if len(verts) == 0:
            raise ValueError("no vertices found")
        return Mesh(verts, faces)
    except Exception as err:  # a loader boundary: garbled files raise anything, report them uniformly
        raise ValueError(f"cannot read mesh {path}: {err}") from err


def save_mesh(
    path: str | os.PathLike[str],
    verts: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    vertex_colors: np.ndarray | None = None,
) -> None:
    """Write a mesh or point cloud atomically: the file at ``path`` is either the old one or the complete new one.

    The data go to a temporary file in the same folder, which then replaces ``path`` (``os.replace``), so a
    crash never leaves a half-written file and never loses an existing one. Vertex order is kept. PLY is binary
    and stores float32 vertices as float32 and any other float type as float64 (bit-exact round trip); OBJ
    and OFF are text with enough digits to round-trip the stored precision.

    Args:
        path: destination; the suffix (``.ply``, ``.obj``, ``.off`` or ``.stl``) picks the format. Missing
            parent folders are created. STL holds triangles only: no colours, no point clouds, no unused
            vertices, and float32 coordinates.
        verts: ``(V, 3)`` vertex positions, all finite.
        faces: ``(F, 3)`` vertex indices in ``[0, V)``; ``(0, 3)`` writes a point cloud.
        vertex_colors: optional ``(V, 3)`` RGB or ``(V, 4)`` RGBA, uint8 in 0-255 or floats in [0, 1].

    Raises:
        ValueError: for an unknown suffix, a bad shape, non-finite coordinates, out-of-range faces or colors.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _WRITERS_BY_SUFFIX:
        raise ValueError(f"cannot write mesh {path}: suffix must be one of {_WRITERS_BY_SUFFIX}, got {suffix!r}")
    _check_mesh_to_save(verts, faces)
    colors = None if vertex_colors is None else _colors_to_uint8(vertex_colors, len(verts))
    verts = np.ascontiguousarray(verts, dtype=np.float32 if verts.dtype == np.float32 else np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if suffix == ".stl" and len(faces) == 0:
        raise ValueError(f"cannot write mesh {path}: STL stores triangles, and this is a point cloud")
    writer = {".ply": _write_ply, ".obj": _write_obj, ".off": _write_off, ".stl": _write_stl}[suffix]
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomically(path, lambda handle: writer(handle, verts, faces, colors))


# ----------------------------------------------------------------------------------------------- reading


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _read_simple_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """A binary PLY of vertices (x, y, z first) and triangles (one index list) read with NumPy alone, or None
    for anything else (ASCII, other elements or face properties, polygons), which trimesh then reads: the
    common files load without importing trimesh (about 0.4 s of a command's start-up)."""
    with open(path, "rb") as handle:
        head = handle.read(1 << 16)
        end = head.find(b"end_header\n")
        if not head.startswith(b"ply") or end < 0:
            return None
        lines = head[:end].decode("ascii", errors="replace").splitlines()
        formats = [line.split() for line in lines if line.startswith("format")]
        if len(formats) != 1 or formats[0][1] not in ("binary_little_endian", "binary_big_endian"):
            return None
        order = "<" if formats[0][1] == "binary_little_endian" else ">"
        elements: list[tuple[str, int, list[list[str]]]] = []
        for line in lines:
            words = line.split()
            if words[:1] == ["element"] and len(words) == 3:
                elements.append((words[1], int(words[2]), []))
            elif words[:1] == ["property"] and elements:
                elements[-1][2].append(words[1:])
        if [e[0] for e in elements] not in (["vertex"], ["vertex", "face"]):
            return None
        (_, num_verts, vertex_props), *face = elements
        if not vertex_props or any(len(p) != 2 or p[0] not in _PLY_TYPES for p in vertex_props):
            return None
        if [p[1] for p in vertex_props[:3]] != ["x", "y", "z"]:
            return None
        vertex_dtype = np.dtype([(name, order + _PLY_TYPES[kind]) for kind, name in vertex_props])
        handle.seek(end + len(b"end_header\n"))
        vertex_data = np.fromfile(handle, dtype=vertex_dtype, count=num_verts)
        if len(vertex_data) != num_verts:
            return None
        verts = np.stack([vertex_data[axis].astype(np.float64) for axis in ("x", "y", "z")], axis=1)
        if not face or face[0][1] == 0:
            return (verts, np.zeros((0, 3), dtype=np.int64)) if not face or not face[0][2] else None
        _, num_faces, face_props = face[0]
        if len(face_props) != 1 or face_props[0][:1] != ["list"] or face_props[0][3] not in ("vertex_indices",
                                                                                            "vertex_index"):
            return None
        count_type, index_type = face_props[0][1], face_props[0][2]
        if count_type not in _PLY_TYPES or index_type not in _PLY_TYPES:
            return None
        face_dtype = np.dtype([("count", order + _PLY_TYPES[count_type]), ("index", order + _PLY_TYPES[index_type], 3)])
        face_data = np.fromfile(handle, dtype=face_dtype, count=num_faces)
        if len(face_data) != num_faces or not (face_data["count"] == 3).all() or handle.read(1):
            return None  # polygons, or bytes left over: not the simple layout
        return verts, face_data["index"].astype(np.int64)


def _read_simple_off(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """An OFF file of triangles without comments or colours read with NumPy alone, or None (trimesh reads it)."""
    text = path.read_bytes().decode("ascii", errors="replace")
    if "#" in text:
        return None
    words = text.split()
    if not words or words[0] != "OFF" or len(words) < 4:
        return None
    try:
        num_verts, num_faces = int(words[1]), int(words[2])
        numbers = np.array(words[4:], dtype=np.float64)
    except ValueError:
        return None
    if len(numbers) != 3 * num_verts + 4 * num_faces:
        return None
    verts = numbers[: 3 * num_verts].reshape(-1, 3)
    faces = numbers[3 * num_verts:].reshape(-1, 4)
    if not (faces[:, 0] == 3).all():
        return None
    return verts, faces[:, 1:].astype(np.int64)


_FAST_READERS = {".ply": _read_simple_ply, ".off": _read_simple_off}


def _read_with_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    # fix_texture=False and skip_materials=True stop the PLY reader from splitting vertices at texture seams.
    loaded = trimesh.load(path, process=False, maintain_order=True, fix_texture=False, skip_materials=True)
    geometries = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    verts_parts, faces_parts, offset = [], [], 0
    for geometry in geometries:
        if isinstance(geometry, trimesh.Trimesh):
            faces_parts.append(np.asarray(geometry.faces, dtype=np.int64).reshape(-1, 3) + offset)
        elif not isinstance(geometry, trimesh.PointCloud):
            continue  # curves and other non-surface geometry carry no vertices we could match
        verts_parts.append(np.asarray(geometry.vertices, dtype=np.float64).reshape(-1, 3))
        offset += len(verts_parts[-1])
    if not verts_parts:
        raise ValueError(f"trimesh found no mesh or point cloud in it (got {type(loaded).__name__})")
    faces = np.concatenate(faces_parts) if faces_parts else np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(verts_parts), faces


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Positions from ``v`` lines and the position index of each ``f`` corner (``i``, ``i/t``, ``i//n``, ``i/t/n``)."""
    text = path.read_bytes().decode("utf-8", errors="replace").replace("\\\n", " ")
    verts: list[list[float]] = []
    triangles: list[tuple[int, int, int]] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0] not in ("v", "f"):
            continue  # comments, vt, vn, groups, materials, lines and points do not change the surface
        try:
            if tokens[0] == "v":
                if len(tokens) < 4:
                    raise ValueError("a vertex needs 3 coordinates")
                verts.append([float(t) for t in tokens[1:4]])
                continue
            corners = [int(token.split("/")[0]) for token in tokens[1:]]
        except ValueError as err:
            raise ValueError(f"line {line_number} {line.strip()[:60]!r}: {err}") from err
        if len(corners) < 3:
            raise ValueError(f"line {line_number} {line.strip()[:60]!r}: a face needs at least 3 vertices")
        if 0 in corners:
            raise ValueError(f"line {line_number} {line.strip()[:60]!r}: OBJ indices start at 1")
        # Positive indices are 1-based; negative ones count back from the last vertex read so far.
        polygon = [c - 1 if c > 0 else len(verts) + c for c in corners]
        triangles.extend((polygon[0], polygon[i], polygon[i + 1]) for i in range(1, len(polygon) - 1))
    verts_array = np.array(verts, dtype=np.float64).reshape(-1, 3)
    faces_array = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    return verts_array, faces_array


def _declared_vertex_count(path: Path) -> int | None:
    """The vertex count a PLY or OFF header declares, or None for other formats or unusual headers."""
    suffix = path.suffix.lower()
    with open(path, "rb") as handle:
        head = handle.read(1 << 16)
    if suffix == ".ply":
        for raw in head.split(b"end_header")[0].splitlines():
            words = raw.split()
            if len(words) == 3 and words[:2] == [b"element", b"vertex"]:
                return int(words[2])
        return None
    if suffix == ".off":
        lines = [line.split(b"#")[0].split() for line in head.splitlines()]
        words = [word for line in lines for word in line][:4]
        if words and words[0].endswith(b"OFF"):
            words = words[1:]
        try:
            return int(words[0])
        except (IndexError, ValueError):
            return None
    return None


# ----------------------------------------------------------------------------------------------- writing


def _check_mesh_to_save(verts: np.ndarray, faces: np.ndarray) -> None:
    if not np.isfinite(verts).all():
        bad = int(np.flatnonzero(~np.isfinite(verts).all(axis=1))[0])
        raise ValueError(f"cannot write mesh: vertex {bad} is {verts[bad].tolist()} (not finite)")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        bad = int(np.flatnonzero(((faces < 0) | (faces >= len(verts))).any(axis=1))[0])
        raise ValueError(f"cannot write mesh: face {bad} is {faces[bad].tolist()}, outside 0..{len(verts) - 1}")


def _colors_to_uint8(colors: np.ndarray, num_verts: int) -> np.ndarray:
    if colors.ndim != 2 or colors.shape[0] != num_verts or colors.shape[1] not in (3, 4):
        raise ValueError(f"vertex_colors must be ({num_verts}, 3) or ({num_verts}, 4), got {colors.shape}")
    if np.issubdtype(colors.dtype, np.floating):
        if not (np.isfinite(colors).all() and colors.min() >= 0.0 and colors.max() <= 1.0):
            raise ValueError("float vertex_colors must lie in [0, 1]")
        return np.round(colors * 255.0).astype(np.uint8)
    if colors.dtype != np.uint8:
        raise ValueError(f"vertex_colors must be uint8 or float, got {colors.dtype}")
    return colors


def _write_atomically(path: Path, write: Callable[[BinaryIO], None]) -> None:
    # os.open with mode 0o666 lets the umask decide the permissions, as for any normally created file.
    temp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def _float_format(verts: np.ndarray) -> str:
    # Shortest printf precisions that round-trip every float32 / float64 value exactly.
    return "%.9g" if verts.dtype == np.float32 else "%.17g"


def _write_ply(handle: BinaryIO, verts: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> None:
    coord = "float" if verts.dtype == np.float32 else "double"
    fields = [(axis, verts.dtype.newbyteorder("<")) for axis in "xyz"]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(verts)}"]
    header += [f"property {coord} {axis}" for axis in "xyz"]
    if colors is not None:
        channels = ("red", "green", "blue", "alpha")[: colors.shape[1]]
        fields += [(channel, np.uint8) for channel in channels]
        header += [f"property uchar {channel}" for channel in channels]
    if len(faces):
        if len(verts) > np.iinfo(np.int32).max:
            raise ValueError(f"PLY faces use int32 indices; {len(verts)} vertices are too many")
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    handle.write(("\n".join(header) + "\nend_header\n").encode("ascii"))

    vertex_rows = np.empty(len(verts), dtype=fields)
    for column, axis in enumerate("xyz"):
        vertex_rows[axis] = verts[:, column]
    if colors is not None:
        for column, channel in enumerate(("red", "green", "blue", "alpha")[: colors.shape[1]]):
            vertex_rows[channel] = colors[:, column]
    handle.write(vertex_rows.tobytes())
    if len(faces):
        face_rows = np.empty(len(faces), dtype=[("count", np.uint8), ("index", "<i4", (3,))])
        face_rows["count"] = 3
        face_rows["index"] = faces
        handle.write(face_rows.tobytes())


def _write_obj(handle: BinaryIO, verts: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> None:
    handle.write(b"# written by ud2e\n")
    if colors is None:
        np.savetxt(handle, verts, fmt="v " + " ".join([_float_format(verts)] * 3))
    else:
        # The common "v x y z r g b" extension (colours as floats in [0, 1]); alpha has no place in it.
        rgb = colors[:, :3].astype(np.float64) / 255.0
        fmt = "v " + " ".join([_float_format(verts)] * 3 + ["%.6g"] * 3)
        np.savetxt(handle, np.concatenate([verts.astype(np.float64), rgb], axis=1), fmt=fmt)
    if len(faces):
        np.savetxt(handle, faces + 1, fmt="f %d %d %d")


def _write_off(handle: BinaryIO, verts: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> None:
    handle.write(b"OFF\n" if colors is None else b"COFF\n")
    handle.write(f"{len(verts)} {len(faces)} 0\n".encode("ascii"))
    coords = [_float_format(verts)] * 3
    if colors is None:
        np.savetxt(handle, verts, fmt=" ".join(coords))
    else:
        rgba = colors if colors.shape[1] == 4 else np.concatenate([colors, np.full((len(colors), 1), 255)], 1)
        rows = np.concatenate([verts.astype(np.float64), rgba.astype(np.float64)], axis=1)
        np.savetxt(handle, rows, fmt=" ".join(coords + ["%d"] * 4))
    if len(faces):
        np.savetxt(handle, faces, fmt="3 %d %d %d")


def _write_stl(handle: BinaryIO, verts: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> None:
    del colors  # STL has no vertex colours
    triangles = verts[faces]  # (F, 3, 3)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    rows = np.zeros(len(faces), dtype=[("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    rows["normal"] = normals
    rows["corners"] = triangles
    handle.write(b"binary STL written by ud2e".ljust(80, b" "))
    handle.write(np.array([len(faces)], dtype="<u4").tobytes())
    handle.write(rows.tobytes())
