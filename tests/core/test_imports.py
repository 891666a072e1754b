"""core/ stays transport-free: no zenoh, mcap, argparse or socket anywhere in it."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "core"
FORBIDDEN = {"zenoh", "mcap", "argparse", "socket"}


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "id", None) == "__import__"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            roots.add(str(node.args[0].value).split(".")[0])
    return roots


def test_core_imports_no_transport() -> None:
    files = sorted(CORE.rglob("*.py"))
    assert files, "core/ has no Python files"
    found = {str(f.relative_to(CORE)): _imported_roots(f) & FORBIDDEN for f in files}
    bad = {name: roots for name, roots in found.items() if roots}
    assert not bad, f"core/ must import none of {sorted(FORBIDDEN)}; found {bad}"


def test_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("import os\nfrom zenoh import Config\n")
    assert _imported_roots(f) & FORBIDDEN == {"zenoh"}


#: What each core package may import from the rest of core (docs/architecture.md): the
#: pipeline's order — model, then stream, then identification; the simulator and scoring on
#: top; the control law on its own. ``errors`` is open to all.
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "model": {"errors"},
    "stream": {"errors", "model"},
    "control": {"errors"},
    "ident": {"errors", "model", "stream"},
    "sim": {"errors", "model", "stream", "control"},
    "eval": {"errors", "model", "stream", "ident"},
}


def _core_targets(text: str, rel: tuple[str, ...]) -> set[str]:
    """The core packages a core file imports (absolute ``propid.core.X`` or relative), for a
    file at ``core/<rel>``."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(text)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level:  # relative to the file's package
            base = list(rel[:-1])[: len(rel) - node.level]
            names = [".".join(["propid", "core", *base, *filter(None, [node.module])])]
        elif isinstance(node, ast.ImportFrom) and node.module == "propid.core":
            names = [f"propid.core.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for n in names:
            parts = n.split(".")
            if parts[:2] == ["propid", "core"] and len(parts) > 2:
                out.add(parts[2])
    return out


def test_core_packages_import_only_what_the_architecture_allows() -> None:
    bad = {}
    for f in sorted(CORE.rglob("*.py")):
        rel = f.relative_to(CORE).parts
        pkg = rel[0] if len(rel) > 1 else Path(rel[0]).stem
        if pkg == "__init__":
            continue
        assert pkg in ALLOWED, f"core/{pkg} is not in docs/architecture.md's import rules"
        extra = _core_targets(f.read_text(), rel) - ALLOWED[pkg] - {pkg}
        if extra:
            bad[str(f.relative_to(CORE))] = sorted(extra)
    assert not bad, f"imports against the layering (docs/architecture.md): {bad}"


def test_layering_checker_resolves_absolute_and_relative_imports() -> None:
    text = "from propid.core.ident.segmenter import Segmenter\nfrom ..sim import world\n"
    assert _core_targets(text, ("model", "x.py")) == {"ident", "sim"}
    assert _core_targets("from . import regressors\n", ("model", "x.py")) == {"model"}
    assert _core_targets("from propid.core import errors\n", ("model", "x.py")) == {"errors"}
