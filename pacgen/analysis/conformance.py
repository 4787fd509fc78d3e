"""The conformance campaign: every backend against the IPOPT reference on the random problem family.

For each problem of ``pacgen.family`` (seeds from ``seed`` on; a draw is kept when its design
exists and IPOPT solves step 0, and every discarded draw is counted with its reason) the
tight-IPOPT reference closed loop is run once (``validate.reference_runs``); each backend is then
built, replays the reference's states step by step and runs its own closed loop from the same
noise (``validate.validate_backend``). The campaign counts, per backend:

- the steps where IPOPT solved and the backend fell back (the criterion that must be zero for nlp);
- the steps where both solved and agree within the backend's ``du_tolerance``;
- the 99th percentile of |du| over the steps both solved;
- the 95th percentile over problems of the closed-loop cost increase of the backend's own loop;
- the problems whose ``validate`` passes;

and keeps the worst steps with their reason and the two commands that reproduce each.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import multiprocessing
import pickle
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from pacgen import backends, family
from pacgen.analysis import candidates, engines
from pacgen.analysis.progress import ProgressBar
from pacgen.analysis.resume import other_code, problem_digest
from pacgen.backends import cache as build_cache
from pacgen.backends.cache import controller_digest
from pacgen.controllers import status as st
from pacgen.errors import PacgenError, SpecError
from pacgen.version import __version__

WORST = 10   # failure records kept per backend


@dataclasses.dataclass
class BackendOutcome:
    """One backend on one problem."""

    backend: str
    seed: int
    steps: int
    reference_solved: int
    fallback_where_reference_solved: int
    both_solved: int
    agree: int
    du_both_solved: list           # |du| at the steps both solved
    cost_increase: float
    passed: bool
    failures: list                 # dicts {seed, step, status, reason, abs_du}
    tolerance_du: float
    error: str = ""                # build/load failure (the problem then counts as failed)
    why: str = ""                  # what made ``validate`` fail, when it did
    details: dict = dataclasses.field(default_factory=dict)   # replayed fallback steps by detail name
    variant: str = ""              # the build's variant and its name in tables (``backends.label``)
    label: str = ""


@dataclasses.dataclass
class ProblemOutcome:
    seed: int
    discarded: str | None          # reason, or None when kept
    backends: list = dataclasses.field(default_factory=list)


def campaign_reference(problem, steps: int, cache=None):
    """IPOPT's closed loop of a campaign problem (``validate.reference_runs``, one run), computed
    once per problem, step count and solver code where a build cache folder is given: kept there
    as an entry of its own (``pacgen.backends.cache``: trimmed and cleared with the builds), so that
    a campaign's other variants and a rerun of the same code take it from there. An entry that
    does not load is computed again."""
    from pacgen.analysis.validate import RETRY_IPOPT, TIGHT_IPOPT, reference_runs

    if cache is None:
        return reference_runs(problem, steps, 1)
    key = {"reference": problem_digest(problem), "steps": int(steps), "runs": 1, "solvers": controller_digest(),
           "ipopt": TIGHT_IPOPT, "retry": RETRY_IPOPT}
    digest = "reference-" + hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    folder = build_cache.check_dir(cache)
    with tempfile.TemporaryDirectory(prefix="pacgen-ref-") as tmp:
        out = Path(tmp) / "reference"
        if build_cache.fetch(folder, digest, out) is not None:
            try:
                return pickle.loads((out / "runs.pickle").read_bytes())
            except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError):
                pass
        runs = reference_runs(problem, steps, 1)
        out.mkdir(parents=True, exist_ok=True)
        (out / "runs.pickle").write_bytes(pickle.dumps(runs))
        build_cache.store(folder, digest, out, {"reference": problem.name, "steps": int(steps)})
    return runs


def check_problem(seed: int, steps: int, names: tuple, build_timeout: float | None = None,
                  scale: str = "full", cache=None, options: dict | None = None) -> ProblemOutcome:
    """Draw problem ``seed``, run the reference closed loop and every backend of ``names`` on it,
    each built with its ``options[name]`` (``backends.build``; default options where none)."""
    problem, reason = family.keep(seed, scale)
    if problem is None:
        return ProblemOutcome(seed, reason)
    runs = campaign_reference(problem, steps, cache)
    out = ProblemOutcome(seed, None)
    with tempfile.TemporaryDirectory(prefix=f"pacgen-conf-{seed}-") as tmp:
        for name in names:
            out.backends.append(_check_backend(problem, seed, name, runs, Path(tmp), build_timeout, cache,
                                               (options or {}).get(name)))
    return out


def _check_backend(problem, seed: int, name: str, runs, tmp: Path, build_timeout: float | None,
                   cache=None, options: dict | None = None) -> BackendOutcome:
    from pacgen.analysis.validate import validate_backend
    from pacgen.controllers.cffi_loader import load_controller

    steps = sum(ref.u.shape[0] for _, ref in runs)
    ref_solved = sum(int(np.sum(ref.status >= 0)) for _, ref in runs)
    named = {"variant": backends.variant(name, options), "label": backends.label(name, options)}
    try:
        built = backends.build(problem, name, tmp, compile_timeout=build_timeout, cache=cache, options=options)
        report = validate_backend(problem, load_controller(built.directory), runs)
    except PacgenError as exc:
        return BackendOutcome(name, seed, steps, ref_solved, ref_solved, 0, 0, [], float("nan"), False,
                              [{"seed": seed, "step": -1, "status": None, "reason": f"build: {exc}",
                                "abs_du": None}], backends.get(name).du_tolerance, error=str(exc), **named)
    tol = report.extra["tolerance_du"]
    du_checked = report.extra.get("du_checked", True)   # rti: per-step |du| only with >= 20 QPs per step
    fallback = both = agree = 0
    du_both, failures = [], []
    for r in report.replay:
        if r.reference_status >= 0 and r.status < 0:
            fallback += 1
        if r.reference_status >= 0 and r.status >= 0:
            both += 1
            du_both.append(r.abs_du)
            agree += r.abs_du <= tol
        counts = r.judgement in ("", candidates.C_WORSE)   # a step where the C's plan is as good on (8) does not
        if (r.reference_status >= 0 and r.status < 0) or (du_checked and counts and r.status >= 0 and r.abs_du > tol):
            failures.append({"seed": seed, "step": r.step, "status": r.status,
                             "reason": r.reason or f"|du| = {r.abs_du:.3g} > {tol:g}", "abs_du": r.abs_du})
    return BackendOutcome(name, seed, steps, ref_solved, fallback, both, agree, du_both,
                          max(report.cost_increase), bool(report.passed), failures, tol,
                          why="" if report.passed else validate_failure(report),
                          details=dict(Counter(r.detail for r in report.replay if r.status < 0)), **named)


def validate_failure(report) -> str:
    """Which rules of ``validate`` a failed report broke, in words (its failed criteria)."""
    failed = [c["text"] + (f" (statuses {st.counts_text(report.statuses)})"
                           if c["name"] == "fallback_where_reference_solved" else "")
              for c in report.extra.get("criteria", []) if not c["passed"]]
    return "; ".join(failed) or "unknown"


def _worker(task):
    seed, steps, names, build_timeout, scale, cache, options = task
    try:
        return check_problem(seed, steps, names, build_timeout, scale, cache, options)
    except PacgenError as exc:
        return ProblemOutcome(seed, f"error: {type(exc).__name__}")


def _kept_outcomes(count: int, seed: int, steps: int, names: tuple, jobs: int, bar: ProgressBar,
                   build_timeout: float | None, scale: str, log: Path | None = None, cache=None,
                   scheduler: str | None = None, done: dict | None = None, options: dict | None = None):
    """The first ``count`` kept problems from ``seed`` on, in seed order, and every discarded draw;
    each outcome is appended to ``log`` (JSON lines) as soon as it is known. Seeds in ``done``
    (outcomes of a resumed log) are taken from there, not run again."""
    kept, discarded, next_seed = [], [], seed
    done = done or {}
    ctx = multiprocessing.get_context("spawn") if jobs > 1 and scheduler is None else None
    pool = ctx.Pool(jobs) if ctx else None
    dask = contextlib.ExitStack()
    if scheduler is not None:
        from pacgen.analysis import dask_engine

        task_map = dask.enter_context(dask_engine.task_map(scheduler))
    try:
        while len(kept) < count:
            batch = list(range(next_seed, next_seed + max(jobs, count - len(kept))))
            next_seed = batch[-1] + 1
            tasks = [(s, steps, names, build_timeout, scale, cache, options) for s in batch if s not in done]
            results = task_map(_worker, tasks) if scheduler is not None else \
                pool.imap_unordered(_worker, tasks) if pool else map(_worker, tasks)
            arrived = [done[s] for s in batch if s in done]
            for res in arrived:
                if res.discarded is None and bar.done < count:
                    bar.update(1)
            for res in results:
                arrived.append(res)
                if log is not None:
                    with open(log, "a") as f:
                        f.write(json.dumps(dataclasses.asdict(res)) + "\n")
                if res.discarded is None and bar.done < count:
                    bar.update(1)
            for res in sorted(arrived, key=lambda r: r.seed):   # the first kept seeds, whatever the order
                if res.discarded is not None:
                    discarded.append(res)
                elif len(kept) < count:
                    kept.append(res)
            if next_seed - seed > 20 * count + 100:
                raise SpecError("--problems", f"only {len(kept)} of {next_seed - seed} draws were kept; "
                                "discard reasons: " + ", ".join(f"{n} x {reason}" for reason, n in
                                                                sorted(Counter(d.discarded for d in discarded).items())))
    finally:
        if pool:
            pool.terminate()
        dask.close()
    last = kept[-1].seed if kept else seed - 1
    return kept, [d for d in discarded if d.seed < last]


def read_log(path: str | Path) -> tuple:
    """The kept and the discarded outcomes of a ``--log`` file (also of a campaign that was stopped).

    Returns
    -------
    tuple
        ``(kept, discarded)``: lists of ProblemOutcome in seed order.
    """
    kept, discarded = [], []
    for line in Path(path).read_text().splitlines():
        row = json.loads(line)
        if "campaign" in row:
            continue
        out = ProblemOutcome(row["seed"], row["discarded"], [BackendOutcome(**b) for b in row["backends"]])
        (discarded if out.discarded is not None else kept).append(out)
    return sorted(kept, key=lambda o: o.seed), sorted(discarded, key=lambda o: o.seed)


def log_settings(path: str | Path) -> dict | None:
    """The settings line a campaign writes first into its ``--log`` (None for a log without one)."""
    with open(path) as f:
        first = f.readline()
    row = json.loads(first) if first.strip() else {}
    return row.get("campaign")


def _open_log(log: Path, settings: dict, resume: bool) -> dict:
    """Start ``log`` with the campaign's settings, or with ``resume`` check that the log there was
    written by the same campaign and return its outcomes by seed. A log that exists is never
    appended to by another campaign: without ``resume`` that is an error, not a mixed file."""
    exists = log.is_file() and log.stat().st_size > 0
    if not exists:
        with open(log, "a") as f:
            f.write(json.dumps({"campaign": settings}) + "\n")
        return {}
    if not resume:
        raise SpecError("--log", f"'{log}' already holds a campaign: give --resume to continue it, or another file")
    try:
        theirs = log_settings(log)
        kept, discarded = read_log(log)
    except (ValueError, KeyError, TypeError) as exc:
        raise SpecError("--resume", f"'{log}' is not a conformance log ({exc})") from None
    if theirs is None:
        raise SpecError("--resume", f"'{log}' has no campaign settings line (written by an older pacgen)")
    for key, value in settings.items():
        if key == "solvers" and theirs.get(key) != value:
            raise SpecError("--resume", other_code(f"'{log}'", theirs.get(key), value))
        if theirs.get(key) != value:
            raise SpecError("--resume", f"'{log}' was written with {key} = {theirs.get(key)!r}, this run has {value!r}")
    return {o.seed: o for o in kept + discarded}


def summary(kept: list, discarded: list, seed: int, steps: int, names, scale: str, build_timeout, wall_s,
            options: dict | None = None) -> dict:
    """The campaign's ``--json`` object from its outcomes."""
    return {
        "problems": len(kept),
        "first_seed": seed,
        "scale": scale,
        "seeds": [o.seed for o in kept],
        "steps": steps,
        "build_timeout_s": build_timeout,
        "discarded": len(discarded),
        "discard_reasons": dict(sorted(Counter(d.discarded for d in discarded).items())),
        "backends": [summarize_backend(n, kept, (options or {}).get(n)) for n in names],
        "wall_s": wall_s,
    }


