"""`pacgen build` / `pacgen validate` and the generated files.

Determinism (a second build is byte-identical, and reproduces the committed generated/), the
CLI summary and error paths, the public header (documented, self-contained, C and C++), the
exported symbols (all prefixed), pacgen's own C under -Wall -Wextra -Werror (Makefile and
`make main`), the CMake build, and the `pacgen validate --json` schema. Every build goes to
pytest's tmp_path; nothing is written into the repository.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pgbuild
import pytest

from pacgen import backends, cli
from pacgen.backends import common as codegen
from pacgen.backends import nlp
from pacgen.design import terminal as design_terminal
from pacgen.ocp import OCP
from pacgen.problem import spec
from pacgen.stages import Stages

GENERATED = pgbuild.REPO / "generated" / "paper_input_nlp"
API = ("workspace_size", "init", "set_reference", "set_budget", "solve", "estimate", "sensing", "get_info",
       "get_plan", "status_message", "detail_message", "problem_digest", "variant", "simulate")
STALE_HINT = ("if only generated/ is stale (pacgen/design.py or a template changed), regenerate it with "
              "`pacgen build --out generated --no-validate` and commit the sources")


source_files = pgbuild.source_files


def copy_sources(built, dest: Path) -> Path:
    dest.mkdir(parents=True)
    for name in built.files:
        shutil.copy2(built.directory / name, dest / name)
    return dest


# ----------------------------------------------------------------------------- build CLI

def test_build_cli_summary_deterministic_and_matches_generated(built_input, tmp_path, capsys, monkeypatch):
    """`pacgen build paper_input` (no --out: into ./build/, never the tracked generated/) prints a
    summary (sizes, the exact workspace size, compile time, certificate, quick validation) and
    exits 0; its files equal a second build's byte for byte, and the committed
    generated/paper_input_nlp/ (every non-binary file, no file missing or extra) up to the
    rounding of numbers that pgbuild.text_differences allows."""
    from pacgen.controllers.cffi_loader import CController

    monkeypatch.chdir(tmp_path)
    rc = cli.main(["build", "paper_input"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["build"]
    d = tmp_path / "build" / "paper_input_nlp"
    m = re.search(r"paper_input_nlp: .*\d+ source files, libpaper_input_nlp\.a \d+ KiB, workspace (\d+) B, "
                  r"compiled in \d+\.\d s", out)
    assert m, out
    assert int(m.group(1)) == CController(d).workspace_size
    # the header cannot know sizeof (the compiler and target decide it): it names it, states no number
    header = (d / "paper_input_nlp.h").read_text()
    assert "sizeof(paper_input_nlp_workspace)" in header and "paper_input_nlp_workspace_size()" in header
    assert not re.search(r"\d\s*(KiB|kB|bytes|B\b)", header.split("#ifndef")[0]), "no size figure in the header"
    assert re.search(r"quick validation of paper_input_nlp.*max \|du\| = \S+.*PASS", out), out
    try:
        from pacgen.design import certificate  # noqa: F401
    except ImportError:
        pass
    else:
        assert re.search(r"design certificate: \d+/\d+ conditions pass", out), out
    for name in ("paper_input_nlp.h", "paper_input_nlp.c", "paper_input_nlp_casadi.c", "pacgen_rt.h",
                 "Makefile", "CMakeLists.txt", "main.c", "problem.json", "libpaper_input_nlp.so",
                 "libpaper_input_nlp.a"):
        assert (d / name).is_file(), name

    first, second = source_files(built_input.directory), source_files(d)
    # `pacgen build` adds what the certificate says to problem.json; backends.build does not check it
    meta = json.loads(second["problem.json"])
    assert meta.pop("certified") is True
    first_meta = json.loads(first["problem.json"])
    assert "certified" not in first_meta and meta == first_meta
    second_cli, second = second, {**second, "problem.json": first["problem.json"]}
    assert sorted(first) == sorted(built_input.files)
    assert first.keys() == second.keys()
    differ = [n for n in first if first[n] != second[n]]
    assert not differ, f"two builds of the same spec differ in {differ}"
    assert (d / "pacgen_rt.h").read_bytes() == (pgbuild.RUNTIME / "pacgen_rt.h").read_bytes()

    # generated/ was built on another machine: its text must be the same and its numbers agree
    # within pgbuild.NUMBER_RTOL (a CPU's kernels round the design's last digits their own way)
    committed = source_files(GENERATED)
    assert committed.keys() == second.keys(), f"generated/ has {sorted(committed)}, a build {sorted(second)}"
    stale = pgbuild.source_differences(committed, second_cli)
    assert not stale, f"generated/paper_input_nlp/ differs from `pacgen build`: {stale}: {STALE_HINT}"


TEMPLATES = Path(codegen.__file__).resolve().parent / "templates"
_C_SIGNATURE = re.compile(r"^(?:static|API)\b[^=(]*?(\w+)\(")


def c_functions(text: str) -> set:
    """The names of the functions a C template defines (a declaration, `...);`, is not counted)."""
    return {m.group(1) for line in text.splitlines()
            if (m := _C_SIGNATURE.match(line)) and not line.rstrip().endswith(");")}


def test_backend_glues_share_one_core():
    """glue_core.c holds what every backend's glue shares (call, init, set_reference, the fallback's
    callers, the solve prologue): no backend's templates (its part of the glue, as
    common.glue_source renders them) define one of its functions again, they define every hook it
    declares and none twice, and fallback.c gets no C text from Python."""
    core = (TEMPLATES / "glue_core.c").read_text()
    shared = c_functions(core) | c_functions((TEMPLATES / "fallback.c").read_text())
    hooks = re.findall(r"^static (?:void|int) (backend_\w+)\([^)]*\);", core, re.M)
    assert {"call", "compute_sigma_ref", "_workspace_size", "_init", "_set_reference", "finish", "solve_begin",
            "fallback"} <= shared
    assert hooks, "glue_core.c declares no backend hook"
    from pacgen.backends.structured import riccati_rti, stage_sqp
    from pacgen.backends.whole import osqp_rti, sqpmethod

    for names in (sqpmethod.GLUE_TEMPLATES, stage_sqp.GLUE_TEMPLATES, osqp_rti.GLUE_TEMPLATES,
                  riccati_rti.GLUE_TEMPLATES):
        parts = [c_functions((TEMPLATES / name).read_text()) for name in names]
        defined = set().union(*parts)
        assert sum(map(len, parts)) == len(defined), f"{names} define a function twice"
        assert not shared & defined, f"{names} define again what glue_core.c holds: {sorted(shared & defined)}"
        assert set(hooks) <= defined, f"{names} do not define the hooks {sorted(set(hooks) - defined)}"
    fields = {m.group(1) for m in re.finditer(r"\$\{(\w+)\}", (TEMPLATES / "fallback.c").read_text())}
    assert fields == {"prefix", "m1", "project_sweeps", "project_step_tol"}, fields


def test_generated_text_has_no_timestamps_and_exact_floats(built_input):
    p = pgbuild.problem("paper_input")
    for name, data in source_files(built_input.directory).items():
        text = data.decode()
        assert not re.search(r"\b20\d\d-\d\d-\d\d\b|\d\d:\d\d:\d\d", text), f"{name} holds a date or time"
        assert str(built_input.directory) not in text and "/tmp" not in text, f"{name} holds a path"
    glue = (built_input.directory / "paper_input_nlp.c").read_text()

    def array(name):
        m = re.search(rf"static const pg_real {name}\[[^\]]*\] = \{{([^}}]*)\}};", glue)
        assert m, name
        return np.array([{"INFINITY": np.inf, "-INFINITY": -np.inf}.get(v.strip(), None) or float(v)
                         if v.strip() not in ("INFINITY", "-INFINITY") else
                         {"INFINITY": np.inf, "-INFINITY": -np.inf}[v.strip()] for v in m.group(1).split(",")])

    term = design_terminal(p)
    st = Stages(p, term)
    # %.17g round-trips: the C data equal the Python values bit for bit (the default build: the stage
    # SQP, whose data are the stage bounds of pacgen.stages)
    assert np.array_equal(array("K_f"), term.K_f.ravel())
    assert np.array_equal(array("F_f"), term.F_f.ravel())
    assert np.array_equal(array("lbs"), st.lbs) and np.array_equal(array("ubs"), st.ubs)
    assert np.array_equal(array("lbu"), st.lbu) and np.array_equal(array("ubu"), st.ubu)
    assert np.array_equal(array("ubc_n"), st.ubc_N)
    assert np.array_equal(array("A_sys"), p.A.ravel()) and np.array_equal(array("u_max"), p.u_max)


def test_sqpmethod_glue_holds_the_whole_nlp_bounds(tmp_path):
    """--solver sqpmethod: the glue holds the whole NLP's bounds (8) bit for bit (%.17g)."""
    p = pgbuild.problem("paper_input")
    built = backends.build(p, "nlp", tmp_path, compile=False, options={"solver": "sqpmethod"})
    glue = (built.directory / "paper_input_nlp.c").read_text()

    def array(name):
        m = re.search(rf"static const pg_real {name}\[[^\]]*\] = \{{([^}}]*)\}};", glue)
        assert m, name
        return np.array([{"INFINITY": np.inf, "-INFINITY": -np.inf}.get(v.strip()) if "INFINITY" in v else float(v)
                         for v in m.group(1).split(",")])

    ocp = OCP(p, design_terminal(p))
    assert np.array_equal(array("lbw"), ocp.lbw) and np.array_equal(array("ubw"), ocp.ubw)
    assert np.array_equal(array("lbg"), ocp.lbg) and np.array_equal(array("ubg"), ocp.ubg)


