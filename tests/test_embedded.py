"""`pacgen build --target cortex-m4` and `pacgen target-test`: the controllers on a Cortex-M4F under QEMU.

Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm (`.ci/run` installs them).
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pacgen import backends
from pacgen.analysis import target_test
from pacgen.backends import targets
from pacgen.problem import spec

CORTEX_M4 = targets.get("cortex-m4")
pytestmark = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                                reason="the Cortex-M4 toolchain or QEMU is not installed (.ci/run installs them)")
STEPS = 6
JSON_KEYS = {"target", "backend", "variant", "label", "real", "steps", "max_abs_du_vs_host_double", "statuses", "instructions",
             "flash_bytes", "ram_bytes", "budget_used", "bound", "unconverged_steps", "passed"}
# The controllers on the stage QP core, which state a worst-case bound (pacgen.backends.structured.solve_bound).
STAGE_BUILDS = {"rti": {"qp": "riccati"}, "nlp": {"solver": "stage"}}


def pacgen_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "pacgen", *args], capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """target-test of both backends of paper_input in float (builds kept for the footprint checks)."""
    problem = spec.load("paper_input")
    out = {}
    for backend in backends.NAMES:
        work = tmp_path_factory.mktemp(f"m4_{backend}")
        out[backend] = (target_test.run(problem, backend, "cortex-m4", "float", STEPS, work_dir=work), work)
    return out


@pytest.mark.parametrize("backend", backends.NAMES)
def test_float_target_agrees_with_host_double(runs, backend):
    report, _ = runs[backend]
    assert report.passed and report.max_abs_du_vs_host_double < 1e-3
    assert report.max_abs_du_vs_host_double > 0.0            # float differs from double: the comparison is real
    assert len(report.statuses) == STEPS and all(s >= 0 for s in report.statuses)
    assert report.host_statuses == [0] * STEPS
    i = report.instructions
    assert 0 < i["median"] <= i["max"] and i["startup"] > i["median"]
    assert 0 < report.stack_bytes < 16 * 1024


@pytest.mark.parametrize("backend", backends.NAMES)
def test_float_library_has_no_soft_double_calls(runs, backend):
    report, work = runs[backend]
    lib = next((work / "cortex-m4").glob("*/lib*.a"))
    assert report.soft_double_calls == 0
    assert targets.soft_double_calls(CORTEX_M4, lib) == {}
    # an independent count over the disassembly: no call to a double routine at all
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", lib], capture_output=True, text=True).stdout
    assert not re.search(r"\bbl?\s+[0-9a-f]* <(__aeabi_d\w+|__aeabi_f2d|sqrt|fmax|fmin|fabs)>", dis)


def test_double_library_is_counted(tmp_path):
    """The counter finds the soft-double calls of a double build (so a zero above means something)."""
    built = backends.build(spec.load("paper_input"), "rti", tmp_path, target="cortex-m4")
    calls = targets.soft_double_calls(CORTEX_M4, built.directory / f"lib{built.prefix}.a")
    assert calls.get("__aeabi_dmul", 0) > 10 and built.footprint["soft_double_calls"] == sum(calls.values())


@pytest.mark.parametrize("backend", backends.NAMES)
def test_footprint_matches_size_and_the_header(runs, backend):
    report, work = runs[backend]
    directory = next((work / "cortex-m4").glob("*/"))
    prefix = directory.name
    rows = subprocess.run(["arm-none-eabi-size", directory / f"lib{prefix}.a"], capture_output=True,
                          text=True).stdout.splitlines()[1:]
    text, data, bss = (sum(int(r.split()[k]) for r in rows) for k in range(3))
    ws = targets.workspace_size(CORTEX_M4, directory, prefix)
    assert report.flash_bytes == text + data
    assert report.ram_bytes == data + bss + ws
    # the workspace on a 32-bit float target: every member is 4 bytes (float, int, pointer)
    header = (directory / f"{prefix}.h").read_text()
    assert f"typedef float {prefix}_real;" in header and ws % 4 == 0


@pytest.fixture(scope="module")
def stage_runs(tmp_path_factory):
    """target-test of the stage controllers of paper_input in float, one at a small budget (4 QPs'
    worth of its start-up), so that the bound is tight enough for the check to mean something."""
    problem = spec.load("paper_input")
    out = {}
    for backend, options in STAGE_BUILDS.items():
        out[backend] = target_test.run(problem, backend, "cortex-m4", "float", STEPS, options=options,
                                       work_dir=tmp_path_factory.mktemp(f"m4_stage_{backend}"))
    out["rti_budget"] = target_test.run(problem, "rti", "cortex-m4", "float", STEPS,
                                        options={"qp": "riccati", "budget": 24},
                                        work_dir=tmp_path_factory.mktemp("m4_stage_budget"))
    return out


@pytest.mark.parametrize("name", [*STAGE_BUILDS, "rti_budget"])
def test_no_solve_exceeds_the_worst_case_bound(stage_runs, name):
    report = stage_runs[name]
    b = report.bound
    assert b is not None and report.within_bound
    assert max(report.instructions["startup"], report.instructions["max"]) <= b["instructions"]
    assert all(0 < used <= b["budget"] for used in report.budget_used)
    assert report.passed and all(s >= 0 for s in report.statuses)


def test_elastic_steps_stay_within_the_worst_case_bound(tmp_path):
    """From a state where no admissible input keeps the state bounds (12) at the next stage, the rti's
    steps solve the elastic QP (status ITERATION_LIMIT, no fallback) on the M4 in float, every solve
    within the header's bound and the budget."""
    problem = spec.load("paper_input").replace(x0=np.array([9.5, 9.5]))   # x_1[0] >= 19 - 2.5 > 10
    report = target_test.run(problem, "rti", "cortex-m4", "float", 8, options={"qp": "riccati"}, work_dir=tmp_path)
    b = report.bound
    assert 1 in report.statuses and all(s >= 0 for s in report.statuses), report.statuses
    assert report.within_bound and max(report.instructions["startup"], report.instructions["max"]) <= b["instructions"]
    assert all(0 < used <= b["budget"] for used in report.budget_used)


