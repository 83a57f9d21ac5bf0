"""Loaders for the human-shape datasets users already have, in the layout each is distributed in.

Every loader is a sequence of `Shape` (`len`, `ds[i]`, iteration), has a `.name`, and where persons are
known a `.subject(i)`. Construction only lists and checks files (a half-downloaded dataset fails at once
with the missing names); meshes are read when indexed.

Shapes: each item is a `Shape` with verts (V, 3) float32, faces (F, 3) int64, gt_index (R,) int64 or None.
"""

from __future__ import annotations

import re
from collections.abc import Hashable, Sequence
from pathlib import Path

import h5py
import numpy as np

from ud2e.data.shape import Shape, read_mesh_file

MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb", ".gltf")
FAUST_POSES_PER_SUBJECT = 10


def _index(i: int | np.integer, n: int) -> int:
    if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
        raise TypeError(f"dataset index must be an int, got {type(i).__name__}")
    if not -n <= i < n:
        raise IndexError(f"index {i} out of range for a dataset of {n} shapes")
    return int(i) % n


def _names(numbers: Sequence[int], pattern: str, limit: int = 8) -> str:
    shown = ", ".join(pattern.format(k) for k in list(numbers)[:limit])
    return shown + (f" and {len(numbers) - limit} more" if len(numbers) > limit else "")


def _numbered(folder: Path, regex: str) -> dict[int, Path]:
    """Files of `folder` whose name matches `regex` (one group: the number), by number."""
    if not folder.is_dir():
        return {}
    found = {}
    for path in folder.iterdir():
        match = re.fullmatch(regex, path.name)
        if match:
            found[int(match.group(1))] = path
    return found


def _check_complete(label: str, folder: Path, found: dict[int, Path], pattern: str, counts: tuple[int, ...]) -> None:
    """Raise unless the numbers found are exactly 0..n-1 for one of `counts`, naming what is missing."""
    numbers = set(found)
    if any(numbers == set(range(n)) for n in counts):
        return
    fitting = [n for n in sorted(counts) if n > max(numbers)]
    expected = fitting[0] if fitting else max(counts)
    missing = sorted(set(range(expected)) - numbers)
    extra = sorted(numbers - set(range(max(counts))))
    accepted = " or ".join(f"{_names([0], pattern)}..{_names([n - 1], pattern)} ({n} files)" for n in counts)
    problem = f"missing {_names(missing, pattern)}" if missing else f"unexpected {_names(extra, pattern)}"
    raise ValueError(f"{label}: {folder} holds {len(numbers)} files, expected {accepted}; {problem}")


class _FileDataset(Sequence):
    """A list of mesh files read lazily; `shared_topology` adds gt_index = arange(V) and checks V and F."""

    scale_to_metres = 1.0  # every file-based dataset here is distributed in metres (a folder is assumed so)

    def __init__(self, name: str, paths: list[Path], subjects: list[Hashable | None], *, shared_topology: bool):
        self.name = name
        self._paths = paths
        self._subjects = subjects
        self._shared = shared_topology
        self._reference: tuple[str, int, int] | None = None  # (name, V, F) of the first shape read

    def __len__(self) -> int:
        return len(self._paths)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, shapes={len(self)})"

    def path(self, i: int | np.integer) -> Path:
        """The file of shape `i`."""
        return self._paths[_index(i, len(self))]

    def _shape_name(self, path: Path) -> str:
        return path.stem

    def _check_topology(self, name: str, verts: np.ndarray, faces: np.ndarray) -> None:
        if self._reference is None:
            self._reference = (name, len(verts), len(faces))
        elif self._reference[1:] != (len(verts), len(faces)):
            first, v, f = self._reference
            raise ValueError(
                f"{self.name}: {name} has {len(verts)} vertices and {len(faces)} faces, but {first} has {v} and "
                f"{f}; this dataset has one shared topology"
            )

    def __getitem__(self, i: int | np.integer) -> Shape:  # type: ignore[override]
        path = self._paths[_index(i, len(self))]
        verts, faces = read_mesh_file(path)
        name = self._shape_name(path)
        if not self._shared:
            return Shape(name=name, verts=verts, faces=faces)
        self._check_topology(name, verts, faces)
        return Shape(name=name, verts=verts, faces=faces, gt_index=np.arange(len(verts)))


class _PersonFiles(_FileDataset):
    """A `_FileDataset` whose files belong to known persons."""

    def subject(self, i: int | np.integer) -> Hashable | None:
        """Person id of shape `i` (None where the dataset does not say)."""
        return self._subjects[_index(i, len(self))]


def _require_dir(label: str, root: Path, expected: str) -> None:
    if not root.is_dir():
        what = "is not a folder" if root.exists() else "does not exist"
        raise ValueError(f"{label} root {root} {what}; expected {expected}")


