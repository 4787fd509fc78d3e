"""The build cache (pacgen.backends.cache): a hit gives the same files and controller without
compiling, every ingredient of a build changes the key, the size limit removes the oldest
entries, and the CLI's --cache, --no-cache and ``pacgen cache`` behave as documented."""

from __future__ import annotations

import json
import os
import time

import numpy as np

from pacgen import backends, cli, design
from pacgen.backends import cache, common
from pacgen.controllers.cffi_loader import load_controller


def _no_compiler(*args, **kwargs):
    raise AssertionError("a cache hit must not compile")


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_hit_gives_the_same_files_and_controller_without_compiling(paper_input, tmp_path, monkeypatch):
    first = backends.build(paper_input, "nlp", tmp_path / "a", cache=tmp_path / "cache")
    assert not first.cached and len(cache.entries(tmp_path / "cache")) == 1
    monkeypatch.setattr(common, "compile_dir", _no_compiler)
    second = backends.build(paper_input, "nlp", tmp_path / "b", cache=tmp_path / "cache")
    assert second.cached and second.directory == tmp_path / "b" / first.prefix
    assert _files(second.directory) == _files(first.directory)
    assert (second.files, second.library_bytes, second.workspace_bytes) == \
        (first.files, first.library_bytes, first.workspace_bytes)
    p = paper_input
    u = [load_controller(b.directory).solve(p.x0, p.mu0, p.Sigma0).u for b in (first, second)]
    assert np.array_equal(u[0], u[1])


