"""The one-way flow geometry → cam → export → machine, checked on the code itself.

Imports at any depth count (function-level ones too): a stage that reaches up into a later
one (or into ``pipeline``/``cli``, which import every stage) is a cycle waiting to happen.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "springcam"
#: the bottom every layer may use
BASE = {"errors", "tol", "typed", "params", "stages", "options", "forked"}
#: what each layer may import besides BASE (DESIGN.md: machine code never imports geometry)
ALLOWED = {
    "geometry": {"geometry"},
    "cam": {"geometry", "cam"},
    "export": {"geometry", "cam", "export"},
    "machine": {"export", "machine"},
}


def _springcam_imports(path: Path):
    """(line, top-level springcam module) of every import in ``path``, at any depth."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] if node.module != "springcam" else [
                f"springcam.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "springcam" and len(parts) > 1:
                yield node.lineno, parts[1]


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_no_stage_imports_a_later_one(layer):
    allowed = ALLOWED[layer] | BASE
    bad = [
        f"{path.relative_to(SRC)}:{line} imports springcam.{target}"
        for path in sorted((SRC / layer).rglob("*.py"))
        for line, target in _springcam_imports(path)
        if target not in allowed
    ]
    assert bad == []


def test_the_bottom_imports_no_stage():
    bad = [
        f"{name}.py:{line} imports springcam.{target}"
        for name in sorted(BASE)
        for line, target in _springcam_imports(SRC / f"{name}.py")
        if target not in BASE
    ]
    assert bad == []


def test_importing_the_shape_stage_does_not_load_the_pipeline():
    code = ("import sys, springcam.geometry.shape_opt\n"
            "print(sorted(m for m in sys.modules if m in ('springcam.pipeline', 'springcam.cli')"
            " or m.startswith(('springcam.cam', 'springcam.export', 'springcam.machine'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _module_imports(path: Path, modules: set[str]) -> set[str]:
    """The springcam modules ``path`` imports, at any depth (``from pkg import mod`` → mod)."""
    out = set()
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in modules else node.module)
    return out & modules


def test_no_two_modules_import_each_other():
    paths = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph = {m: _module_imports(p, set(paths)) - {m} for m, p in paths.items()}
    # a package's __init__ importing its own modules is how packages work, not a cycle
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    cycles = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m, path):
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append(" → ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []
