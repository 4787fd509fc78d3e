"""``pacgen target-test``: a controller's closed loop on its target under QEMU, against the host.

The same closed-loop program (templates/target_loop.c: plant (11a), environment (19a) and
measurement (19b) on a fixed noise table, estimator (20), controller (10)) is compiled twice:
for the target, linked with the target's library, its start-up file and linker script, and run
under QEMU with semihosting; and for the host, linked with the host's double build of the same
backend. Each step's input u_k of the two runs is compared (max |du| vs host double).

Instruction counts: QEMU runs with ``-icount shift=0`` (every instruction advances the virtual
clock by 1 ns), and the program reads the board timer around each solve. The ticks per
instruction follow from a calibration loop of known length in the same run, so the counts do
not depend on the board clock QEMU models. Step 0 is the start-up (the first solve after init);
``median`` and ``max`` are over the steady steps 1..K-1.

Convergence: the target build passes only where it agrees with the host double build (max |du|
within the tolerance) and solved wherever the host did (``unconverged_steps``: a fallback against a
solved host step, or the exact controller at its iteration limit where the host converged).

Worst-case bound: a build that states one (problem.json's ``solve_bound``, pacgen.backends.structured.solve_bound;
the controllers on the stage QP core) is checked against it: no solve, the start-up included, may
take more instructions (``within_bound``; ``pacgen target-test`` exits 1 otherwise). Builds without
one (the whole-problem sqpmethod and OSQP variants) report ``bound: null``.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.backends import common, targets
from pacgen.controllers import status as st
from pacgen.errors import SolverError
from pacgen.problem.scenario import Noise

DU_TOLERANCE = backends.FLOAT_DU_TOLERANCE   # largest |u_target - u_host double| that passes
QEMU_TIMEOUT_S = 600.0


@dataclasses.dataclass
class TargetReport:
    """The comparison of one backend's target run with its host double run."""

    target: str
    backend: str
    real: str
    steps: int
    max_abs_du_vs_host_double: float
    statuses: list
    host_statuses: list
    instructions: dict          # startup, median, max (instructions per solve)
    flash_bytes: int
    ram_bytes: int
    stack_bytes: int            # deepest stack of init and the solves, measured on the target
    soft_double_calls: int
    tolerance: float
    variant: str = ""           # the build's variant and its name in tables (``backends.label``)
    label: str = ""
    bound: dict | None = None   # the build's solve_bound (instructions of one solve at most), if it states one
    budget_used: list = dataclasses.field(default_factory=list)   # of the solve budget, per step

    @property
    def agrees(self) -> bool:
        """max |du| vs the host double build within the tolerance."""
        return bool(self.max_abs_du_vs_host_double <= self.tolerance)

    @property
    def unconverged_steps(self) -> list:
        """Steps where the target build did not solve where the host double build did: a fallback
        (negative status) against a non-negative host status, and for an exact controller (one
        whose validation rule is |du| alone: no ``closed_loop`` rule in the registry) also its
        iteration limit against a host step that converged."""
        exact = backends.get(self.backend).closed_loop is None
        out = []
        for k, (t, h) in enumerate(zip(self.statuses, self.host_statuses)):
            if t < 0 <= h or (exact and t == st.ITERATION_LIMIT and h >= 0 and h != st.ITERATION_LIMIT):
                out.append(k)
        return out

    @property
    def passed(self) -> bool:
        """Agrees with the host double build and converged wherever it did."""
        return self.agrees and not self.unconverged_steps

    @property
    def within_bound(self) -> bool:
        """No solve took more instructions than the build's worst-case bound (True without one)."""
        if self.bound is None:
            return True
        return max(self.instructions["startup"], self.instructions["max"]) <= self.bound["instructions"]

    def as_json(self) -> dict:
        """The fields of ``pacgen target-test --json``."""
        keys = ("target", "backend", "variant", "label", "real", "steps", "max_abs_du_vs_host_double", "statuses", "instructions",
                "flash_bytes", "ram_bytes", "budget_used", "unconverged_steps", "passed")
        out = {k: getattr(self, k) for k in keys}
        out["bound"] = None if self.bound is None else {
            "instructions": self.bound["instructions"], "within": self.within_bound,
            "over_median": self.bound["instructions"] / max(1, self.instructions["median"]),
            **{k: self.bound[k] for k in ("fixed", "per_qp", "per_iteration", "qps", "iterations", "budget")}}
        return out