def test_bound_follows_the_budget(stage_runs):
    """The stated bound is the budget's: a smaller budget, a proportionally smaller bound."""
    full, small = stage_runs["rti"].bound, stage_runs["rti_budget"].bound
    assert small["budget"] == 24 and small["iterations"] == 24
    assert small["instructions"] < full["instructions"] * 24 / full["budget"] * 2
    assert small["per_iteration"] == full["per_iteration"]


def test_target_test_fails_a_solve_over_its_bound(monkeypatch, capsys):
    """A bound below what the solves take (a constant of the count scaled down): exit 1, the figures named."""
    from pacgen import cli
    from pacgen.backends.structured import solve_bound

    monkeypatch.setitem(solve_bound.INSTRUCTIONS_PER_OP, "float", 1e-3)
    code = cli.main(["target-test", "paper_input", "--backend", "rti", "--qp", "riccati", "--float", "--steps", "2"])
    err = capsys.readouterr().err
    assert code == 1 and re.search(r"a solve took [\d,]+ instructions > the build's worst-case bound [\d,]+", err), err


def _report(backend, statuses, host, du=1e-5):
    return target_test.TargetReport("cortex-m4", backend, "float", len(statuses), du, statuses, host,
                                    {"startup": 1, "median": 1, "max": 1}, 0, 0, 0, 0, 1e-3)


def test_a_target_step_that_did_not_solve_where_the_host_did_fails():
    """Agreement in u is not enough: the exact controller at its iteration limit (status 1) where
    the host double build converged, or any fallback where the host solved, fails target-test."""
    assert _report("nlp", [0, 2, 0], [0, 2, 0]).passed
    limit = _report("nlp", [0, 1, 0, 1], [0, 0, 0, 1])
    assert not limit.passed and limit.agrees and limit.unconverged_steps == [1]
    assert _report("rti", [0, 1, 0], [0, 0, 0]).passed          # the rule for iteration limits is the exact controller's
    fallback = _report("rti", [0, -15, 0], [0, 0, 0])
    assert not fallback.passed and fallback.unconverged_steps == [1]
    assert _report("rti", [0, -15], [0, -15]).passed            # both fell back: the build agrees
    assert not _report("nlp", [0, 0], [0, 0], du=2e-3).passed


def test_instruction_counts_use_the_calibration():
    out = target_test.LoopOutput([0, 0, 0, 0], np.array([100.0, 4.0, 6.0, 5.0]), np.zeros((4, 1)), (2000, 50), 0)
    assert target_test.instruction_counts(out) == {"startup": 4000, "median": 200, "max": 240}


def test_qemu_icount_calibration_is_forty_instructions_per_tick(runs):
    """-icount shift=0: 1 ns per instruction; the CMSDK timer counts at 25 MHz: 40 instructions a tick."""
    _, work = runs["nlp"]
    elf = next((work / "cortex-m4").glob("*/target_loop.elf"))
    out = target_test.run_qemu(CORTEX_M4, elf)
    insns, ticks = (int(v) for v in re.search(r"^calibrate (\d+) (\d+)$", out, re.M).groups())
    assert insns / ticks == pytest.approx(1e9 / CORTEX_M4.board.timer_hz, rel=1e-3)


def test_double_target_matches_host_to_rounding(tmp_path):
    """The double build on the M4F (soft double, no contraction) reproduces the host's inputs."""
    report = target_test.run(spec.load("paper_input"), "nlp", "cortex-m4", "double", 3, work_dir=tmp_path)
    assert report.max_abs_du_vs_host_double < 1e-9 and report.statuses == report.host_statuses


