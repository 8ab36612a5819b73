"""The stages' layering (docs/architecture.md; the contracts in pyproject.toml's [tool.importlinter]).

``lint-imports`` keeps every contract on this tree, and breaks the right one on a copy of the package with
one planted violation of each kind. No module-level import circle exists anywhere: grimp's import graph of
the package (lazy imports inside functions included, and a package's face counted as a module of its own)
has no strongly connected component of more than one module.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = ("import sys; from importlinter.cli import lint_imports; "
        "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True))")


def _lint(cwd: Path) -> tuple[int, str]:
    env = dict(os.environ, COLUMNS="400", PYTHONPATH=str(cwd))
    res = subprocess.run([sys.executable, "-c", LINT], cwd=cwd, env=env, capture_output=True, text=True, check=False,
                         timeout=120)
    return res.returncode, res.stdout + res.stderr


def _broken(output: str) -> list[str]:
    return [line.removesuffix(" BROKEN").strip() for line in output.splitlines() if line.endswith(" BROKEN")]


def _cycles(package: str) -> list[list[str]]:
    """The strongly connected components of more than one module in ``package``'s import graph (Tarjan)."""
    graph = grimp.build_graph(package, cache_dir=None)
    adj = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in sorted(graph.modules)}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in adj[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for m in adj:
        if m not in index:
            visit(m)
    return out


def test_every_contract_is_kept_on_this_tree():
    code, out = _lint(ROOT)
    assert code == 0, out
    assert "12 kept, 0 broken" in out, out


def _cycles_in(cwd: Path) -> list[list[str]]:
    """:func:`_cycles` of the package under ``cwd``, in a process of its own (this one has imported ours)."""
    env = dict(os.environ, PYTHONPATH=str(cwd))
    res = subprocess.run([sys.executable, str(Path(__file__).resolve())], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=120, check=True)
    return json.loads(res.stdout)


def test_no_import_circle_anywhere():
    assert _cycles_in(ROOT) == []


# (file to plant in, the line planted, the contract that must break, the import its report must name)
PLANTS = [
    ("plan/spray.py", "from ..job import plan_job", "Stages: each imports only the stages below it",
     "paintcam.plan.spray -> paintcam.job"),
    ("plan/spray.py", "from .. import cli", "Stages: each imports only the stages below it",
     "paintcam.plan.spray -> paintcam.cli"),
    ("post/program.py", "from ..plan.lsq import solve_lsq", "Faces: plan's modules are imported only inside plan",
     "paintcam.post.program -> paintcam.plan.lsq"),
    ("job/report.py", "from ..motion.cell import load_cell", "Faces: motion's modules are imported only inside motion",
     "paintcam.job.report -> paintcam.motion.cell"),
    ("calibrate/fit.py", "from ..motion import load_cell", "calibrate uses only the plan stage and the ground floor",
     "paintcam.calibrate.fit -> paintcam.motion"),
    ("measure/gun.py", "from ..motion import load_cell", "measure uses only the plan stage and the ground floor",
     "paintcam.measure.gun -> paintcam.motion"),
    ("job/closedloop.py", "from ..measure.gun import fit_gun", "Faces: measure's modules are imported only inside measure",
     "paintcam.job.closedloop -> paintcam.measure.gun"),
    ("plan/canvas.py", "from .planner import Plan", "No import circles between the sibling modules",
     ".canvas -> .planner"),
]


@pytest.fixture(scope="module")
def copy_root(tmp_path_factory) -> Path:
    """A copy of the package and the contracts, to plant violations in."""
    root = tmp_path_factory.mktemp("layers")
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    shutil.copytree(ROOT / "paintcam", root / "paintcam", ignore=shutil.ignore_patterns("__pycache__"))
    return root


@pytest.mark.parametrize(("where", "line", "contract", "named"), PLANTS, ids=[f"{w}: {li}" for w, li, _, _ in PLANTS])
def test_a_planted_violation_breaks_its_contract(copy_root, where, line, contract, named):
    f = copy_root / "paintcam" / where
    original = f.read_text()
    try:
        f.write_text(original + f"\n{line}  # planted by tests/test_layers.py\n")
        code, out = _lint(copy_root)
    finally:
        f.write_text(original)
    assert code != 0, out
    broken = _broken(out)
    assert any(name.startswith(contract) for name in broken), (broken, out)
    assert named in out, out


def test_a_planted_circle_through_a_face_is_found(copy_root):
    """A module that imports its own package's face closes a circle that no sibling contract sees."""
    f = copy_root / "paintcam" / "plan" / "canvas.py"
    original = f.read_text()
    try:
        f.write_text(original + "\nfrom . import Plan  # planted by tests/test_layers.py\n")
        cycles = _cycles_in(copy_root)
        code, out = _lint(copy_root)
    finally:
        f.write_text(original)
    assert any({"paintcam.plan", "paintcam.plan.canvas"} <= set(c) for c in cycles), cycles
    assert code == 0, out   # which is why the test above checks the graph itself


if __name__ == "__main__":
    print(json.dumps(_cycles("paintcam")))