def loop_source(problem, prefix: str, steps: int, seed: int) -> str:
    """The closed-loop program for ``prefix`` on the noise table Noise.draw(problem, steps, seed)."""
    p = problem
    noise = Noise.draw(p, steps, seed)
    return common.render("target_loop.c", prefix=prefix, loop_defines=common.loop_defines(p, prefix), steps=steps, seed=seed,
                         **common.plant_values(p), zeta=common.fmt(noise.zeta), psi=common.fmt(noise.psi), x0=common.fmt(p.x0),
                         mu0=common.fmt(p.mu0), Sigma0=common.fmt(p.Sigma0), xe0=common.fmt(noise.xe0))


def _run(cmd: list, what: str, timeout: float | None = None) -> str:
    try:
        proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise SolverError(f"{what} took longer than {timeout:g} s (stopped)") from None
    if proc.returncode != 0:
        raise SolverError(f"{what} failed (exit {proc.returncode}):\n{(proc.stderr or proc.stdout).strip()[-2000:]}")
    return proc.stdout


def build_target_program(target: targets.Target, directory: Path, prefix: str, source: str) -> Path:
    """The target's closed-loop ELF: loop, start-up file and linker script with lib<prefix>.a."""
    board = target.board
    (directory / "target_loop.c").write_text(source)
    (directory / board.startup).write_text(common.render(board.startup))
    (directory / board.linker_script).write_text(common.render(board.linker_script))
    elf = directory / "target_loop.elf"
    _run([target.tool("gcc"), "-std=c99", *target.arch_cflags, "-Wall", "-Wextra", "-Werror", "-DPACGEN_HARNESS_TARGET",
          f"-I{directory}", directory / "target_loop.c", directory / board.startup, directory / f"lib{prefix}.a",
          "-lm", *board.link_flags, "-T", directory / board.linker_script, "-o", elf],
         f"linking the {target.name} closed loop")
    return elf


def build_host_program(directory: Path, prefix: str, source: str) -> Path:
    """The host's closed-loop program with the host build's lib<prefix>.a."""
    (directory / "target_loop.c").write_text(source)
    exe = directory / "target_loop"
    _run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{directory}", directory / "target_loop.c",
          directory / f"lib{prefix}.a", "-lm", "-o", exe], "linking the host closed loop")
    return exe


def run_qemu(target: targets.Target, elf: Path, timeout: float = QEMU_TIMEOUT_S) -> str:
    """The semihosting output of ``elf`` on the target's board, with the instruction-count clock."""
    board = target.board
    return _run([board.qemu, "-M", board.machine, "-cpu", board.cpu, "-nographic", "-monitor", "none",
                 "-serial", "none", "-semihosting-config", "enable=on,target=native", "-icount", "shift=0",
                 "-kernel", elf], f"QEMU ({board.machine}) running {elf.name}", timeout)


@dataclasses.dataclass
class LoopOutput:
    statuses: list
    ticks: np.ndarray
    u: np.ndarray
    calibration: tuple      # (instructions, ticks) of the calibration loop
    stack_bytes: int
    budget_used: list = dataclasses.field(default_factory=list)   # of the solve budget, per step
    iterations: list = dataclasses.field(default_factory=list)    # solver iterations (info.iterations), per step


