"""The package layout: one folder per stage, no import cycle, one backend registry, a complete wheel."""

from __future__ import annotations

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from pacgen import backends, cli

PACKAGE = Path(__file__).resolve().parent.parent / "pacgen"
STAGES = ("problem", "design", "controllers", "backends", "family", "analysis", "cli")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def import_graph() -> dict:
    """Edges module -> pacgen modules it imports anywhere in its body (function-level imports too).

    ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``; importing
    ``a.b.c`` from outside ``a.b`` also runs ``a.b/__init__``, so that is an edge too.
    """
    mods = _modules()
    graph = {m: set() for m in mods}
    for m, path in mods.items():
        pkg = m if path.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                if t not in mods or t == m:
                    continue
                graph[m].add(t)
                parent = t.rsplit(".", 1)[0]
                if parent in mods and parent != "pacgen" and not m.startswith(parent + ".") and m != parent:
                    graph[m].add(parent)
    return graph


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    """The facade ``pacgen/__init__`` imports every stage lazily; no stage may import it back."""
    graph = import_graph()
    assert _cycles(graph) == []
    assert [m for m, ts in graph.items() if "pacgen" in ts and m != "pacgen.__main__"] == []


def test_the_cycle_check_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_each_stage_is_a_folder():
    top = sorted(p.name for p in PACKAGE.iterdir() if p.suffix == ".py")
    assert top == ["__init__.py", "__main__.py", "api.py", "errors.py", "model.py", "ocp.py", "stages.py", "version.py"], top
    for stage in STAGES:
        assert (PACKAGE / stage / "__init__.py").is_file(), stage


def test_lower_stages_do_not_import_higher_ones():
    """spec -> model -> design -> ocp / stages -> controllers / backends -> family -> analysis -> cli.

    The random family draws with the model's predictor and keeps a draw by the design and the
    reference controller; the analysis runs campaigns over it."""
    order = ["pacgen.problem", "pacgen.model", "pacgen.design", "pacgen.ocp", "pacgen.stages", "pacgen.controllers",
             "pacgen.backends", "pacgen.family", "pacgen.analysis", "pacgen.cli"]
    controllers, backends_ = order.index("pacgen.controllers"), order.index("pacgen.backends")

    def rank(m):
        for i, prefix in enumerate(order):
            if m == prefix or m.startswith(prefix + "."):
                return i
        return -1   # pacgen, pacgen.errors: shared

    bad = [(m, t) for m, ts in import_graph().items() for t in ts
           if rank(m) >= 0 and rank(t) > rank(m) and not (rank(m) == controllers and rank(t) == backends_)]
    # the backends use the controllers' status table and fallback; nothing may import analysis or cli
    # from below, except that backends may import the cffi loader to measure the workspace
    assert bad == [], bad


def test_cli_backend_choices_come_from_the_registry():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices
    for command, with_reference in (("build", False), ("validate", False), ("bench", True), ("montecarlo", True)):
        action = next(a for a in sub[command]._actions if a.dest == "backend")
        expected = list(backends.CONTROLLERS if with_reference else backends.NAMES) + ["all"]
        assert list(action.choices) == expected, command


def test_unknown_backend_is_a_spec_error():
    from pacgen.errors import SpecError

    with pytest.raises(SpecError, match="--backend.*unknown backend 'qp'"):
        backends.get("qp")


def test_wheel_holds_the_c_runtime_and_templates(tmp_path):
    """The installed package must carry everything `pacgen build` copies or renders."""
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path),
                           str(PACKAGE.parent)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("pacgen-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    needed = {"pacgen/backends/c_runtime/pacgen_rt.h", "pacgen/backends/c_runtime/pacgen_qp.h",
              "pacgen/problem/examples/paper_input.toml"}
    needed |= {f"pacgen/backends/templates/{p.name}" for p in (PACKAGE / "backends" / "templates").iterdir()
               if p.name != "__pycache__"}
    assert needed <= names, sorted(needed - names)


def backend_name_branches(source: str) -> list:
    """Lines of ``source`` that branch on, or look up by, a literal backend name: a comparison with
    one (``backend == "rti"``, ``in ("nlp", ...)``), a subscript or ``.get`` / ``.pop`` with one."""
    names = set(backends.NAMES)

    def literal(node):
        return isinstance(node, ast.Constant) and node.value in names

    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            elts = [e for o in operands if isinstance(o, (ast.Tuple, ast.List, ast.Set)) for e in o.elts]
            found = any(literal(o) for o in operands + elts)
        elif isinstance(node, ast.Subscript):
            found = literal(node.slice)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("get", "pop"):
            found = bool(node.args) and literal(node.args[0])
        else:
            found = False
        if found:
            hits.append(node.lineno)
    return hits


def test_the_backend_branch_check_finds_branches():
    assert backend_name_branches('if backend == "rti":\n    pass\n') == [1]
    assert backend_name_branches('x = b in ("nlp", "reference")\ny = meta["rti"]\nz = d.get("nlp", 0)\n') == [1, 2, 3]
    assert backend_name_branches('add_backend(p, "rti")\nif b == "reference":\n    pass\n') == []


def test_cli_and_analysis_read_backend_specifics_from_the_registry():
    """What differs between backends (options, validation rule, defaults) lives in the registry:
    no module of the CLI or the analysis stage branches on a backend's name."""
    bad = {str(path.relative_to(PACKAGE)): lines for stage in ("cli", "analysis")
           for path in sorted((PACKAGE / stage).rglob("*.py")) if (lines := backend_name_branches(path.read_text()))}
    assert bad == {}


def test_the_two_stacks_stand_apart():
    """backends/structured (the default stack) and backends/whole (sqpmethod, OSQP) import neither each
    other nor the backend modules that pick between them (nlp.py, rti.py pass them what they need)."""
    graph = import_graph()
    fronts = {f"pacgen.backends.{b}" for b in backends.NAMES}
    stacks = {"structured": "pacgen.backends.structured", "whole": "pacgen.backends.whole"}
    for name, pkg in stacks.items():
        other = next(p for n, p in stacks.items() if n != name)
        mods = [m for m in graph if m == pkg or m.startswith(pkg + ".")]
        assert mods, f"{pkg} is missing"
        bad = {m: sorted(t for t in graph[m] if t in fronts or t == other or t.startswith(other + "."))
               for m in mods}
        assert {m: t for m, t in bad.items() if t} == {}
    for b in backends.REGISTRY.values():   # every variant of a backend is one of the two stacks
        assert len(b.variants()) == 2 and b.variant() == b.variants()[0]