def summarize_backend(name: str, outcomes: list, options: dict | None = None) -> dict:
    """The campaign's figures for one backend, built with ``options``, over all kept problems (the
    ``--json`` schema); its variant is the one its outcomes recorded (a log read back names its own)."""
    mine = [b for o in outcomes for b in o.backends if b.backend == name]
    du = np.concatenate([np.asarray(b.du_both_solved, float) for b in mine]) if mine else np.zeros(0)
    both = sum(b.both_solved for b in mine)
    agree = sum(b.agree for b in mine)
    costs = np.array([b.cost_increase for b in mine if np.isfinite(b.cost_increase)])
    failures = [f for b in mine for f in b.failures]
    failures.sort(key=lambda f: (f["status"] is None or f["status"] >= 0, -(f["abs_du"] or np.inf)))
    return {
        "backend": name,
        "variant": next((b.variant for b in mine if b.variant), backends.variant(name, options)),
        "label": next((b.label for b in mine if b.label), backends.label(name, options)),
        "options": dict(options or {}),
        "steps": sum(b.steps for b in mine),
        "steps_reference_solved": sum(b.reference_solved for b in mine),
        "fallback_where_reference_solved": sum(b.fallback_where_reference_solved for b in mine),
        "agree_steps": agree,
        "agree_fraction": agree / both if both else float("nan"),
        "tolerance_du": mine[0].tolerance_du if mine else backends.get(name).du_tolerance,
        "max_abs_du_p99": float(np.percentile(du, 99)) if du.size else float("nan"),
        "cost_increase_p95": float(np.percentile(costs, 95)) if costs.size else float("nan"),
        "problems_passed": sum(b.passed for b in mine),
        "fallback_details": dict(sorted(sum((Counter(b.details) for b in mine), Counter()).items())),
        "problems_failed": [{"seed": b.seed, "why": b.error or b.why} for b in mine if not b.passed],
        "worst": failures[:WORST],
    }