def parse_output(text: str, steps: int, nu: int) -> LoopOutput:
    """The lines of target_loop.c; SolverError when the program stopped early."""
    rows = [line.split() for line in text.splitlines() if line.startswith("step ")]
    if len(rows) != steps or "done" not in text.split():
        raise SolverError(f"the closed loop stopped after {len(rows)} of {steps} steps:\n{text.strip()[-2000:]}")
    cal = re.search(r"^calibrate (\d+) (\d+)$", text, re.M)
    stack = re.search(r"^stack (\d+)$", text, re.M)
    return LoopOutput([int(r[2]) for r in rows], np.array([int(r[3]) for r in rows], float),
                      np.array([[float(v) for v in r[6:6 + nu]] for r in rows]),
                      (int(cal.group(1)), int(cal.group(2))) if cal else (0, 0), int(stack.group(1)) if stack else 0,
                      [int(r[4]) for r in rows], [int(r[5]) for r in rows])


def instruction_counts(out: LoopOutput) -> dict:
    """Instructions per solve: startup (step 0), median and max of the steady steps."""
    insns, ticks = out.calibration
    if ticks <= 0:
        raise SolverError("the instruction-count calibration measured no timer ticks (QEMU without -icount?)")
    per_step = out.ticks * (insns / ticks)
    steady = per_step[1:] if len(per_step) > 1 else per_step
    return {"startup": int(round(per_step[0])), "median": int(round(float(np.median(steady)))),
            "max": int(round(float(np.max(steady))))}


def run(problem, backend: str, target: str = "cortex-m4", precision: str = "float", steps: int = 40,
        options=None, work_dir=None, tolerance: float = DU_TOLERANCE, log=None) -> TargetReport:
    """Build ``backend`` for ``target`` and the host, run the closed loop on both, compare them.

    Parameters
    ----------
    problem : Problem
    backend : str
        A name of the backend registry.
    target : str
        A target of ``targets.REGISTRY`` with a QEMU board.
    precision : {"double", "float"}
        The arithmetic of the target build (the host build is always double).
    steps : int
        Closed-loop steps (>= 1), on the noise table of the problem's seed.
    options : dict, optional
        Backend build options (as ``backends.build``).
    work_dir : path-like, optional
        Where the builds go (kept); a temporary folder, removed afterwards, by default.
    tolerance : float
        ``passed`` when max |du| vs host double is at most this.
    log : callable, optional
        Progress messages (one str each).

    Returns
    -------
    TargetReport

    Raises
    ------
    SpecError
        Unknown backend or target, a target without a QEMU board.
    SolverError
        A build, the link or the run failed (ToolchainError: the toolchain or QEMU is missing).
    """
    tgt = targets.get(target)
    targets.check_emulator(tgt)
    log = log or (lambda msg: None)
    tmp = None
    if work_dir is None:
        tmp = tempfile.mkdtemp(prefix="pacgen-target-")
        work_dir = tmp
    root = Path(work_dir)
    try:
        log(f"building {backends.label(backend, options)} ({precision}) for {tgt.name} ...")
        built = backends.build(problem, backend, root / tgt.name, precision=precision, options=options, target=tgt.name)
        log(f"building {backend} (double) for the host ...")
        host = backends.build(problem, backend, root / "host", built.prefix, options=options)
        source = loop_source(problem, built.prefix, steps, problem.seed)
        elf = build_target_program(tgt, built.directory, built.prefix, source)
        exe = build_host_program(host.directory, host.prefix, source)
        log(f"running {steps} steps under QEMU ({tgt.board.machine}) and on the host ...")
        on_target = parse_output(run_qemu(tgt, elf), steps, problem.nu)
        on_host = parse_output(_run([exe], "the host closed loop", QEMU_TIMEOUT_S), steps, problem.nu)
        meta = json.loads((built.directory / "problem.json").read_text())
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    fp = built.footprint
    return TargetReport(tgt.name, backend, precision, steps, float(np.max(np.abs(on_target.u - on_host.u))),
                        on_target.statuses, on_host.statuses, instruction_counts(on_target), fp["flash_bytes"],
                        fp["ram_bytes"], on_target.stack_bytes, fp["soft_double_calls"], tolerance,
                        backends.variant(backend, options), backends.label(backend, options),
                        bound=meta.get("solve_bound"), budget_used=on_target.budget_used)
