"""Monte Carlo check of the chance constraints (4): R independent closed loops, exact intervals.

Each run draws the true environment state from the prior, xe_0 ~ N(mu0, Sigma0), and its own
process and measurement noise from child ``i`` of ``numpy.random.SeedSequence(seed)``, so every
run is reproducible on its own and the result does not depend on how runs are spread over worker
processes. Per chance constraint i and time step k the number of runs with a true violation
h_s x_k + h_e xe_k > h_b is counted; time steps are never pooled (they are correlated within a
run), and step 0 is reported apart because x_0 is given: its violations depend only on x_0 and the
prior, not on the controller. Each count gets an exact Clopper-Pearson 95% interval; the verdict
(``pacgen.analysis.statistics``) fails when some cell of step k >= 1 is significantly above
epsilon_i at a family-wise level of 5 % (``violated``), says ``proved`` when a proof within
epsilon_i + margin was asked for and holds, and ``not shown violated`` otherwise.

The closed loop is the one of ``pacgen.analysis.simulate`` (same timing convention and noise draws). For
the C backends whole chunks of runs go to the library's batch simulator ``P_simulate``
(``pacgen.analysis.batch``); ``CLoop`` is the same loop driven step by step from Python with the
same arithmetic, and gives bit-identical results. The chunks run in this process, a process pool
or on a Dask cluster (``pacgen.analysis.engines``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pacgen import backends
from pacgen.analysis import deadline, engines
from pacgen.analysis import resume as resume_file
from pacgen.analysis.batch import BatchLoop, OrderedCost, affine, violation_flags
from pacgen.analysis.progress import ProgressBar
from pacgen.analysis.simulate import Noise, simulate
from pacgen.analysis.statistics import Summary, Tally
from pacgen.backends.common import has_simulator
from pacgen.controllers import status as st
from pacgen.errors import PacgenError, SpecError
from pacgen.model import Model
from pacgen.problem.scenario import noise_roots
from pacgen.problem.spec import Problem

CHUNK_MAX = 250   # runs per chunk at most: a chunk is one P_simulate call and one progress tick
CHUNKS = 128      # chunks of a campaign at least (while they hold a run or more): work for every worker
SAVE_EVERY_S = 5.0  # the resume file is rewritten at most this often (and at least 20 x its write time apart)

# ----------------------------------------------------------------------------- one run


def run_seed(seed: int, index: int) -> np.random.SeedSequence:
    """Run ``index``'s seed: child ``index`` of ``SeedSequence(seed)`` (same as ``.spawn(R)[index]``)."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def prior_problem(problem: Problem) -> Problem:
    """The problem without ``simulation.xe``, so that ``Noise.draw`` samples xe_0 from N(mu0, Sigma0)."""
    return problem if problem.xe is None else problem.replace(xe=None)


def draw_noise(problem: Problem, steps: int, seed: int, index: int, prior: Problem | None = None,
               roots: tuple | None = None) -> Noise:
    """Run ``index``'s draws: xe_0 from the prior N(mu0, Sigma0) (never ``simulation.xe``) and noise.
    ``prior`` is ``prior_problem(problem)`` and ``roots`` ``noise_roots(problem)`` when the caller has them."""
    return Noise.draw(prior or prior_problem(problem), steps, run_seed(seed, index), roots=roots)


@dataclasses.dataclass
class RunData:
    x: np.ndarray           # (steps+1) x nx
    u: np.ndarray           # steps x nu
    xe: np.ndarray          # (steps+1) x ne
    mu: np.ndarray          # (steps+1) x ne
    Sigma: np.ndarray       # (steps+1) x ne x ne
    status: np.ndarray      # steps
    iterations: np.ndarray  # steps
    detail: np.ndarray      # steps: why the solver stopped (pacgen.controllers.status.DETAILS)
    solve_time_s: np.ndarray


