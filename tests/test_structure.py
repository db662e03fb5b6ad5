"""The package structure: no import circle between modules, and no import against the layering.

Layering (docs/design.md): `recon` imports neither `dreamgrasp_env` nor `agents`; `dreamgrasp_env` imports
neither `agents` nor `recon`. Every import counts, module-level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dreamgrasp_env", "agents", "recon")
FORBIDDEN = {"recon": {"dreamgrasp_env", "agents"}, "dreamgrasp_env": {"agents", "recon"}}


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for p in (root / pkg).rglob("*.py"):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = p
    return mods


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (a name resolves to its longest module prefix)."""

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rsplit(".", 1)[0] if "." in name else ""
        return name or None

    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, path in mods.items():
        package = m if path.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for n in names:
                target = resolve(n)
                # A module importing its own package's __init__ (or itself) is not an edge.
                if target and target != m and not m.startswith(target + "."):
                    edges[m].add(target)
    return edges


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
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

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def layering_breaks(edges: dict[str, set[str]]) -> list[str]:
    return [
        f"{m} -> {d}"
        for m, deps in edges.items()
        for d in sorted(deps)
        if d.split(".")[0] in FORBIDDEN.get(m.split(".")[0], set())
    ]


def test_no_import_circles() -> None:
    found = circles(import_graph(project_modules()))
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


def test_no_import_against_the_layering() -> None:
    assert not layering_breaks(import_graph(project_modules()))


def test_the_checks_can_fail(tmp_path) -> None:
    """A hand-made tree with a circle and a layering break is caught by both checks."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "agents" / "a.py").write_text("from agents import b\n")
    (tmp_path / "agents" / "b.py").write_text("def f():\n    import agents.a\n")
    (tmp_path / "recon" / "c.py").write_text("from dreamgrasp_env.sim import x\n")
    edges = import_graph(project_modules(tmp_path))
    assert circles(edges) == [["agents.a", "agents.b"]]
    assert layering_breaks(edges) == ["recon.c -> dreamgrasp_env"]


MAX_FUNCTION_LINES = 80  # a function longer than a screen does several jobs: split it along its seams


def long_functions(root: Path = ROOT, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """`path:line name (N lines)` of every function (methods and nested ones too) over `limit` lines in the
    packages and the tests; benchmarks/ (scripts) are left out."""
    out = []
    for top in (*PACKAGES, "tests"):
        for p in sorted((root / top).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = node.end_lineno - node.lineno + 1
                    if n > limit:
                        out.append(f"{p.relative_to(root)}:{node.lineno} {node.name} ({n} lines)")
    return out


def test_no_function_over_a_screen() -> None:
    found = long_functions()
    assert not found, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(found)


def test_the_length_check_can_fail(tmp_path) -> None:
    for pkg in (*PACKAGES, "tests"):
        (tmp_path / pkg).mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "agents" / "long.py").write_text(f"def short():\n    pass\n\n\ndef long():\n{body}\n")
    assert long_functions(tmp_path) == [f"agents/long.py:5 long ({MAX_FUNCTION_LINES + 1} lines)"]