def run(count: int, seed: int = 0, steps: int = 40, names=backends.NAMES, jobs: int = 1,
        progress: bool = False, build_timeout: float | None = None, scale: str = "full",
        log: str | Path | None = None, cache=None, scheduler: str | None = None, resume: bool = False,
        options: dict | None = None) -> dict:
    """The conformance campaign over ``count`` kept problems of the family.

    Parameters
    ----------
    count : int
        Kept problems (draws are taken from ``seed`` on until this many are kept).
    seed : int
        First seed of the family.
    steps : int
        Closed-loop steps per problem.
    names : sequence of str
        Backends of the registry to check.
    jobs : int
        Worker processes (one problem per task).
    progress : bool
        Draw a progress bar over problems on stderr.
    build_timeout : float, optional
        Seconds the compiler may take per controller; a longer build fails that problem with the
        reason "build: ... took longer than".
    scale : {"full", "small", "mid"}
        The family's size class (``pacgen.family.SCALES``).
    log : path-like, optional
        Append each problem's outcome to this file (JSON lines) as it arrives, so a long campaign
        that is stopped keeps what it measured; its first line holds the campaign's settings.
    resume : bool
        Continue the campaign of ``log``: its outcomes are kept and only the seeds it lacks are
        run (the settings must be the log's: seed, steps, scale, backends, build timeout).
    cache : path-like, optional
        The build cache folder (``pacgen.backends.cache``); None builds every controller anew.
    options : dict, optional
        Backend name -> its build options (``backends.build``; the variant each backend is
        checked in, named in every record: ``label``); a backend not in it is built with its defaults.
    scheduler : str, optional
        Run the problems as tasks of a Dask cluster instead of ``jobs`` processes: ``local:N``
        (N worker processes here) or a scheduler address (``tcp://host:8786``), as
        ``pacgen montecarlo --scheduler``. The results are the same as with ``jobs``.

    Returns
    -------
    dict
        ``{"problems", "first_seed", "steps", "discarded", "discard_reasons", "backends", "wall_s"}``.

    Raises
    ------
    SpecError
        For a count, seed, steps or jobs out of range, naming the option.
    """
    for option, value, low in (("--problems", count, 1), ("--seed", seed, 0), ("--steps", steps, 1),
                               ("--jobs", jobs, 1)):
        if value < low:
            raise SpecError(option, f"must be >= {low}, got {value}")
    engines.check_scheduler(scheduler)
    if scheduler is not None and jobs > 1:
        raise SpecError("--jobs", "give --jobs or --scheduler, not both (the scheduler sets the workers)")
    family.check_scale(scale)
    if build_timeout is not None and not build_timeout > 0:
        raise SpecError("--build-timeout", f"must be a positive number of seconds, got {build_timeout}")
    names = tuple(backends.get(n).name for n in names)
    if resume and log is None:
        raise SpecError("--resume", "needs --log FILE: the campaign's log to continue")
    done = {}
    if log is not None:
        settings = {"first_seed": seed, "steps": steps, "scale": scale, "backends": list(names),
                    "build_timeout_s": build_timeout,
                    "variants": {n: backends.label(n, (options or {}).get(n)) for n in names},
                    "options": {n: dict(sorted(dict((options or {}).get(n) or {}).items())) for n in names},
                    "pacgen": __version__, "solvers": controller_digest()}
        done = _open_log(Path(log), settings, resume)
    t0 = time.perf_counter()
    bar = ProgressBar(count, "conformance", unit="problems", enabled=progress)
    kept, discarded = _kept_outcomes(count, seed, steps, names, jobs, bar, build_timeout, scale,
                                     Path(log) if log is not None else None, None if cache is None else str(cache),
                                     scheduler, done, options)
    return summary(kept, discarded, seed, steps, names, scale, build_timeout, time.perf_counter() - t0, options)