class PythonLoop:
    """The closed loop of any controller object through ``pacgen.analysis.simulate`` (reference, test fakes)."""

    def __init__(self, problem: Problem, controller):
        self.problem, self.controller = problem, controller

    def run(self, noise: Noise, steps: int) -> RunData:
        tr = simulate(self.problem, self.controller, steps=steps, noise=noise)
        detail = np.array([getattr(r, "detail", st.DETAIL_NONE) for r in tr.plans], int)
        return RunData(tr.x, tr.u, tr.xe, tr.mu, tr.Sigma, tr.status, tr.iterations, detail, tr.solve_time_s)


class CLoop:
    """The closed loop of ``pacgen.analysis.simulate`` for a loaded C controller, driven step by step from Python.

    The solve, the sensing matrices and the estimator (20) are the library's ``P_solve``,
    ``P_sensing`` and ``P_estimate``; plant (11a), environment (19a) and measurement (19b) are
    computed here in the operation order of the batch simulator (``batch.affine``), so this loop and
    ``P_simulate`` (``BatchLoop``) are bit-identical: it is the reference the batch is tested against.
    """

    def __init__(self, problem: Problem, controller):
        p, c = problem, controller
        self.problem, self.controller = p, c
        ffi, lib, P = c.ffi, c.lib, c.prefix
        self._solve = getattr(lib, f"{P}_solve")
        self._estimate = getattr(lib, f"{P}_estimate")
        self._sensing = getattr(lib, f"{P}_sensing")
        self._get_info = getattr(lib, f"{P}_get_info")
        self.ws, self.info = c.ws, c._info
        z = lambda n: np.zeros(n, c.dtype)  # noqa: E731  (the library's arithmetic, double or float)
        self.x, self.u = z(p.nx), z(p.nu)
        self.mu, self.S = z(p.ne), z(p.ne * p.ne)
        self.xe, self.y = z(p.ne), z(p.nye)
        self.C, self.D = z(p.nye * p.ne), z(p.nye * p.nzeta)
        self.C2, self.D2 = self.C.reshape(p.nye, p.ne), self.D.reshape(p.nye, p.nzeta)
        buf = lambda a: ffi.from_buffer(c.ctype, a)  # noqa: E731
        self.px, self.pu, self.pmu, self.pS = buf(self.x), buf(self.u), buf(self.mu), buf(self.S)
        self.pxe, self.py, self.pC, self.pD = buf(self.xe), buf(self.y), buf(self.C), buf(self.D)
        self.A, self.B, self.Ae, self.Be = p.A.tolist(), p.B.tolist(), p.Ae.tolist(), p.Be.tolist()

    def run(self, noise: Noise, steps: int) -> RunData:
        p = self.problem
        X = np.empty((steps + 1, p.nx))
        U = np.empty((steps, p.nu))
        MU = np.empty((steps + 1, p.ne))
        SIG = np.empty((steps + 1, p.ne * p.ne))
        XE = np.empty((steps + 1, p.ne))
        status = np.empty(steps, int)
        iters = np.empty(steps, int)
        detail = np.empty(steps, int)
        times = np.empty(steps)
        XE[0] = noise.xe0
        psi, zeta = noise.psi.tolist(), noise.zeta.tolist()
        for k in range(steps):                                # (19a): independent of the control
            XE[k + 1] = affine(self.Ae, XE[k].tolist(), self.Be, psi[k])
        x, u, mu, S, xe, y = self.x, self.u, self.mu, self.S, self.xe, self.y
        x[:] = p.x0
        mu[:] = p.mu0
        S[:] = p.Sigma0.ravel()
        self.controller.reset()
        solve, sensing, estimate, get_info = self._solve, self._sensing, self._estimate, self._get_info
        ws, info = self.ws, self.info
        px, pu, pmu, pS, pxe, py, pC, pD = self.px, self.pu, self.pmu, self.pS, self.pxe, self.py, self.pC, self.pD
        for k in range(steps):
            X[k] = x
            MU[k] = mu
            SIG[k] = S
            status[k] = solve(ws, px, pmu, pS, pu)
            get_info(ws, info)
            iters[k] = info.iterations
            detail[k] = info.detail
            times[k] = info.solve_time_s
            U[k] = u
            xe[:] = XE[k]
            sensing(px, pu, pxe, pC, pD)
            y[:] = affine(self.C2.tolist(), xe.tolist(), self.D2.tolist(), zeta[k])   # (19b), true xe
            estimate(ws, px, pu, py, pmu, pS)                                        # (20), in place
            x[:] = affine(self.A, x.tolist(), self.B, u.tolist())                    # (11a)
        X[steps] = x
        MU[steps] = mu
        SIG[steps] = S
        return RunData(X, U, XE, MU, SIG.reshape(steps + 1, p.ne, p.ne), status, iters, detail, times)


