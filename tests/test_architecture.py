"""The import directions of docs/architecture.md: nothing low imports something high.

Every ``import clapmpc.X`` (at module level, inside functions, under TYPE_CHECKING) and every
registry target string (``"clapmpc.X.module:Attr"``) counts.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).parents[1] / "clapmpc"

# lowest first: a package may import its own layer and the layers below it, never one above
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "specfile", "registry", "schema"),
    ("geometry",),
    ("robot",),
    ("intent", "tokens", "observation"),
    ("fine",),
    ("world",),
    ("data",),
    ("coarse",),
    ("policy",),
    ("sim",),
    ("eval",),
    ("cli",),
)
# pairs the layering alone would allow, but which must never happen
FORBIDDEN = {("coarse", "fine"): "coarse and fine meet only in intent"}
_TARGET = re.compile(r"^clapmpc\.([a-z_]+)[a-z_.]*:[A-Za-z_]+$")


def _rank() -> dict[str, int]:
    return {name: k for k, layer in enumerate(LAYERS) for name in layer}


def imported(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, first name after clapmpc.)`` of every project import and registry target in ``tree``."""
    out = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] if node.module != "clapmpc" else [f"clapmpc.{a.name}" for a in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _TARGET.match(node.value):
            names = [node.value.split(":")[0]]
        for name in names:
            parts = name.split(".")
            if parts[0] == "clapmpc" and len(parts) > 1:
                out.append((node.lineno, parts[1]))
    return out


def violations(package: Path) -> list[str]:
    """Every import in ``package`` (a folder laid out as ``clapmpc/``) against :data:`LAYERS` and :data:`FORBIDDEN`."""
    rank = _rank()
    found = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package)
        if rel.parts == ("__init__.py",):
            continue  # the package's own face: re-exports the error base class
        src = rel.parts[0].removesuffix(".py")
        if src not in rank:
            found.append(f"{rel}: package {src!r} has no layer in LAYERS")
            continue
        for line, dst in imported(ast.parse(path.read_text(), str(path))):
            if dst not in rank:
                found.append(f"{rel}:{line}: imports clapmpc.{dst}, which has no layer")
            elif rank[dst] > rank[src]:
                found.append(f"{rel}:{line}: {src} (layer {rank[src]}) imports {dst} (layer {rank[dst]})")
            elif (src, dst) in FORBIDDEN:
                found.append(f"{rel}:{line}: {src} imports {dst}: {FORBIDDEN[(src, dst)]}")
    return found


def test_no_low_package_imports_a_higher_one() -> None:
    assert violations(PACKAGE) == []


def test_every_package_has_a_layer() -> None:
    modules = [p for p in PACKAGE.iterdir() if p.suffix == ".py" or (p / "__init__.py").is_file()]
    assert {p.name.removesuffix(".py") for p in modules} - {"__init__"} == {n for layer in LAYERS for n in layer}


def test_a_planted_violation_is_caught(tmp_path: Path) -> None:
    for name in ("fine", "coarse", "sim"):
        (tmp_path / name).mkdir()
    (tmp_path / "fine" / "stage.py").write_text("def f():\n    from clapmpc.sim.env import TaskEnv\n")
    (tmp_path / "coarse" / "x.py").write_text("import clapmpc.fine.stage\n")
    (tmp_path / "sim" / "ok.py").write_text("from clapmpc.fine import stage\nT = 'clapmpc.eval.episode:run'\n")
    found = violations(tmp_path)
    assert any("fine/stage.py:2: fine (layer 4) imports sim" in f for f in found)
    assert any("coarse/x.py:1: coarse imports fine" in f for f in found)
    assert any("sim/ok.py:2: sim (layer 9) imports eval" in f for f in found)
    assert len(found) == 3


def test_learned_inference_loads_no_simulator_or_training_code() -> None:
    import subprocess
    import sys

    code = (
        "import sys, clapmpc.policy.learned, clapmpc.policy.runtime, clapmpc.world.perceived; "
        "print(sorted(m for m in sys.modules if m.startswith(('clapmpc.sim', 'clapmpc.eval'))"
        " or m in ('clapmpc.coarse.train', 'clapmpc.coarse.dataset')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def test_modules_and_functions_stay_small() -> None:
    """Modules of one idea each: none over 400 lines, no function over 80."""
    big = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            big.append(f"{path.relative_to(PACKAGE)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    big.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}: {length} lines")
    assert big == []
