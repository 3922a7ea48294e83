"""The floors and rooms of docs/architecture.md, enforced.

* ``dbc`` is the ground floor: it imports no other project package;
* ``firmware_py`` and ``plant_sim`` import only ``dbc`` (the firmware never sees the plant's
  truth, the plant never sees the firmware's internals: they meet on the bus);
* ``tools`` is on top and may import all three; nothing imports ``tools``;
* no import cycle between project modules, counting imports inside functions too
  (a lazy import hides a cycle, it does not break it).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dbc", "firmware_py", "plant_sim", "tools")
ALLOWED = {
    "dbc": {"dbc"},
    "firmware_py": {"dbc", "firmware_py"},
    "plant_sim": {"dbc", "plant_sim"},
    "tools": set(PACKAGES),
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _project_imports(path: Path, name: str | None = None) -> set[str]:
    """Project modules imported anywhere in ``path`` (absolute and relative imports)."""
    name = name or _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {_module_name(p): p for p in files}
    graph = {}
    for mod, path in modules.items():
        graph[mod] = {m for m in _project_imports(path) if m in modules and m != mod}
    return graph


GRAPH = _graph()


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_module_imports_only_from_its_floor_or_below(module: str):
    bad = _violations(module, GRAPH[module])
    floor = module.split(".")[0]
    assert not bad, f"{module} (floor {floor!r}) imports {bad}; allowed: {sorted(ALLOWED[floor])}"


def test_no_import_cycles():
    # packages import their own __init__ implicitly; count only module-to-module edges
    graph = {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in GRAPH.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def _violations(module: str, imports: set[str]) -> list[str]:
    return sorted(m for m in imports if m.split(".")[0] not in ALLOWED[module.split(".")[0]])


def test_the_checker_sees_a_violation(tmp_path: Path):
    """The rule can fail: a firmware module importing the plant, lazily and relatively, is flagged."""
    src = tmp_path / "x.py"
    src.write_text("from dbc.codec import Contract\n"
                   "def f():\n    from ..plant_sim import dynamics\n    import tools.cli\n")
    imports = _project_imports(src, "firmware_py.x")
    assert _violations("firmware_py.x", imports) == ["plant_sim", "plant_sim.dynamics", "tools.cli"]


MAX_FUNCTION_LINES = 80


def test_no_function_is_longer_than_a_screen():
    """Functions that fit on a screen: none over 80 lines in the product or the benchmarks."""
    long = []
    for pkg in (*PACKAGES, "benchmarks"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "functions over 80 lines: " + "; ".join(long)
