"""The docs name only what exists: every ``pacgen.x.y`` and ``pacgen/x/y.py`` in docs/*.md, the
README, the docstrings and comments of the package and its C templates resolves to a module, an
attribute or a file."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOTTED = re.compile(r"(?<![\w/.-])pacgen(?:\.[A-Za-z_]\w*)+")
PATH = re.compile(r"(?<![\w./-])pacgen/[\w/.-]*\w")


def texts() -> list:
    """The files whose prose names pacgen's modules: docs, README, Python sources, C runtime and templates."""
    pkg = ROOT / "pacgen"
    return (sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"] + sorted(pkg.rglob("*.py"))
            + sorted((pkg / "backends" / "c_runtime").glob("*.h"))
            + sorted(p for p in (pkg / "backends" / "templates").iterdir() if p.is_file() and p.suffix != ".pyc"))


def resolves(dotted: str) -> bool:
    """``pacgen.a.b.c``: the longest importable prefix, then attributes for the rest."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        name = ".".join(parts[:i])
        if not (ROOT / Path(*parts[:i])).with_suffix(".py").is_file() and not (ROOT / Path(*parts[:i])).is_dir():
            continue
        obj = importlib.import_module(name)
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def dead_references(text: str) -> list:
    refs = [m.group(0) for m in DOTTED.finditer(text) if not resolves(m.group(0))]
    return refs + [m.group(0) for m in PATH.finditer(text) if not (ROOT / m.group(0)).exists()]


def test_the_check_finds_dead_references():
    assert dead_references("see pacgen.status.DETAILS and `pacgen/fallback.py`.") == \
        ["pacgen.status.DETAILS", "pacgen/fallback.py"]
    assert dead_references("pacgen.controllers.status.DETAILS, pacgen/controllers/fallback.py, "
                           "pacgen.build, pacgen.backends.rti.DEFAULTS.") == []
    assert dead_references("pacgen.backends.rti.NO_SUCH_NAME") == ["pacgen.backends.rti.NO_SUCH_NAME"]


def test_every_named_module_and_file_exists():
    dead = {str(f.relative_to(ROOT)): refs for f in texts() if (refs := dead_references(f.read_text()))}
    assert dead == {}


def test_license_citation_and_readme_agree():
    """One license everywhere (LICENSE, pyproject, CITATION.cff), the citation file names this
    version, and the README stays short."""
    import tomllib

    from pacgen.version import __version__

    license_text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in license_text and "Version 2.0, January 2004" in license_text
    assert "TERMS AND CONDITIONS FOR USE, REPRODUCTION, AND DISTRIBUTION" in license_text
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0" and project["version"] == __version__
    cff = (ROOT / "CITATION.cff").read_text().splitlines()
    for line in ("cff-version: 1.2.0", f"version: {__version__}", "license: Apache-2.0"):
        assert line in cff, line
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "[LICENSE](LICENSE)" in readme and "[CITATION.cff](CITATION.cff)" in readme


def schema_keys() -> set:
    """Every key the spec parser accepts: the top-level ones and ``table.key`` of each table."""
    from pacgen.problem.spec import SCHEMA

    return {f"{table}.{key}" if table else key for table, keys in SCHEMA.items() for key in keys}


def test_docs_spec_lists_exactly_the_keys_the_parser_accepts():
    text = (ROOT / "docs" / "spec.md").read_text()
    section = text.split("## Every key", 1)[1].split("\n## ", 1)[0]
    documented = re.findall(r"^\| `([\w.]+)` \|", section, re.M)
    assert len(documented) == len(set(documented)), "a key is listed twice"
    assert set(documented) == schema_keys(), (set(documented) ^ schema_keys())


BENCH_ROW = re.compile(r"^\| `([^`]+)` \| ([^|]+) \| (docs/[\w]+\.md) \| `[^`]+", re.M)


def test_every_benchmark_script_is_in_the_toolbox_index_and_on_its_page():
    """benchmarks/README.md has one row per script (what it measures, the page of its figures, the
    command), and the page it names for a script names that script: no orphan study, no stale row."""
    bench = ROOT / "benchmarks"
    rows = {name: page for name, _, page in BENCH_ROW.findall((bench / "README.md").read_text())}
    scripts = {p.name for p in bench.iterdir() if p.is_file() and p.suffix in (".py", ".sh")}
    assert scripts and set(rows) == scripts
    for name, page in rows.items():
        assert f"benchmarks/{name}" in (ROOT / page).read_text(), (name, page)


def test_the_readme_test_command_is_what_ci_runs_and_the_subset_is_a_marker():
    """The README's second command is the last line of .ci/run, and the development subset it names
    excludes a registered marker that some tests carry (pytest runs with --strict-markers)."""
    import tomllib

    readme = (ROOT / "README.md").read_text()
    commands = re.search(r"```sh\n(.+?)\n(.+?)\n```", readme).groups()
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line.strip()]
    assert ci[-1] == commands[1]
    subset = re.search(r'pytest -q -n auto -m "not (\w+)"', readme).group(1)
    pytest_options = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "--strict-markers" in pytest_options["addopts"]
    assert any(m.startswith(f"{subset}:") for m in pytest_options["markers"])
    marked = [p.name for p in (ROOT / "tests").glob("test_*.py") if f"mark.{subset}" in p.read_text()]
    assert len(marked) >= 3, marked


def guide_blocks(path: Path) -> list:
    """The ```python blocks of a guide, in order."""
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def test_the_python_guide_runs_as_written(tmp_path, monkeypatch):
    """docs/python.md: from_dict -> certify -> build -> load -> closed loop -> validate -> montecarlo ->
    plot, every block in order in one namespace (its files go to a fresh folder)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    blocks = guide_blocks(ROOT / "docs" / "python.md")
    assert len(blocks) >= 8
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/python.md block {i + 1}", "exec"), namespace)
    assert (tmp_path / "robot.png").stat().st_size > 0
    assert namespace["summary"].runs == 100 and namespace["cert"].passed