def reproduce(seed: int, backend: str, steps: int, scale: str = "full", options: dict | None = None) -> list:
    """The two commands that reproduce one problem's result for one backend built with ``options``."""
    name = family.spec_name(seed, scale)
    return [f"pacgen random-spec --seed {seed}{family.scale_flag(scale)} --out {name}.toml",
            f"pacgen validate {name}.toml --backend {backend}{backends.get(backend).flags(options)} --steps {steps}"]


def text_report(result: dict) -> str:
    """The campaign as text: one block per backend, its worst steps with the reproducing commands."""
    lines = [f"conformance: {result['problems']} {result['scale']} problems (seeds from {result['first_seed']}), "
             f"{result['steps']} steps each, {result['discarded']} draws discarded"
             + ("" if not result["discard_reasons"] else f": {result['discard_reasons']}")]
    for b in result["backends"]:
        lines.append(
            f"  {b.get('label', b['backend'])}: fallback where IPOPT solved {b['fallback_where_reference_solved']} of "
            f"{b['steps_reference_solved']} steps; |du| <= {b['tolerance_du']:g} on {b['agree_steps']} steps "
            f"({100 * b['agree_fraction']:.2f} % of those both solved), p99 |du| {b['max_abs_du_p99']:.2e}; "
            f"closed-loop cost {100 * b['cost_increase_p95']:+.2f} % (p95); validate passes on "
            f"{b['problems_passed']}/{result['problems']} problems"
            + ("" if not b["fallback_details"] else f"; fallbacks by reason {b['fallback_details']}"))
        for f in b["worst"]:
            du = "" if f["abs_du"] is None else f", |du| = {f['abs_du']:.3g}"
            lines.append(f"    seed {f['seed']} step {f['step']}: status {f['status']}{du}: {f['reason']}")
        for f in b["problems_failed"][:WORST]:
            lines.append(f"    seed {f['seed']} fails validate: {f['why']}")
            lines.append("      reproduce: " + " && ".join(reproduce(f["seed"], b["backend"], result["steps"], result["scale"],
                                                                   b.get("options"))))
    return "\n".join(lines)
