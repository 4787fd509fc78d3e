"""The libFuzzer harness of the C API (benchmarks/fuzz.sh, tests/c/fuzz_harness.c, ASan + UBSan): the
committed corpus tests/c/fuzz_corpus replayed once per backend (the harness builds, and every sequence
of calls in the corpus keeps its invariants), and a 60-second smoke run per backend from it.

Skipped when clang cannot link -fsanitize=fuzzer here (Debian: apt-get install -y clang; .ci/run does).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pgbuild
import pytest

pytestmark = pytest.mark.slow

SCRIPT = pgbuild.REPO / "benchmarks" / "fuzz.sh"
SECONDS = 60


def fuzzer_available(tmp) -> bool:
    if shutil.which("clang") is None:
        return False
    src = tmp / "probe.c"
    src.write_text("#include <stdint.h>\n#include <stddef.h>\n"
                   "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n")
    return subprocess.run(["clang", "-fsanitize=fuzzer,address,undefined", src, "-o", tmp / "probe"],
                          capture_output=True).returncode == 0


def run_fuzz(backend: str, seconds: str, tmp) -> subprocess.CompletedProcess:
    """benchmarks/fuzz.sh BACKEND SECONDS under ASan + UBSan in tmp; skips without libFuzzer, fails on a finding."""
    if not fuzzer_available(tmp):
        pytest.skip("clang with libFuzzer is not available")
    env = dict(os.environ, PACGEN_FUZZ_DIR=str(tmp / "work"), PACGEN_FUZZ_MODE="asan", PACGEN_PYTHON=sys.executable,
               PACGEN_FUZZ_COVERAGE="0")
    proc = subprocess.run([SCRIPT, backend, seconds], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-5000:]
    assert "fuzz.sh: no finding" in proc.stdout, proc.stdout
    return proc


@pytest.mark.parametrize("backend", ["nlp", "rti"])
def test_fuzz_replays_the_corpus(backend, tmp_path):
    proc = run_fuzz(backend, "replay", tmp_path)
    n = len(list((pgbuild.REPO / "tests" / "c" / "fuzz_corpus").iterdir()))
    assert f"replayed: {n} inputs" in proc.stdout, proc.stdout


@pytest.mark.parametrize("backend", ["nlp", "rti"])
def test_fuzz_smoke(backend, tmp_path):
    proc = run_fuzz(backend, str(SECONDS), tmp_path)
    assert int(re.search(r"executions: (\d+)", proc.stdout).group(1)) >= 1, proc.stdout   # it ran, with no finding
    units, budget = re.search(r"one solve \(units wall-s cpu-s\): (\d+) \S+ \S+ \(budget (\d+)\)", proc.stdout).groups()
    assert 0 < int(units) <= int(budget), proc.stdout
    assert "source coverage: not measured (PACGEN_FUZZ_COVERAGE=0)" in proc.stdout, proc.stdout


def test_fuzz_script_rejects_bad_arguments():
    for args in ([], ["qp", "10"], ["nlp", "0"], ["nlp", "ten"], ["nlp", "replays"]):
        proc = subprocess.run([SCRIPT, *args], capture_output=True, text=True)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        assert "usage" in proc.stderr or "must be" in proc.stderr


def test_fuzz_checks_every_solve_against_the_solve_bound(tmp_path):
    """A stated worst-case bound (here PACGEN_FUZZ_BOUND, as a header's <prefix>_WCET_* would give it)
    below what the start-up solve needs is a finding: the harness checks the bound on every solve."""
    if not fuzzer_available(tmp_path):
        pytest.skip("clang with libFuzzer is not available")
    env = dict(os.environ, PACGEN_FUZZ_DIR=str(tmp_path / "work"), PACGEN_FUZZ_MODE="asan",
               PACGEN_PYTHON=sys.executable, PACGEN_FUZZ_COVERAGE="0", PACGEN_FUZZ_BOUND="1 1")
    proc = subprocess.run([SCRIPT, "rti", "replay"], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 1, proc.stdout + proc.stderr[-3000:]
    assert "INVARIANT" in proc.stderr and "solve bound" in proc.stderr, proc.stderr[-3000:]


def test_fuzz_script_rejects_a_bad_bound():
    for bound in ("1", "0 5", "a b", "3 4 5"):
        proc = subprocess.run([SCRIPT, "rti", "replay"], env=dict(os.environ, PACGEN_FUZZ_BOUND=bound),
                              capture_output=True, text=True)
        assert proc.returncode == 2 and "PACGEN_FUZZ_BOUND" in proc.stderr, (bound, proc.stderr)