def test_problem_json(built_input):
    meta = json.loads((built_input.directory / "problem.json").read_text())
    p = pgbuild.problem("paper_input")
    assert meta["prefix"] == "paper_input_nlp" and meta["backend"] == "nlp"
    assert meta["problem"] == json.loads(json.dumps(p.to_dict(), default=float))
    assert {"K_f", "F_f", "P_c", "W_c"} <= set(meta["design"])
    np.testing.assert_array_equal(np.array(meta["design"]["K_f"]), design_terminal(p).K_f)


def test_build_error_shows_compiler_stderr(built_input, tmp_path, monkeypatch, capsys):
    """A broken runtime header (RUNTIME_DIR monkeypatched): `pacgen build` exits 1 and prints
    gcc's error text; codegen.build raises SolverError with it."""
    broken = tmp_path / "broken_runtime"
    broken.mkdir()
    (broken / "pacgen_rt.h").write_text('#error "pacgen-test: deliberately broken runtime"\n'
                                        + (pgbuild.RUNTIME / "pacgen_rt.h").read_text())
    monkeypatch.setattr(codegen, "RUNTIME_DIR", broken)

    def generate_from_fixture(problem, out_dir, prefix, terminal=None, precision="double"):
        # the sources of the session build (CasADi objects up to date: only the glue recompiles)
        shutil.copytree(built_input.directory, out_dir)
        shutil.copyfile(codegen.runtime_header(), out_dir / "pacgen_rt.h")
        return list(built_input.files)

    monkeypatch.setattr(nlp, "generate", generate_from_fixture)
    rc = cli.main(["build", "paper_input", "--out", str(tmp_path / "out"), "--no-validate"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "deliberately broken runtime" in err and "error" in err, err
    assert "paper_input_nlp.c" in err, err  # gcc names the file it failed on
    with pytest.raises(codegen.SolverError, match=r"(?s)compiling .* failed:.*error: #error.*deliberately broken"):
        backends.build(pgbuild.problem("paper_input"), "nlp", tmp_path / "out2")


@pytest.mark.parametrize("name", ["Bad-Prefix", "9lives", "with space", "UPPER"])
def test_build_bad_name_exits_2(name, tmp_path, capsys):
    rc = cli.main(["build", "paper_input", "--out", str(tmp_path), "--name", name, "--no-validate"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "--name" in err and name in err, err
    assert not any(tmp_path.iterdir()), "nothing may be written for a bad prefix"


def test_custom_prefix_renames_everything(tmp_path):
    """--name a_nlp: every file and symbol carries the new prefix, none the default one."""
    res = backends.build(pgbuild.problem("paper_input"), "nlp", tmp_path, "a_nlp", compile=False)
    d = tmp_path / "a_nlp"
    assert res.directory == d and {"a_nlp.h", "a_nlp.c", "a_nlp_casadi.c"} <= set(res.files)
    for name in res.files:
        text = (d / name).read_text()
        assert "paper_input_nlp" not in text, f"{name} still holds the default prefix"
    header = (d / "a_nlp.h").read_text()
    for fn in API:
        assert re.search(rf"\ba_nlp_{fn}\(", header), fn


# ----------------------------------------------------------------------------- header and symbols

def test_header_documents_every_public_function(built_input):
    P = built_input.prefix
    lines = (built_input.directory / f"{P}.h").read_text().splitlines()
    declared = []
    for i, line in enumerate(lines):
        m = re.match(rf"^(?!\s*/?\*)[\w\s\*]*?\b({P}_\w+)\(", line)  # a declaration, not a comment
        if not m:
            continue
        declared.append(m.group(1)[len(P) + 1:])
        j = i - 1
        while j >= 0 and not lines[j].strip():
            j -= 1
        assert lines[j].rstrip().endswith("*/"), f"{m.group(1)} is not preceded by a comment"
    assert sorted(declared) == sorted(API), declared
    text = "\n".join(lines)
    for macro in ("NX", "NU", "NE", "NYE", "N", "NC"):
        assert re.search(rf"#define {P}_{macro} .*/\*", text), f"{P}_{macro} missing or undocumented"
    from pacgen.controllers import status as st

    for macro in ("OK", "ITERATION_LIMIT", "NULL_POINTER", "NONFINITE_INPUT", "SIGMA_NOT_SYMMETRIC",
                  "SIGMA_INDEFINITE", "SOLVER_FAILED", "INVALID_ARGUMENT", "TERMINAL_OFFSET"):
        m = re.search(rf"#define {P}_{macro} \(?(-?\d+)\)?", text)
        assert m and int(m.group(1)) == getattr(st, macro), f"{P}_{macro} missing or not pacgen.status.{macro}"
    assert re.search(rf"typedef struct {P}_workspace \{{", text), "the workspace must be a complete type"
    assert re.search(rf"int status;.*int detail;.*int iterations;.*{P}_real cost;.*{P}_real solve_time_s;", text, re.S)
    for topic in ("row-major", "Thread safety", "Units", "heap"):
        assert topic in text, f"the header does not document {topic!r}"


def test_header_compiles_alone_in_c_and_cxx(built_input, tmp_path):
    P, d = built_input.prefix, built_input.directory
    src = tmp_path / "only_header.c"
    src.write_text(f'#include "{P}.h"\n#include "{P}.h"\n'
                   f"int main(void) {{ static {P}_workspace ws; {P}_info info; (void)ws; (void)info; "
                   f"return {P}_NX > 0 ? 0 : 1; }}\n")
    for compiler, extra in (("gcc", ["-std=c99", "-pedantic"]), ("g++", ["-x", "c++", "-std=c++11"])):
        if shutil.which(compiler) is None:
            continue
        proc = pgbuild.run([compiler, *extra, "-Wall", "-Wextra", "-Werror", "-fsyntax-only", f"-I{d}", src])
        assert proc.returncode == 0, f"{compiler}: {proc.stderr}"


def _symbols(args, path) -> list:
    proc = pgbuild.run(["nm", *args, path])
    assert proc.returncode == 0, proc.stderr
    return [ln.split()[-1] for ln in proc.stdout.splitlines() if len(ln.split()) == 3]


def test_header_names_the_coordinates_units_and_dt(built_input):
    """The header's comment lists every entry of x, u and xe with the spec's name and unit, and dt."""
    header = (built_input.directory / f"{built_input.prefix}.h").read_text().split("*/")[0]
    assert "Sampling time: not given" in header
    assert re.search(r"^ \*   x\[1\]  x\[1\]$", header, re.M) and re.search(r"^ \*   xe\[1\]  xe\[1\]$", header, re.M)
    text = codegen.coordinates_comment(spec.load("quadrotor"))
    assert "dt = 0.2 s" in text and " *   x[3]  v_x [m/s]" in text and " *   u[3]  perception\n" in text
    assert text.rstrip().endswith("xe[1]  side wall y [m]") and "*/" not in text


def test_exported_symbols_carry_the_prefix(built_input):
    P, d = built_input.prefix, built_input.directory
    exported = _symbols(["-D", "--defined-only"], d / f"lib{P}.so")
    assert exported, "nm found no exported symbol"
    # the clock hook is the one unprefixed pair: weak, shared by every controller of a program
    hooks = {"pacgen_clock_ticks", "pacgen_clock_hz"}
    bad = [s for s in exported if not s.startswith(P + "_") and s not in hooks]
    assert not bad, f"exported symbols without the prefix {P}_: {bad}"
    assert sorted(s[len(P) + 1:] for s in exported if s not in hooks) == sorted(API), "the .so exports exactly the API"
    # the static library: every global symbol is prefixed (or a weak hook), so two controllers link together
    static = _symbols(["-g", "--defined-only"], d / f"lib{P}.a")
    bad = [s for s in static if not s.startswith(P + "_") and s not in hooks]
    assert not bad, f"global symbols of lib{P}.a without the prefix: {bad}"
    weak = pgbuild.run(["nm", "--defined-only", d / f"lib{P}.a"]).stdout
    assert all(re.search(rf" W {h}$", weak, re.M) for h in hooks), "the clock hook must be weak"


# ----------------------------------------------------------------------------- build systems

def test_makefile_flags_and_make_main(built_input, tmp_path):
    """pacgen's own C is built with -Wall -Wextra -Werror (the glue also passes -pedantic), the
    generated CasADi file has its warnings silenced per file, and `make main` builds and runs the
    example closed loop against lib<prefix>.a."""
    P = built_input.prefix
    mk = (built_input.directory / "Makefile").read_text()
    own = re.search(r"^OWN_CFLAGS = (.*)$", mk, re.M).group(1).split()
    assert {"-Wall", "-Wextra", "-Werror", "$(ARCH_CFLAGS)", "-std=c99"} <= set(own)
    assert re.search(r"^ARCH_CFLAGS \?= -O2 -fPIC$", mk, re.M), "the host's flags, replaced by a cross target's"
    gen = re.search(r"^GEN_CFLAGS = (.*)$", mk, re.M).group(1).split()
    assert "-Werror" not in gen and set(codegen.GEN_SILENCE) <= set(gen) and "$(ARCH_CFLAGS)" in gen
    assert re.search(rf"^OWN = {P}\.c {P}_sim\.c$", mk, re.M)
    assert re.search(rf"^GEN = {P}_casadi\.c {P}_st_stages\.c$", mk, re.M)
    assert "silences" in mk and "-Wextra" in mk.split("\n")[3], "the per-file silencing must be documented"
    d = built_input.directory
    proc = pgbuild.run(["gcc", *pgbuild.CFLAGS, "-pedantic", "-O2", "-c", d / f"{P}.c", "-o", tmp_path / "glue.o"])
    assert proc.returncode == 0, proc.stderr
    work = tmp_path / "src"
    shutil.copytree(d, work)  # keeps mtimes: make only builds main
    proc = pgbuild.run(["make", "-s", "-C", work, "main"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stderr, proc.stderr
    proc = pgbuild.run([work / "main"])
    assert proc.returncode == 0, proc.stderr
    rows = [ln.split() for ln in proc.stdout.splitlines()]
    steps = pgbuild.problem("paper_input").steps
    assert [int(r[0]) for r in rows] == list(range(steps))
    p = pgbuild.problem("paper_input")
    statuses = [int(r[1 + p.nx + p.nu + p.ne]) for r in rows]
    assert all(s >= 0 for s in statuses), statuses
    u = np.array([[float(v) for v in r[1 + p.nx:1 + p.nx + p.nu]] for r in rows])
    assert np.all(u >= p.u_min - 1e-9) and np.all(u <= p.u_max + 1e-9)


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not on PATH")
def test_cmakelists_builds(built_input, tmp_path):
    P = built_input.prefix
    src = copy_sources(built_input, tmp_path / "src")
    build = tmp_path / "build"
    proc = pgbuild.run(["cmake", "-S", src, "-B", build, "-DCMAKE_BUILD_TYPE="])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    proc = pgbuild.run(["cmake", "--build", build, "-j", "2"])
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    for lib in (f"lib{P}.so", f"lib{P}.a"):
        assert (build / lib).is_file(), lib
    proc = pgbuild.run([build / f"{P}_main"])
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.splitlines()) == pgbuild.problem("paper_input").steps


# ----------------------------------------------------------------------------- validate CLI

def test_validate_json_paper_state(capsys):
    """`pacgen validate paper_state --json` (builds in a temporary directory): the documented
    schema, max |du| <= 1e-5 against IPOPT over 40 steps, exit code 0."""
    rc = cli.main(["validate", "paper_state", "--backend", "nlp", "--json"])
    out = capsys.readouterr().out
    data = json.loads(out)
    assert list(data) == ["backends"] and len(data["backends"]) == 1
    rep = data["backends"][0]
    assert {"backend", "max_abs_du", "max_abs_dx_closed_loop", "steps", "statuses", "passed"} <= set(rep)
    assert rep["backend"] == "nlp"
    assert isinstance(rep["max_abs_du"], float) and isinstance(rep["max_abs_dx_closed_loop"], float)
    assert rep["steps"] == pgbuild.problem("paper_state").steps == 40
    assert all(isinstance(k, str) and isinstance(v, int) for k, v in rep["statuses"].items())
    assert sum(rep["statuses"].values()) == rep["steps"]
    assert rep["statuses"] == {"0": 40}
    assert rep["max_abs_du"] <= 1e-5 and rep["max_abs_dx_closed_loop"] <= 1e-5
    assert rep["passed"] is True
    assert rc == 0


def test_validate_exit_code_reflects_failure(built_input, monkeypatch, capsys):
    """A tolerance no controller can meet makes `pacgen validate` exit 1 (built once, reused)."""
    from pacgen.analysis import validate

    monkeypatch.setitem(validate.DU_TOLERANCE, "nlp", -1.0)
    monkeypatch.setattr(backends, "build", lambda *a, **k: built_input)
    rc = cli.main(["validate", "paper_input", "--steps", "3"])
    out = capsys.readouterr().out
    assert rc == 1 and "FAIL" in out, out
    assert "statuses 3 x OK" in out and "{" not in out, "statuses in words, no dict repr"


def test_text_differences_allow_kernel_rounding_and_catch_real_changes():
    """The golden comparison passes the last digits a CPU's kernels round their own way and fails
    for a moved number, a changed word, a changed integer or a number that appears or vanishes."""
    base = "static const pg_real K_f[2] = {-0.49189612172531572, 1e-01}; /* (13) */\ncasadi_s0[3] = {2, 1, 0};\n"
    same = base.replace("-0.49189612172531572", "-0.4918961217253161").replace("1e-01", "1.0000000000000002e-01")
    assert pgbuild.text_differences(base, same) == []
    for changed in (base.replace("-0.49189612172531572", "-0.4918961"),       # moved at the 8th digit
                    base.replace("-0.49189612172531572", "0.49189612172531572"),  # a sign
                    base.replace("(13)", "(14)"), base.replace("{2, 1, 0}", "{2, 1, 1}"),
                    base.replace("K_f", "K_g"), base.replace("{2, 1, 0}", "{2, 1}")):
        assert pgbuild.text_differences(base, changed), changed
    assert pgbuild.text_differences("a183=0;", "a183=1e-13;") == []                  # atol near zero
    assert pgbuild.text_differences("a183=0;", "a183=1e-9;")
    assert pgbuild.source_differences({"a.c": b"x = 1.0;"}, {"a.c": b"x = 1.0;", "b.c": b""}) == {
        "b.c": ["only in one build"]}