def closed_loop_cost(problem: Problem, model: Model, data: RunData, r_x, r_u, sigma_r) -> float:
    """sum_k l(xi_k, u_k) of (21a) + (22) for one run, in the batch simulator's operation order."""
    return float(np.sum(OrderedCost(problem, r_x, r_u).path(model, data.x, data.u, data.mu, data.Sigma, sigma_r)))


# ----------------------------------------------------------------------------- workers

@dataclasses.dataclass
class ControllerRecipe:
    """How a worker obtains its controller: a built C directory, the reference, or a factory."""

    backend: str
    problem: Problem                      # the problem the closed loop and the statistics use
    directory: str | None = None          # C backends: a `pacgen build` output, loaded per process
    factory: Callable | None = None       # tests: factory(problem) -> controller (runs in-process)

    def make(self):
        if self.factory is not None:
            return self.factory(self.problem)
        if self.directory is not None:
            from pacgen.controllers.cffi_loader import load_controller

            return load_controller(self.directory, problem=self.problem, backend=self.backend)
        from pacgen.controllers.reference import ReferenceController

        return ReferenceController(self.problem)


class Worker:
    """One process's controller, built or loaded once, and its loop.

    A C controller runs whole chunks in ``P_simulate`` unless ``batch`` is False (then ``CLoop``,
    run by run); any other controller runs through ``PythonLoop``.
    """

    def __init__(self, recipe: ControllerRecipe, steps: int, seed: int, keep: int, batch: bool = True):
        from pacgen.controllers.cffi_loader import CController

        self.problem, self.steps, self.seed, self.keep = recipe.problem, steps, seed, keep
        self.controller = recipe.make()
        is_c = isinstance(self.controller, CController)
        has_sim = is_c and has_simulator(self.controller.meta.get("real", "double"))
        self.batch = BatchLoop(self.problem, self.controller) if has_sim and batch else None
        self.loop = CLoop(self.problem, self.controller) if is_c else PythonLoop(self.problem, self.controller)
        self.model = Model(self.problem)
        self.prior = prior_problem(self.problem)
        self.roots = noise_roots(self.prior)
        p = self.problem
        self.r_x = getattr(self.controller, "r_x", p.r_x)
        self.r_u = getattr(self.controller, "r_u", p.r_u)
        self.sigma_r = None if self.model.sensing_uses_xe else self.model.sigma_ref(self.r_x, self.r_u, p.mu0)
        self.cost = OrderedCost(p, self.r_x, self.r_u)

    def run_chunk(self, start: int, stop: int) -> dict:
        """Runs start..stop-1: per-run flags, statuses, details, iterations and costs (and the
        trajectories of runs < keep), with this process's id and peak resident memory (kB). The
        campaign merges a chunk into its tally and drops it (``run``)."""
        noises = [draw_noise(self.problem, self.steps, self.seed, i, self.prior, self.roots)
                  for i in range(start, stop)]
        out = self._batch_chunk(start, noises) if self.batch is not None else self._loop_chunk(start, noises)
        stage = out.pop("stage_cost")
        return {"start": start, "violated": out["violated"], "status": out["status"].astype(np.int8),
                "detail": out["detail"].astype(np.int8), "iterations": out["iterations"].astype(np.int32),
                "cost": np.sum(stage, axis=1),
                "solve_time_s": float(np.sum(out["solve_time_s"])), "kept": out["kept"],
                "deadline": deadline.count(out["solve_time_s"], self.problem.dt),
                "pid": os.getpid(), "maxrss_kb": peak_rss_kb()}

    def _batch_chunk(self, start: int, noises: list) -> dict:
        n = len(noises)
        trajectories = self.sigma_r is None or start < self.keep
        out = self.batch.run(np.array([z.xe0 for z in noises]), np.array([z.psi for z in noises]),
                             np.array([z.zeta for z in noises]), self.sigma_r, trajectories=trajectories)
        if self.sigma_r is None:  # Sigma^r at mu_k: the cost from the recorded trajectories
            out["stage_cost"] = np.array([self.cost.path(self.model, out["x"][j], out["u"][j], out["mu"][j],
                                                         out["Sigma"][j], None) for j in range(n)])
        out["kept"] = {start + j: {"x": out["x"][j], "xe": out["xe"][j], "u": out["u"][j]}
                       for j in range(n) if start + j < self.keep}
        return out

    def _loop_chunk(self, start: int, noises: list) -> dict:
        p, steps, n = self.problem, self.steps, len(noises)
        out = {"violated": np.empty((n, steps + 1, p.nc), bool), "stage_cost": np.empty((n, steps)),
               **{k: np.empty((n, steps), int) for k in ("status", "detail", "iterations")},
               "solve_time_s": np.empty((n, steps)), "kept": {}}
        for j, noise in enumerate(noises):
            data = self.loop.run(noise, steps)
            out["violated"][j] = violation_flags(p, data.x, data.xe)
            out["stage_cost"][j] = self.cost.path(self.model, data.x, data.u, data.mu, data.Sigma, self.sigma_r)
            for key in ("status", "detail", "iterations", "solve_time_s"):
                out[key][j] = getattr(data, key)
            if start + j < self.keep:
                out["kept"][start + j] = {"x": data.x, "xe": data.xe, "u": data.u}
        return out