class FaustRegistrations(_PersonFiles):
    """MPI-FAUST registrations: 10 people x 10 poses, 6890 vertices, one SMPL topology, metres.

    Accepted layouts: `ROOT/training/registrations/tr_reg_XXX.ply` (official, 100 files),
    `ROOT/registrations/tr_reg_XXX.ply` or the files directly in ROOT; with exactly 100 files (000-099) or
    the 80-file development subset (000-079). subject(i) = file number // 10; gt_index = arange(V).

    Args:
        root: dataset root.
    """

    def __init__(self, root: str | Path):
        root = Path(root)
        expected = "training/registrations/tr_reg_000.ply .. tr_reg_099.ply (or registrations/, 80-file subset)"
        _require_dir("faust", root, expected)
        folders = [root / "training" / "registrations", root / "registrations", root]
        for folder in folders:
            found = _numbered(folder, r"tr_reg_(\d{3})\.ply")
            if found:
                break
        else:
            raise ValueError(f"faust root {root}: expected {expected} but found none")
        _check_complete(f"faust root {root}", folder, found, "tr_reg_{:03d}.ply", (100, 80))
        numbers = sorted(found)
        super().__init__(
            "faust",
            [found[k] for k in numbers],
            [k // FAUST_POSES_PER_SUBJECT for k in numbers],
            shared_topology=True,
        )


class FaustScans(_PersonFiles):
    """MPI-FAUST raw scans (about 170k vertices, holes, no ground truth: gt_index None).

    Reads `ROOT/training/scans/tr_scan_XXX.ply` (100, subject = number // 10) when present, then
    `ROOT/test/scans/test_scan_XXX.ply` (200, subject unknown: None), in that order.

    Args:
        root: dataset root.
    """

    def __init__(self, root: str | Path):
        root = Path(root)
        expected = "test/scans/test_scan_000.ply .. test_scan_199.ply and/or training/scans/tr_scan_000.ply .."
        _require_dir("faust_scans", root, expected)
        paths: list[Path] = []
        subjects: list[Hashable | None] = []
        for folder, stem, count, known in (
            (root / "training" / "scans", "tr_scan_", 100, True),
            (root / "test" / "scans", "test_scan_", 200, False),
        ):
            found = _numbered(folder, stem + r"(\d{3})\.ply")
            if not found:
                continue
            _check_complete(f"faust_scans root {root}", folder, found, stem + "{:03d}.ply", (count,))
            paths += [found[k] for k in sorted(found)]
            subjects += [k // FAUST_POSES_PER_SUBJECT if known else None for k in sorted(found)]
        if not paths:
            raise ValueError(f"faust_scans root {root}: expected {expected} but found none")
        super().__init__("faust_scans", paths, subjects, shared_topology=False)


class FaustRemeshed(Sequence):
    """FAUST_r: the remeshed FAUST shapes (about 5000 vertices, own connectivity each) with `.vts` ground truth.

    Layouts: `ROOT/train/` (and `ROOT/test/`) holding `tr_reg_XXX.off` beside `tr_reg_XXX.vts`;
    `ROOT/off/` + `ROOT/corres/`; `ROOT/shapes/` + `ROOT/correspondences/`; or both kinds directly in ROOT.
    100 shapes or the 80-shape development subset. A `.vts` file has one 1-based vertex id per row; row k
    is the same body point on every shape (rows repeat vertices); gt_index holds those ids minus 1.
    Every shape was scaled on its own so that its Y extent is 1, so the exact factor to metres is unknown
    and `Shape.scale_to_metres` is None; the dataset attribute `scale_to_metres` = 1.75 is the median factor
    measured against the registrations of shapes 000-079 (range 1.59-2.18: poses with raised arms are
    taller), for code that wants roughly metric shapes. subject(i) = number // 10.
    `template_index` is `sampleID.vts` minus 1 (row k -> SMPL vertex) when present, else None.

    Args:
        root: dataset root.
    """

    scale_to_metres = 1.75

    def __init__(self, root: str | Path):
        root = Path(root)
        self.name = "faust_r"
        expected = "train/tr_reg_000.off beside train/tr_reg_000.vts (or off/ + corres/, shapes/ + correspondences/)"
        _require_dir("faust_r", root, expected)
        layouts = [
            [("train", "train"), ("test", "test")],
            [("off", "corres")],
            [("shapes", "correspondences")],
            [(".", ".")],
        ]
        for layout in layouts:
            meshes: dict[int, Path] = {}
            truths: dict[int, Path] = {}
            for mesh_dir, vts_dir in layout:
                meshes |= _numbered(root / mesh_dir, r"tr_reg_(\d{3})\.off")
                truths |= _numbered(root / vts_dir, r"tr_reg_(\d{3})\.vts")
            if meshes:
                break
        else:
            raise ValueError(f"faust_r root {root}: expected {expected} but found no tr_reg_XXX.off")
        lonely = sorted(set(meshes) - set(truths))
        if lonely:
            raise ValueError(
                f"faust_r root {root}: no ground truth {_names(lonely, 'tr_reg_{:03d}.vts')} beside the .off files"
            )
        orphans = sorted(set(truths) - set(meshes))
        if orphans:
            raise ValueError(
                f"faust_r root {root}: missing {_names(orphans, 'tr_reg_{:03d}.off')} (its .vts is there)"
            )
        _check_complete(f"faust_r root {root}", meshes[min(meshes)].parent, meshes, "tr_reg_{:03d}.off", (100, 80))
        self._numbers = sorted(meshes)
        self._meshes, self._truths = meshes, truths
        self._rows: tuple[str, int] | None = None  # (name, R) of the first shape read
        samples = [folder / "sampleID.vts" for folder in [root / d for d, _ in layout] + [root]]
        sample = next((path for path in samples if path.is_file()), None)
        self.template_index = None if sample is None else self._read_vts(sample, None)

    def __len__(self) -> int:
        return len(self._numbers)

    def __repr__(self) -> str:
        return f"FaustRemeshed(name={self.name!r}, shapes={len(self)})"

    def path(self, i: int | np.integer) -> Path:
        """The `.off` file of shape `i`."""
        return self._meshes[self._numbers[_index(i, len(self))]]

    def subject(self, i: int | np.integer) -> int:
        """Person id of shape `i` (file number // 10)."""
        return self._numbers[_index(i, len(self))] // FAUST_POSES_PER_SUBJECT

    @staticmethod
    def _read_vts(path: Path, num_verts: int | None) -> np.ndarray:
        try:
            ids = np.loadtxt(path, dtype=np.int64, ndmin=1)
        except ValueError as error:
            raise ValueError(f"cannot read ground truth {path}: {error}") from error
        if ids.ndim != 1 or len(ids) == 0:
            raise ValueError(f"ground truth {path} must hold one vertex id per row, got shape {ids.shape}")
        top = num_verts if num_verts is not None else ids.max()
        if ids.min() < 1 or ids.max() > top:
            raise ValueError(f"ground truth {path}: ids must be 1-based in 1..{top}, got {ids.min()}..{ids.max()}")
        return ids - 1

    def __getitem__(self, i: int | np.integer) -> Shape:  # type: ignore[override]
        number = self._numbers[_index(i, len(self))]
        verts, faces = read_mesh_file(self._meshes[number])
        gt_index = self._read_vts(self._truths[number], len(verts))
        name = f"tr_reg_{number:03d}"
        if self._rows is None:
            self._rows = (name, len(gt_index))
        elif self._rows[1] != len(gt_index):
            first, rows = self._rows
            raise ValueError(f"faust_r: {name}.vts has {len(gt_index)} rows but {first}.vts has {rows}")
        return Shape(name=name, verts=verts, faces=faces, gt_index=gt_index, scale_to_metres=None)


class DFaust(Sequence):
    """Dynamic FAUST registrations: `ROOT/registrations_f.hdf5` and/or `ROOT/registrations_m.hdf5`.

    Each file holds datasets named `<subject id>_<sequence>` of shape (6890, 3, T) and a `faces` dataset
    (F, 3); every frame is one shape (one shared topology, gt_index = arange(V)). subject(i) is the id
    (a string such as "50002"). Only metadata is read at construction; the files are opened per access.

    Args:
        root: folder holding the hdf5 files.
        frame_step: keep every `frame_step`-th frame of each sequence (consecutive frames barely differ).
    """

    FILES = ("registrations_f.hdf5", "registrations_m.hdf5")
    scale_to_metres = 1.0

    def __init__(self, root: str | Path, *, frame_step: int = 1):
        root = Path(root)
        self.name = "dfaust"
        _require_dir("dfaust", root, " or ".join(self.FILES))
        if frame_step < 1:
            raise ValueError(f"frame_step must be >= 1, got {frame_step}")
        files = [root / name for name in self.FILES if (root / name).is_file()]
        if not files:
            raise ValueError(f"dfaust root {root}: expected {' or '.join(self.FILES)} but found neither")
        self._frames: list[tuple[Path, str, int]] = []  # (file, key, frame)
        self._faces: dict[Path, np.ndarray] = {}
        for path in files:
            try:
                with h5py.File(path, "r") as handle:
                    self._faces[path] = self._check_file(path, handle)
                    for key in sorted(k for k in handle.keys() if k != "faces"):
                        steps = handle[key].shape[2]
                        self._frames += [(path, key, t) for t in range(0, steps, frame_step)]
            except OSError as error:
                raise ValueError(f"cannot open dfaust file {path} (truncated or not hdf5?): {error}") from error

    @staticmethod
    def _check_file(path: Path, handle: h5py.File) -> np.ndarray:
        if "faces" not in handle or not isinstance(handle["faces"], h5py.Dataset):
            raise ValueError(f"dfaust file {path} has no 'faces' dataset; keys: {sorted(handle.keys())[:5]}")
        faces = np.asarray(handle["faces"][()], dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"dfaust file {path}: faces must be (F, 3), got {faces.shape}")
        for key in handle.keys():
            if key == "faces":
                continue
            item = handle[key]
            if not re.fullmatch(r"[^_]+_.+", key) or not isinstance(item, h5py.Dataset):
                raise ValueError(f"dfaust file {path}: entry {key!r} is not a '<subject>_<sequence>' dataset")
            if item.ndim != 3 or item.shape[1] != 3 or item.shape[0] <= faces.max():
                raise ValueError(
                    f"dfaust file {path}: {key} must be (V, 3, T) with V > {faces.max()} (faces), got {item.shape}"
                )
        return faces

    def __len__(self) -> int:
        return len(self._frames)

    def __repr__(self) -> str:
        return f"DFaust(name={self.name!r}, shapes={len(self)})"

    def sequence(self, i: int | np.integer) -> tuple[str, int]:
        """`(key, frame)` of shape `i`, e.g. ("50002_chicken_wings", 12)."""
        _, key, frame = self._frames[_index(i, len(self))]
        return key, frame

    def subject(self, i: int | np.integer) -> str:
        """Subject id of shape `i` (the part of the key before the first underscore)."""
        return self.sequence(i)[0].split("_", 1)[0]

    def __getitem__(self, i: int | np.integer) -> Shape:  # type: ignore[override]
        path, key, frame = self._frames[_index(i, len(self))]
        try:
            with h5py.File(path, "r") as handle:
                verts = np.asarray(handle[key][:, :, frame])
        except (OSError, KeyError) as error:
            raise ValueError(f"cannot read frame {frame} of {key} from {path}: {error}") from error
        return Shape(
            name=f"{key}_{frame:05d}", verts=verts, faces=self._faces[path], gt_index=np.arange(len(verts))
        )


class Coma(_PersonFiles):
    """CoMA faces: `ROOT/<subject>/<expression>/*.ply`, 5023 vertices, one FLAME topology.

    subject(i) is the subject folder name; gt_index = arange(V). Shape names are
    `<subject>/<expression>/<file stem>`.

    Args:
        root: dataset root.
    """

    def __init__(self, root: str | Path):
        root = Path(root)
        expected = "<subject>/<expression>/*.ply"
        _require_dir("coma", root, expected)
        paths: list[Path] = []
        subjects: list[Hashable | None] = []
        for subject_dir in sorted(p for p in root.iterdir() if p.is_dir()):
            expressions = sorted(p for p in subject_dir.iterdir() if p.is_dir())
            if not expressions:
                raise ValueError(f"coma root {root}: subject folder {subject_dir.name} has no expression folders")
            for expression_dir in expressions:
                files = sorted(expression_dir.glob("*.ply"))
                if not files:
                    where = f"{subject_dir.name}/{expression_dir.name}"
                    raise ValueError(f"coma root {root}: {where} holds no .ply files")
                paths += files
                subjects += [subject_dir.name] * len(files)
        if not paths:
            raise ValueError(f"coma root {root}: expected {expected} but found no subject folders")
        self._root = root
        super().__init__("coma", paths, subjects, shared_topology=True)

    def _shape_name(self, path: Path) -> str:
        return path.relative_to(self._root).with_suffix("").as_posix()

    def expression(self, i: int | np.integer) -> str:
        """Expression (sequence folder name) of shape `i`."""
        return self.path(i).parent.name


class MeshFolder(_FileDataset):
    """Any folder of meshes (ply, obj, off, stl, glb, gltf), in sorted name order, without ground truth.

    Args:
        root: the folder.
        recursive: also take meshes from sub-folders (names are then relative paths).
    """

    def __init__(self, root: str | Path, *, recursive: bool = False):
        root = Path(root)
        _require_dir("folder", root, "a folder of meshes")
        files = sorted(p for p in (root.rglob("*") if recursive else root.iterdir()) if p.is_file())
        paths = [p for p in files if p.suffix.lower() in MESH_SUFFIXES]
        if not paths:
            others = ", ".join(p.name for p in files[:5]) or "nothing"
            raise ValueError(f"folder {root} holds no meshes ({', '.join(MESH_SUFFIXES)}); found {others}")
        self._root = root
        super().__init__(f"folder:{root.name}", paths, [None] * len(paths), shared_topology=False)

    def _shape_name(self, path: Path) -> str:
        return path.relative_to(self._root).with_suffix("").as_posix()