def test_no_cache_builds_and_changed_sources_miss(paper_input, tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    backends.build(paper_input, "nlp", tmp_path / "a", cache=folder)
    calls = []
    real = common.compile_dir
    monkeypatch.setattr(common, "compile_dir", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert not backends.build(paper_input, "nlp", tmp_path / "b").cached and calls == [1]   # cache=None
    monkeypatch.setattr(cache, "sources_digest", lambda: "another pacgen")
    assert not backends.build(paper_input, "nlp", tmp_path / "c", cache=folder).cached and calls == [1, 1]
    assert len(cache.entries(folder)) == 2


def test_every_ingredient_of_a_build_changes_the_key(paper_input, paper_state, monkeypatch):
    base = dict(problem=paper_input, backend="nlp", prefix="p_nlp", precision="double", options=None,
                target="host", compiler="gcc", terminal=None)
    k0 = cache.key(**base)
    assert cache.key(**base) == k0
    changed = [dict(problem=paper_state), dict(problem=paper_input.replace(S=paper_input.S * 2)),
               dict(backend="rti"), dict(prefix="q_nlp"), dict(precision="float"), dict(options={"budget": 77}),
               dict(target="cortex-m4"), dict(terminal=design.terminal(paper_input))]
    keys = {cache.key(**{**base, **c}) for c in changed}
    assert len(keys) == len(changed) and k0 not in keys
    monkeypatch.setattr(cache, "compiler_version", lambda cc: "gcc 99")
    assert cache.key(**base) != k0
    monkeypatch.undo()
    monkeypatch.setattr(cache, "_version", lambda dist: "0.0" if dist == "casadi" else cache.metadata.version(dist))
    assert cache.key(**base) != k0


def test_the_sources_digest_covers_templates_and_the_c_runtime(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    (pkg / "backends" / "templates").mkdir(parents=True)
    (pkg / "backends" / "templates" / "glue.c").write_text("int x;\n")
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "m.pyc").write_bytes(b"\0")
    monkeypatch.setattr(cache, "PACKAGE", pkg)
    cache.sources_digest.cache_clear()
    try:
        d0 = cache.sources_digest()
        cache.sources_digest.cache_clear()
        (pkg / "__pycache__" / "m.pyc").write_bytes(b"\1")        # byte code does not count
        assert cache.sources_digest() == d0
        cache.sources_digest.cache_clear()
        (pkg / "backends" / "templates" / "glue.c").write_text("int y;\n")
        assert cache.sources_digest() != d0
    finally:
        cache.sources_digest.cache_clear()


def _entry(folder, name, size, age):
    e = folder / name
    (e / "build").mkdir(parents=True)
    (e / "build" / "lib.a").write_bytes(b"x" * size)
    (e / cache.RESULT).write_text("{}")
    t = time.time() - age
    os.utime(e, (t, t))


def test_the_size_limit_removes_the_entries_used_longest_ago(tmp_path):
    for name, age in (("old", 300), ("mid", 200), ("new", 100)):
        _entry(tmp_path, name, 1000, age)
    assert cache.trim(tmp_path, 3000 + 100) == 0
    assert cache.trim(tmp_path, 2100) == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["mid", "new"]
    assert cache.trim(tmp_path, 0) == 2 and list(tmp_path.iterdir()) == []


def test_a_second_store_of_one_key_keeps_one_entry(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "f.c").write_text("int a;\n")
    for _ in range(2):
        cache.store(tmp_path / "c", "k" * 64, src, {"files": ["f.c"]})
    assert [p.name for p in (tmp_path / "c").iterdir()] == ["k" * 64]
    out = tmp_path / "out"
    assert cache.fetch(tmp_path / "c", "k" * 64, out) == {"files": ["f.c"]} and (out / "f.c").exists()
    assert cache.fetch(tmp_path / "c", "0" * 64, tmp_path / "none") is None


def test_cli_second_build_is_a_hit_and_a_changed_option_misses(tmp_path, capsys):
    args = ["build", "paper_input", "--no-validate", "--cache", str(tmp_path / "c")]
    assert cli.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert "compiled in" in capsys.readouterr().out
    assert cli.main(args + ["--out", str(tmp_path / "b")]) == 0
    assert "from the build cache" in capsys.readouterr().out
    assert cli.main(args + ["--out", str(tmp_path / "c2"), "--budget", "77"]) == 0
    assert "compiled in" in capsys.readouterr().out
    assert cli.main(args + ["--out", str(tmp_path / "d"), "--no-cache"]) == 0
    assert "compiled in" in capsys.readouterr().out
    assert cli.main(["cache", "info", "--cache", str(tmp_path / "c")]) == 0
    assert ": 2 build(s)" in capsys.readouterr().out
    assert cli.main(["cache", "clear", "--cache", str(tmp_path / "c")]) == 0
    assert capsys.readouterr().out.startswith("removed 2 build(s)")
    assert cache.entries(tmp_path / "c") == []


def test_cli_cache_that_is_a_file_exits_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    for argv in (["build", "paper_input", "--cache", str(f), "--out", str(tmp_path / "o")],
                 ["cache", "info", "--cache", str(f)]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "--cache" in err and "not a folder" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_default_folder_from_the_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(cache.ENV, "off")
    assert cache.default_dir() is None
    assert cli.main(["cache", "info"]) == 0 and "no build cache" in capsys.readouterr().out
    monkeypatch.setenv(cache.ENV, str(tmp_path / "env"))
    assert cache.default_dir() == tmp_path / "env"
    monkeypatch.delenv(cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.default_dir() == tmp_path / "xdg" / "pacgen" / "builds"


def test_conformance_with_the_cache_gives_the_same_results(tmp_path):
    from pacgen.analysis import conformance

    def outcome(res):
        return [{k: v for k, v in b.items() if k not in ("wall_s",)} for b in res["backends"]]

    runs = [conformance.run(1, seed=3, steps=3, names=("nlp",), scale="small", cache=tmp_path / "c")
            for _ in range(2)]
    plain = conformance.run(1, seed=3, steps=3, names=("nlp",), scale="small")
    assert outcome(runs[0]) == outcome(runs[1]) == outcome(plain)
    names = sorted(path.name for _, _, path in cache.entries(tmp_path / "c"))
    assert len(names) == 2 and names[1].startswith("reference-"), names   # one build, one IPOPT closed loop
    assert json.dumps(outcome(plain))   # plain data


def test_a_cached_build_prints_the_certificate_the_build_recorded(tmp_path, monkeypatch, capsys):
    """The design's certificate is kept with the build in the cache (``cache.annotate``): ``pacgen
    build`` from the cache prints it without designing again."""
    import importlib

    certificate = importlib.import_module("pacgen.design.certificate")   # the module, not the function

    args = ["build", "paper_input", "--no-validate", "--cache", str(tmp_path / "cache"), "--out"]
    assert cli.main(args + [str(tmp_path / "a")]) == 0
    first = capsys.readouterr().out
    (entry,) = [path for _, _, path in cache.entries(tmp_path / "cache")]
    recorded = json.loads((entry / cache.RESULT).read_text())["certificate"]
    assert "certificate" not in json.loads((tmp_path / "a" / "paper_input_nlp" / "problem.json").read_text())
    assert recorded["conditions"] >= 10 and recorded["failing"] == []

    def no_design(problem):
        raise AssertionError("a build from the cache must not design again")

    monkeypatch.setattr(certificate, "summary", no_design)
    monkeypatch.setattr(certificate, "certificate", no_design)
    assert cli.main(args + [str(tmp_path / "b")]) == 0
    second = capsys.readouterr().out
    assert "from the build cache" in second
    line = [s for s in first.splitlines() if s.startswith("design certificate:")]
    assert line and line == [s for s in second.splitlines() if s.startswith("design certificate:")]
    assert f"{recorded['conditions']}/{recorded['conditions']} conditions pass" in line[0]