def test_target_test_json_and_tolerance_failure(tmp_path):
    proc = pacgen_cli("target-test", "--backend", "rti", "--float", "--steps", "3", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert set(data) == JSON_KEYS and set(data["instructions"]) == {"startup", "median", "max"}
    assert data["bound"] is None or (data["bound"]["within"] and data["bound"]["instructions"] >= data["instructions"]["max"])
    assert data["real"] == "float" and data["steps"] == 3 and len(data["statuses"]) == 3
    # a tolerance no float build meets: reported with the measured figure, exit 1, no traceback
    proc = pacgen_cli("target-test", "--backend", "rti", "--float", "--steps", "3", "--tolerance", "1e-12")
    assert proc.returncode == 1, proc.stderr
    assert re.search(r"max \|du\| = \d\.\d+e-\d+ > 1e-12", proc.stderr) and "Traceback" not in proc.stderr


def test_bad_target_inputs(tmp_path):
    proc = pacgen_cli("build", "--target", "avr", "--out", str(tmp_path))
    assert proc.returncode == 2 and "--target" in proc.stderr and "Traceback" not in proc.stderr
    proc = pacgen_cli("target-test", "--target", "host")
    assert proc.returncode == 2 and "--target" in proc.stderr and "QEMU" in proc.stderr
    proc = pacgen_cli("target-test", "--steps", "0")
    assert proc.returncode == 2 and "--steps" in proc.stderr


def test_missing_toolchain_names_the_packages(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path))   # no arm-none-eabi-*, no qemu
    for args in (["build", "--target", "cortex-m4", "--out", str(tmp_path / "out")], ["target-test"]):
        proc = pacgen_cli(*args, env=env)
        assert proc.returncode == 1, proc.stderr
        assert "gcc-arm-none-eabi" in proc.stderr and "libnewlib-arm-none-eabi" in proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
    # the compiler present but QEMU missing
    for tool in ("gcc", "ar", "ld", "objcopy", "size", "nm", "objdump"):
        (tmp_path / f"arm-none-eabi-{tool}").symlink_to(shutil.which(f"arm-none-eabi-{tool}"))
    (tmp_path / "make").symlink_to(shutil.which("make"))
    proc = pacgen_cli("target-test", env=env)
    assert proc.returncode == 1 and "apt-get install qemu-system-arm" in proc.stderr, proc.stderr


@pytest.mark.parametrize("name", ["paper_state", "paper_kalman"])
def test_every_builtin_builds_for_cortex_m4(name, tmp_path):
    problem = spec.load(name)
    for backend in backends.NAMES:
        built = backends.build(problem, backend, tmp_path, precision="float", target="cortex-m4")
        assert built.footprint["soft_double_calls"] == 0
        assert (built.directory / f"lib{built.prefix}.a").is_file()
        assert not (built.directory / f"lib{built.prefix}.so").exists()


def test_firmware_makefile_fragment_links_a_program(runs, tmp_path):
    """A firmware Makefile that includes <prefix>.mk compiles against the header and links the library."""
    _, work = runs["rti"]
    directory = next((work / "cortex-m4").glob("*/"))
    prefix, var = directory.name, directory.name.upper()
    (tmp_path / "fw.c").write_text(
        f'#include "{prefix}.h"\nstatic {prefix}_workspace ws;\n'
        f'int main(void) {{ {prefix}_real x[{prefix}_NX] = {{0}}, mu[{prefix}_NE] = {{0}}, '
        f'S[{prefix}_NE * {prefix}_NE] = {{0}}, u[{prefix}_NU];\n'
        f'  {prefix}_init(&ws); return {prefix}_solve(&ws, x, mu, S, u) < -100; }}\n')
    (tmp_path / "Makefile").write_text(
        f"include {directory}/{prefix}.mk\n"
        f"fw.elf: fw.c\n\tarm-none-eabi-gcc $({var}_CFLAGS) $({var}_INCLUDES) --specs=nosys.specs "
        f"fw.c $({var}_LIB) -lm -o $@\n")
    proc = subprocess.run(["make", "-s", "-C", tmp_path, "fw.elf"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    head = subprocess.run(["arm-none-eabi-objdump", "-f", tmp_path / "fw.elf"], capture_output=True, text=True).stdout
    assert "elf32-littlearm" in head and "EXEC_P" in head


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not on PATH")
def test_cmake_toolchain_file_cross_builds(runs, tmp_path):
    _, work = runs["nlp"]
    src = next((work / "cortex-m4").glob("*/"))
    shutil.copytree(src, tmp_path / "src", ignore=shutil.ignore_patterns("*.o", "*.a", "*.su", "*.elf"))
    build = tmp_path / "b"
    cfg = subprocess.run(["cmake", "-S", tmp_path / "src", "-B", build,
                          f"-DCMAKE_TOOLCHAIN_FILE={tmp_path / 'src' / 'toolchain-cortex-m4.cmake'}"],
                         capture_output=True, text=True)
    assert cfg.returncode == 0, cfg.stderr
    proc = subprocess.run(["cmake", "--build", build, "-j2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr
    lib = next(Path(build).glob("lib*.a"))
    head = subprocess.run(["arm-none-eabi-objdump", "-f", lib], capture_output=True, text=True).stdout
    assert "elf32-littlearm" in head
