"""The package's import graph: no circles, the sub-commands are leaves, and only tests import ``tests``.

Every import statement of every module of ``edge``, ``peers``, ``sim_sources`` and ``benchmarks`` counts,
imports inside functions included (they hide a circle from Python, not from a reader). Built from the source
with :mod:`ast`: nothing is imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("edge", "peers", "sim_sources", "benchmarks")
COMMANDS = "peers.commands"
CLI = "peers.cli"


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The module of ours that ``name`` (a module or a name in one) refers to, else None."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """module -> {imported module of ours: line of the first such import}."""
    modules = _modules(root)
    graph: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                names = [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            for imported in names:
                target = _resolve(imported, modules)
                if target is not None and target != name:
                    targets.setdefault(target, node.lineno)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.append(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        out.append(sorted(component))
    return out


def command_imports(graph: dict[str, dict[str, int]]) -> list[str]:
    """Imports of a ``peers.commands`` module by anything but the console script."""
    return [f"{source}:{line} imports {target}" for source, targets in graph.items() if source != CLI
            for target, line in targets.items() if target.startswith(COMMANDS + ".")]


def imports_of_tests(root: Path = ROOT) -> list[str]:
    """Imports of the ``tests`` package by the package or the benchmarks (tests keep only tests)."""
    out = []
    for name, path in _modules(root).items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            out += [f"{name}:{node.lineno} imports {n}" for n in names if n == "tests" or n.startswith("tests.")]
    return out


def test_no_import_cycles():
    assert cycles(import_graph()) == []


def test_commands_are_leaves():
    assert command_imports(import_graph()) == []


def test_nothing_but_tests_imports_tests():
    assert imports_of_tests() == []


def test_the_checks_see_what_they_look_for(tmp_path):
    """A circle through an import inside a function, a relative import, and a command imported by a peer."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "edge" / "a.py").write_text("from edge.b import f\n")
    (tmp_path / "edge" / "b.py").write_text("def f():\n    from . import a\n    return a\n")
    (tmp_path / "peers" / "commands").mkdir()
    (tmp_path / "peers" / "commands" / "__init__.py").write_text("")
    (tmp_path / "peers" / "commands" / "demo.py").write_text("import edge.a\n")
    (tmp_path / "peers" / "cli.py").write_text("import peers.commands.demo\n")
    (tmp_path / "peers" / "fusion.py").write_text("def main():\n    from peers.commands.demo import x\n")
    (tmp_path / "benchmarks" / "bench_x.py").write_text("def main():\n    from tests.zenoh_util import Router\n")
    graph = import_graph(tmp_path)
    assert cycles(graph) == [["edge.a", "edge.b"]]
    assert command_imports(graph) == ["peers.fusion:2 imports peers.commands.demo"]
    assert imports_of_tests(tmp_path) == ["benchmarks.bench_x:2 imports tests.zenoh_util"]


#: An import inside a function says why it is not at the top: a comment with one of these words on its line or
#: on the line(s) just above its block of imports (or above the ``try:``/``if`` that the block opens).
REASONS = ("start-up", "optional", "circle")


def _explained(lines: list[str], first: int, last: int, header: int | None) -> bool:
    """Whether a reason is on the block's lines (``first``..``last``), the comment lines just above it, or the
    header line of the suite it opens (and the comments above that)."""
    texts = lines[first - 1:last] + ([lines[header - 1]] if header else [])
    for start in (first, header):
        k = (start or 0) - 1
        while k >= 1 and lines[k - 1].strip().startswith("#"):
            texts.append(lines[k - 1])
            k -= 1
    return any(reason in text for text in texts for reason in REASONS)


def _suites(node: ast.AST):
    for field in ("body", "orelse", "finalbody"):
        value = getattr(node, field, None)
        if isinstance(value, list) and value and isinstance(value[0], ast.stmt):
            yield value
    for handler in getattr(node, "handlers", None) or []:
        yield handler.body


def unexplained_local_imports(root: Path = ROOT) -> list[str]:
    """Blocks of imports inside functions whose comment gives no reason (:data:`REASONS`).

    A block is a run of consecutive import statements of one suite. The reasons: ``keeps start-up fast`` (a
    heavy module: torch, OpenCV, SciPy, Zenoh, matplotlib, tqdm, or a module a command's start-up does not
    load), ``optional`` (an optional extra or a platform module), ``circle`` (the top would make an import
    circle). Anything else belongs at the top of the module.
    """
    out = []
    for name, path in _modules(root).items():
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines), str(path))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            todo = [fn]
            while todo:
                node = todo.pop()
                for suite in _suites(node):
                    i = 0
                    while i < len(suite):
                        if not isinstance(suite[i], (ast.Import, ast.ImportFrom)):
                            if not isinstance(suite[i], (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                                todo.append(suite[i])  # nested functions are walked on their own
                            i += 1
                            continue
                        j = i
                        while j < len(suite) and isinstance(suite[j], (ast.Import, ast.ImportFrom)):
                            j += 1
                        header = node.lineno if i == 0 and node is not fn and hasattr(node, "lineno") else None
                        if not _explained(lines, suite[i].lineno, suite[j - 1].end_lineno, header):
                            out.append(f"{name}:{suite[i].lineno} ({fn.name})")
                        i = j
    return out


def test_local_imports_say_why():
    assert unexplained_local_imports() == []


def test_the_local_import_check_sees_a_bare_one(tmp_path):
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "edge" / "a.py").write_text(
        "def f():\n    import json\n    return json\n\n\n"
        "def g():\n    # imported here, not at the top: keeps start-up fast\n    import torch\n    import cv2\n"
        "    return torch, cv2\n\n\n"
        "def h():\n    try:  # optional extra\n        import serial\n    except ImportError:\n        serial = None\n"
        "    x = 1\n    import os\n    return serial, os, x\n")
    assert unexplained_local_imports(tmp_path) == ["edge.a:2 (f)", "edge.a:19 (h)"]
