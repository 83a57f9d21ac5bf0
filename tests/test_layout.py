"""The package layout keeps its floors: every `ud2e` import, lazy ones included, points down, never sideways
between flows (docs/ARCHITECTURE.md, "The folders and the data flow"). `match` is the matching engine the other
flows measure and learn from (evaluate's default route, the self-training teacher): they may stand on it, it
on none of them."""

import ast
import importlib
from pathlib import Path

import pytest

import ud2e

PACKAGE = Path(ud2e.__file__).parent
LAYERS = {"mesh", "deform", "nn", "losses", "data", "viz"}
GEOMETRY = {"mesh", "deform", "losses"}
FLOWS = {"train", "match", "evaluate", "apps"}
ROOT_MODULES = {"__init__", "__main__", "config", "outputs"}


def _part(dotted: str) -> str:
    """The top-level part of `ud2e.<part>...` (a package or a root module)."""
    return dotted.split(".")[1] if dotted.count(".") else ""


def ud2e_imports(path: Path) -> set[str]:
    """Every ud2e module a file imports, wherever the import statement sits (functions too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("ud2e.")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "ud2e":
                found |= {f"ud2e.{a.name}" for a in node.names}
            elif node.module.startswith("ud2e."):
                found.add(node.module)
    return found


def allowed(floor: str) -> set[str]:
    """The top-level parts that modules of `floor` may import."""
    if floor in LAYERS:
        return LAYERS | {"config", "__version__"}
    if floor == "core":
        return LAYERS | {"core", "config"}
    if floor == "match":
        return LAYERS | {"core", "config", "outputs", "match"}
    if floor in FLOWS:
        return LAYERS | {"core", "config", "outputs", "match", floor}
    if floor == "experiments":
        return LAYERS | FLOWS | {"core", "config", "outputs", "experiments"}
    if floor == "__main__":
        return {"cli"}
    if floor in ROOT_MODULES:  # config and outputs serve every floor, so they stand on none
        return set()
    return LAYERS | FLOWS | {"core", "config", "outputs", "experiments", "cli", "__version__"}  # cli


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "assets" not in p.parts)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    rel = path.relative_to(PACKAGE)
    floor = rel.parts[0] if len(rel.parts) > 1 else path.stem
    bad = sorted(m for m in ud2e_imports(path) if _part(m) not in allowed(floor))
    if floor in GEOMETRY:
        bad += sorted(m for m in ud2e_imports(path) if _part(m) == "nn")
    assert bad == [], f"{rel} ({floor}) imports {bad}"


def test_the_checker_sees_lazy_and_sideways_imports(tmp_path):
    """The checker itself: an import inside a function counts, and match importing train is caught."""
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from ud2e.train.loop import train\n    import ud2e.core.route\n")
    assert ud2e_imports(module) == {"ud2e.train.loop", "ud2e.core.route"}
    assert "train" not in allowed("match") and "evaluate" not in allowed("match") and "core" not in allowed("mesh")
    assert "train" not in allowed("evaluate") and "evaluate" not in allowed("train") and "apps" not in allowed("train")


def test_the_root_holds_only_the_shared_modules():
    assert {p.stem for p in PACKAGE.glob("*.py")} == ROOT_MODULES
    folders = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert folders == LAYERS | FLOWS | {"core", "experiments", "cli"}


def test_the_public_entry_points_stay_importable():
    from ud2e.match import Matcher, MatchOptions, MatchResult, default_checkpoint  # noqa: F401
    from ud2e.match.matcher import Matcher as matcher_class

    assert Matcher is matcher_class
    assert importlib.import_module("ud2e.train").train is importlib.import_module("ud2e.train.loop").train
    from ud2e.evaluate import EvaluationOptions, evaluate_checkpoint  # noqa: F401
    from ud2e.apps import interpolate, retrieve, transfer_pose  # noqa: F401