@dataclasses.dataclass
class WorkerFactory:
    """A picklable ``make_worker(directory=None)``: the campaign's Worker, in whichever process runs it;
    ``directory`` replaces the recipe's build directory (a library unpacked on a Dask worker)."""

    recipe: ControllerRecipe
    steps: int
    seed: int
    keep: int
    batch: bool = True

    def __call__(self, directory: str | None = None) -> Worker:
        recipe = self.recipe if directory is None else dataclasses.replace(self.recipe, directory=directory)
        return Worker(recipe, self.steps, self.seed, self.keep, self.batch)


def _chunks(runs: int, ranges: list | None = None) -> list:
    """The chunks of ``ranges`` (default: all runs) on one grid of ``runs`` alone: chunk j is runs
    j size .. (j + 1) size - 1 whatever the engine, the workers or the runs already done, so the
    cost's moments combine over the same chunks in the same order (the same bits) in every case."""
    size = max(1, min(CHUNK_MAX, -(-runs // CHUNKS)))
    ranges = [(0, runs)] if ranges is None else ranges
    return [(max(a, s), min(b, s + size)) for a, b in ranges for s in range(a - a % size, b, size)]


def peak_rss_kb() -> int:
    """This process's peak resident set size in kB (``getrusage``; 0 where there is none)."""
    try:
        import resource
    except ImportError:  # not Unix
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


class Interrupted(PacgenError):
    """Ctrl-C or SIGTERM stopped a campaign with a resume file: what was done is in the file."""

    exit_code = 130

    def __init__(self, done: int, runs: int, path):
        self.done, self.runs, self.path = done, runs, path
        super().__init__(f"interrupted after {done:,} of {runs:,} runs; they are kept in {path}: the same "
                         "command continues with the runs not done yet")


@contextlib.contextmanager
def stop_signals(stop: dict):
    """Ctrl-C (SIGINT) and SIGTERM while a campaign with a resume file runs: the first asks it to
    stop when the next chunk arrives (``stop["signals"]`` counts them; nothing is raised inside a
    solve, where a solver could take it for a failed solve), a second one stops it at once. Only
    in the main thread, where Python delivers signals."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        stop["signals"] += 1
        if stop["signals"] > 1:
            raise KeyboardInterrupt(f"signal {signum}")

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _library_blob(directory: str | None) -> bytes | None:
    """The shared library and problem.json of a build directory, packed for Dask workers."""
    if directory is None:
        return None
    import json

    from pacgen.analysis.dask_engine import pack_directory

    prefix = json.loads((Path(directory) / "problem.json").read_text())["prefix"]
    return pack_directory(directory, [f"lib{prefix}.so", "problem.json"])


def _execute(factory: WorkerFactory, chunks: list, jobs: int, scheduler: str | None, on_part: Callable,
             on_start: Callable, on_client: Callable | None) -> int:
    """Run the chunks on the chosen engine; returns the number of workers that ran them."""
    if scheduler is not None:
        from pacgen.analysis.dask_engine import run_on_dask

        blob = _library_blob(factory.recipe.directory)
        return run_on_dask(factory, blob, chunks, on_part, on_start, scheduler, on_client)
    if jobs == 1:
        return engines.run_in_process(factory, chunks, on_part, on_start)
    return engines.run_in_pool(factory, chunks, on_part, on_start, jobs)


def run(problem: Problem, backend: str = "nlp", runs: int = 1000, steps: int | None = None,
        jobs: int | None = None, seed: int | None = None, directory: str | Path | None = None,
        factory: Callable | None = None, keep: int = 100, progress: bool = False,
        check_problem: Problem | None = None, scheduler: str | None = None, batch: bool = True,
        on_client: Callable | None = None, resume: str | Path | None = None,
        on_chunk: Callable | None = None, options: dict | None = None,
        max_fallback: float | None = None) -> Summary:
    """R independent closed loops of one controller, in chunks over ``jobs`` processes or a Dask cluster.

    Each finished chunk is merged into a ``statistics.Tally`` as it arrives and dropped: what a
    campaign keeps is the tally (per-cell counts, status counts, the runs' packed violation
    records) and the trajectories of the ``keep`` runs of the fan plot.

    Parameters
    ----------
    problem : Problem
    backend : str
        "reference" uses the IPOPT reference; "nlp"/"rti" build the C controller once into a
        temporary directory (or use the given ``directory``) and every worker loads it.
    options : dict, optional
        The build options of the C controller (``backends.build``; its variant names the
        campaign: ``Summary.label``).
    max_fallback : float, optional
        The largest share of steps that may fall back before the campaign fails
        (``Summary.max_fallback``); None: the fallback share is reported, not checked.
    runs, steps, seed : int
        Runs, steps per run (default ``simulation.steps``) and master seed (default ``simulation.seed``).
    jobs : int, optional
        Worker processes of the process pool (default: all cores); 1 runs here. Ignored with ``scheduler``.
    factory : callable, optional
        Tests: ``factory(problem)`` replaces the controller.
    keep : int
        Runs 0..keep-1 keep their trajectories (the fan plot).
    check_problem : Problem, optional
        The problem whose epsilon the rates are checked against (default ``problem``).
    scheduler : str, optional
        ``local:N`` (a LocalCluster of N workers on 127.0.0.1) or a Dask scheduler address.
    batch : bool
        C controllers: whole chunks in ``P_simulate`` (False: the step-by-step ``CLoop``).
    on_client : callable, optional
        Tests: called with the Dask client once the tasks are submitted.
    resume : path, optional
        The campaign's resume file (``pacgen.analysis.resume``): the runs it holds are not run
        again, and it is rewritten atomically as chunks finish and when the campaign stops.
    on_chunk : callable, optional
        ``on_chunk(part, tally)`` after each chunk is merged (``part``: its per-run arrays); a true
        return value stops the campaign as Ctrl-C does.

    Returns
    -------
    Summary
        With ``solve_time_s`` (all solves, measured in C), ``workers``, ``overhead_ratio`` =
        wall time / (solve time / workers) and ``peak_memory`` set on it; the wall time starts
        when the engine's workers have their controllers (the build and a cluster's start-up are
        not in it). A resumed campaign adds up the wall and solve times of its sessions.

    Raises
    ------
    Interrupted
        Ctrl-C, SIGTERM or ``on_chunk`` stopped a campaign with a ``resume`` file (saved).
    """
    if runs < 1:
        raise SpecError("--runs", "must be a positive integer")
    steps = problem.steps if steps is None else steps
    if steps < 1:
        raise SpecError("--steps", "must be a positive integer")
    seed = problem.seed if seed is None else seed
    jobs = default_jobs() if jobs is None else jobs
    if jobs < 1:
        raise SpecError("--jobs", "must be a positive integer")
    engines.check_scheduler(scheduler)
    jobs = min(jobs, runs)
    eps = (check_problem or problem).epsilon
    setting = resume_file.settings(problem, backend, runs, steps, seed, keep, eps, options)
    campaign = resume_file.load(resume, setting, steps, problem.nc) if resume is not None \
        else resume_file.Campaign(setting, Tally(steps, problem.nc))
    tally, fan = campaign.tally, campaign.fan
    todo = tally.missing(runs)
    session = {"solve_time_s": 0.0, "wall_s": 0.0, "workers": 0, "runs": 0, "id": uuid.uuid4().hex}
    peaks = {}            # process id -> peak resident memory (kB) of the workers that ran chunks
    clock = {"t0": time.perf_counter(), "saved": time.perf_counter(), "save_s": 0.0}

    def save(final: bool = False):  # the clock always; the file at most every few seconds, and at the end
        t = time.perf_counter()
        if not final and (resume is None or t - clock["saved"] < max(SAVE_EVERY_S, 20 * clock["save_s"])):
            return
        campaign.clock = _merged_clock(campaign.clock, session, t - clock["t0"] if todo else 0.0, peaks, final)
        if resume is not None:
            resume_file.save(resume, campaign)
        clock["saved"] = time.perf_counter()
        clock["save_s"] = clock["saved"] - t

    interrupted, stop = False, {"signals": 0}
    named = _variant(problem, backend, options, directory)
    if todo:
        with tempfile.TemporaryDirectory(prefix="pacgen-mc-") as tmp:
            if factory is None and backend != "reference" and directory is None:
                backends.get(backend)
                directory = backends.build(problem, backend, Path(tmp), options=options).directory
                named = _variant(problem, backend, options, directory)
            recipe = ControllerRecipe(backend, problem, str(directory) if directory else None, factory)
            make = WorkerFactory(recipe, steps, seed, keep, batch)
            bar = ProgressBar(runs, f"montecarlo {named[1]}", enabled=progress,
                              done=tally.runs)

            def on_start():  # the engine's workers are up: the campaign's wall time starts here
                clock["t0"] = bar.t0 = time.perf_counter()

            def on_part(part):  # merged into the tally; nothing else of the chunk's runs is kept
                if stop["signals"] > 1:   # a second signal may have hit a solve of this chunk
                    raise KeyboardInterrupt("signal")
                tally.add(part["start"], part["violated"], part["status"], part["detail"], part["cost"])
                fan.update(part["kept"])
                session["solve_time_s"] += part["solve_time_s"]
                session["deadline"] = deadline.merged([session.get("deadline"), part.get("deadline")], problem.dt)
                session["runs"] += len(part["cost"])
                peaks[part["pid"]] = max(peaks.get(part["pid"], 0), part["maxrss_kb"])
                bar.update(len(part["cost"]))
                save()
                if stop["signals"] or (on_chunk is not None and on_chunk(part, tally)):
                    raise KeyboardInterrupt("stopped")

            try:
                with stop_signals(stop) if resume is not None else contextlib.nullcontext():
                    session["workers"] = _execute(make, _chunks(runs, todo), jobs, scheduler, on_part,
                                                  on_start, on_client)
            except KeyboardInterrupt:
                if resume is None:
                    raise
                interrupted = True
    save(final=True)
    if interrupted:
        raise Interrupted(tally.runs, runs, resume)
    total = campaign.clock
    summary = tally.summary(eps, backend=backend, wall_s=total["wall_s"], seed=seed, jobs=session["workers"] or 1)
    summary.variant, summary.label = named
    summary.max_fallback = max_fallback
    summary.trajectories = {k: fan[k] for k in sorted(fan)}
    summary.solve_time_s = total["solve_time_s"]
    summary.workers = session["workers"] or (total["sessions"][-1]["workers"] if total["sessions"] else 1)
    summary.overhead_ratio = total["wall_s"] / total["busy_s"] if total["busy_s"] > 0 else float("nan")
    summary.sessions = total["sessions"]
    summary.deadline = deadline.merged([s.get("deadline") for s in total["sessions"]], problem.dt)
    summary.peak_memory = peak_memory(peaks, total)
    return summary


def _variant(problem: Problem, backend: str, options, directory) -> tuple:
    """(variant, label) of the campaign's controller: a given build directory's own, read from its
    library (which must have been built for ``problem`` as ``backend``, and as the variant
    ``options`` name when they name one), else the one ``options`` build.

    Raises
    ------
    BuildMismatchError
        The library in ``directory`` was built for another problem, backend or variant.
    SolverError
        ``directory`` is not a build output.
    """
    if directory is None or backend not in backends.REGISTRY:
        return backends.variant(backend, options), backends.label(backend, options)
    from pacgen.controllers.cffi_loader import load_controller

    key = backends.get(backend).variant_key
    asked = dict(getattr(options, "overrides", None) or options or {}).get(key)
    built = load_controller(directory, problem=problem, backend=backend,
                            variant=None if asked is None else backends.variant(backend, options))
    return built.variant, built.label


def _merged_clock(clock: dict, session: dict, wall: float, peaks: dict, final: bool) -> dict:
    """The campaign's clock with this session's wall and solve times so far (the session's entry
    replaced as it grows): sums over sessions, and busy_s = sum of solve time / workers. A session
    left ``open`` by another process was killed before its last write: its entry stays as it was."""
    sessions = [s for s in clock["sessions"] if s.get("id") != session["id"]]
    workers = max(1, session["workers"] or len(peaks) or 1)
    this = {"id": session["id"], "runs": session["runs"], "wall_s": wall, "solve_time_s": session["solve_time_s"], "workers": workers,
            "peak_main_kb": peak_rss_kb(), "peak_worker_kb": max(peaks.values(), default=0),
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "open": not final,
            "deadline": session.get("deadline")}
    if session["runs"] or not final:
        sessions.append(this)
    return {"wall_s": sum(s["wall_s"] for s in sessions),
            "solve_time_s": sum(s["solve_time_s"] for s in sessions),
            "busy_s": sum(s["solve_time_s"] / s["workers"] for s in sessions), "sessions": sessions}


def peak_memory(peaks: dict, clock: dict) -> dict:
    """Peak resident memory in MB: this process, each worker process of this session, and the
    largest of either over all sessions of the campaign."""
    mb = lambda kb: kb / 1024.0  # noqa: E731  (getrusage's ru_maxrss is in kB on Linux)
    main, own = peak_rss_kb(), os.getpid()
    workers = {pid: kb for pid, kb in peaks.items() if pid != own}
    sessions = clock.get("sessions", [])
    return {"main_mb": mb(main), "workers_mb": [mb(kb) for _, kb in sorted(workers.items())],
            "max_worker_mb": mb(max(workers.values(), default=0)),
            "campaign_max_main_mb": mb(max([main] + [s["peak_main_kb"] for s in sessions])),
            "campaign_max_worker_mb": mb(max([max(workers.values(), default=0)]
                                             + [s["peak_worker_kb"] for s in sessions]))}


# ----------------------------------------------------------------------------- reporting


