"""The dependency arrows of the house, checked on the source: no wrong-way imports, no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("raiden_platform", "flows")

# What each area may import from inside the project (besides itself, errors and settings).
ALLOWED: dict[str, set[str]] = {
    "raiden_platform.devices": {"raiden_platform.episode", "raiden_platform.kinematics"},
    "raiden_platform.recording": {
        "raiden_platform.devices", "raiden_platform.episode", "raiden_platform.rig",
        "raiden_platform.db", "raiden_platform.upstream_episode", "raiden_platform.kinematics",
        "raiden_platform.calibration",
    },
    "raiden_platform.conversion": {
        "raiden_platform.episode", "raiden_platform.upstream_episode",
        "raiden_platform.kinematics",
    },
    # Forward kinematics and the calibration file: pure, below devices and conversion.
    "raiden_platform.kinematics": set(),
    "raiden_platform.upstream_episode": {"raiden_platform.episode"},
    "raiden_platform.datasets": {"raiden_platform.episode", "raiden_platform.conversion.layout"},
    "raiden_platform.db": set(),
    # Calibration solves from images and poses: pure, it opens no device, database or file.
    # Of kinematics it uses the calibration file's typed result.
    "raiden_platform.calibration": {"raiden_platform.kinematics"},
    "raiden_platform.storage": set(),
    # Rerun's view of a processed episode: pure, like conversion.
    "raiden_platform.viewer": {"raiden_platform.conversion.layout"},
    # The console sits on top like the CLI; of conversion it reads only the file layout.
    "raiden_platform.web": {
        "raiden_platform.db", "raiden_platform.storage", "raiden_platform.conversion.layout",
    },
}  # fmt: skip
SHARED = {
    "raiden_platform", "raiden_platform.errors", "raiden_platform.settings",
    "raiden_platform.pacing", "raiden_platform.atomic_files", "raiden_platform.optics",
    "raiden_platform.zed_sdk", "raiden_platform.manifest_paths", "raiden_platform.prefect_api",
    "raiden_platform.episode_ref", "raiden_platform.charuco", "raiden_platform.clocks",
}  # fmt: skip
# The pure core never touches a database, an object store or the orchestrator.
FORBIDDEN_EXTERNAL = {
    "raiden_platform.conversion": {"sqlalchemy", "prefect", "boto3", "alembic"},
    "raiden_platform.upstream_episode": {"sqlalchemy", "prefect", "boto3", "alembic"},
    "raiden_platform.kinematics": {"sqlalchemy", "prefect", "boto3", "alembic", "yam_common"},
    # The console orchestrates nothing: no Prefect in it (a flow-run link is a URL).
    "raiden_platform.web": {"prefect"},
    "raiden_platform.viewer": {"sqlalchemy", "prefect", "boto3", "alembic"},
    "raiden_platform.calibration": {"sqlalchemy", "prefect", "boto3", "alembic"},
    # The dataset writer and verifier: no database, orchestrator or store, no lerobot or torch.
    "raiden_platform.datasets": {
        "sqlalchemy",
        "prefect",
        "boto3",
        "alembic",
        "lerobot",
        "torch",
        "datasets",
    },
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(path): path for pkg in PACKAGES for path in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        graph[name] = {imp for imp in _imports(path) if imp in modules and imp != name}
    return graph


def _area(module: str) -> str | None:
    return next((area for area in ALLOWED if module == area or module.startswith(area + ".")), None)


def _within(module: str, prefixes: set[str]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


GRAPH = _graph()


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _area(m)))
def test_imports_point_one_way(module: str) -> None:
    area = _area(module)
    assert area is not None
    allowed = ALLOWED[area] | {area} | SHARED
    wrong = sorted(imp for imp in GRAPH[module] if not _within(imp, allowed) and imp not in SHARED)
    assert not wrong, f"{module} must not import {wrong}"


def test_conversion_stays_pure() -> None:
    offenders = []
    for module in GRAPH:
        area = _area(module)
        if area not in FORBIDDEN_EXTERNAL:
            continue
        path = ROOT / Path(*module.split("."))
        path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
        banned = FORBIDDEN_EXTERNAL[area]
        offenders += [(module, i) for i in _imports(path) if i.split(".")[0] in banned]
    assert not offenders, offenders


def test_no_import_cycles() -> None:
    visiting: list[str] = []
    done: set[str] = set()

    def visit(module: str) -> None:
        if module in done:
            return
        if module in visiting:
            cycle = [*visiting[visiting.index(module) :], module]
            raise AssertionError("import cycle: " + " -> ".join(cycle))
        visiting.append(module)
        for target in sorted(GRAPH[module]):
            # Importing a package's own __init__ from inside it is not a cycle worth flagging.
            if not module.startswith(target + "."):
                visit(target)
        visiting.pop()
        done.add(module)

    for module in sorted(GRAPH):
        visit(module)


def test_the_checker_sees_imports() -> None:
    assert "raiden_platform.db.states" in GRAPH["raiden_platform.db.models"]
    assert _within("raiden_platform.db.models", {"raiden_platform.db"})


def test_files_stay_small() -> None:
    long_files = [
        (str(path.relative_to(ROOT)), n)
        for pkg in (*PACKAGES, "migrations")
        for path in (ROOT / pkg).rglob("*.py")
        if (n := len(path.read_text().splitlines())) > 400
    ]
    assert not long_files, f"split these by job: {long_files}"
