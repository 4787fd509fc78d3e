"""The resume file of a Monte Carlo campaign (``pacgen montecarlo --resume FILE``).

One ``.npz`` holds what a campaign keeps (``statistics.Tally.state``: per-cell counts, status and
detail counts, the chunks' cost moments and the runs' packed violation records), the fan plot's
few trajectories, the campaign's clock (wall and solve time of every session) and the settings
that decide the numbers: a file written by another campaign is refused, naming what differs,
because merging counts of two different campaigns would give a number that belongs to neither.

The arrays are deflated (``numpy.savez_compressed``): the packed records are mostly zero bits (a cell
is violated in a few per cent of the runs), so the file is a fraction of their 11 bytes a run at
K = 40, nc = 2 and a long campaign's file can be committed as it grows. It is rewritten atomically (a temporary file in the same folder, flushed to disk, then renamed
over the old one), so a campaign killed at any moment leaves either the previous or the new state,
never a torn one. Run i always draws from ``run_seed(seed, i)``, so the runs still missing can be
run later, by any engine and in any chunks, and give what an uninterrupted campaign gives.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from pacgen.analysis.statistics import Tally
from pacgen.backends.cache import controller_digest
from pacgen.errors import SpecError
from pacgen.version import __version__

FORMAT = 2
FAN_KEYS = ("x", "xe", "u")


def problem_digest(problem) -> str:
    """SHA-256 of the problem's canonical form (``Problem.to_dict``): every number of the spec."""
    text = json.dumps(problem.to_dict(), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def settings(problem, backend: str, runs: int, steps: int, seed: int, keep: int, epsilon, options=None) -> dict:
    """What must be the same for two sessions to be one campaign, in the order a mismatch is named
    (``options``: the controller's build options, which pick its variant)."""
    return {"spec": problem.name, "backend": backend, "options": dict(sorted(dict(options or {}).items())),
            "runs": int(runs), "steps": int(steps), "seed": int(seed),
            "tightening": problem.options["tightening"], "terminal_set": bool(problem.options["terminal_set"]),
            "fan": int(keep), "epsilon": [float(e) for e in np.ravel(epsilon)],
            "problem": problem_digest(problem), "pacgen": __version__, "solvers": controller_digest(),
            "format": FORMAT}


OPTION = {"spec": "SPEC", "backend": "--backend", "options": "the build options (--solver, --qp, --budget, ...)",
          "runs": "--runs", "steps": "--steps", "seed": "--seed",
          "tightening": "--tightening", "terminal_set": "--no-terminal-set", "fan": "--fan",
          "epsilon": "chance_constraints.*.epsilon", "problem": "the spec's numbers (SHA-256 of the problem)",
          "pacgen": "the pacgen version", "solvers": "the solver code", "format": "the file format"}


def other_code(path, theirs, ours) -> str:
    """Why a file of other solver code is refused (``controller_digest`` there and here)."""
    there = "not recorded" if not theirs else f"{str(theirs)[:12]}..."
    return (f"{path} was written by other solver code (SHA-256 of pacgen's controller code {there} there, "
            f"{str(ours)[:12]}... now): its figures would mix two versions of the solvers; start another FILE")


class Campaign:
    """The saved state of one campaign: its tally, fan trajectories and clock."""

    def __init__(self, setting: dict, tally: Tally, fan: dict | None = None, clock: dict | None = None):
        self.settings, self.tally = setting, tally
        self.fan = fan or {}
        self.clock = clock or {"wall_s": 0.0, "solve_time_s": 0.0, "busy_s": 0.0, "sessions": []}


def read(path) -> Campaign:
    """The campaign saved in ``path``, whatever its settings (``Campaign.settings`` has them).

    Raises
    ------
    SpecError
        (``--resume``) when the file is not a resume file.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        saved = json.loads(str(arrays.pop("settings")))
        clock = json.loads(str(arrays.pop("clock")))
        index = arrays.pop("fan_index")
        fans = {k: arrays.pop(f"fan_{k}") for k in FAN_KEYS}
        tally = Tally.from_state(arrays)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise SpecError("--resume", f"{path}: not a `pacgen montecarlo --resume` file ({exc})") from None
    fan = {int(i): {k: fans[k][j] for k in FAN_KEYS} for j, i in enumerate(index.tolist())}
    return Campaign(saved, tally, fan, clock)


def load(path, setting: dict, steps: int, nc: int) -> Campaign:
    """The campaign saved in ``path``, or a new one when there is no such file.

    Raises
    ------
    SpecError
        (``--resume``) when the file is not a resume file, or names what differs when it was
        written with other settings.
    """
    path = Path(path)
    if not path.exists():
        return Campaign(setting, Tally(steps, nc))
    campaign = read(path)
    for key, value in setting.items():
        if key == "solvers" and campaign.settings.get(key) != value:
            raise SpecError("--resume", other_code(path, campaign.settings.get(key), value))
        if campaign.settings.get(key) != value:
            raise SpecError("--resume", f"{path} belongs to another campaign: {OPTION.get(key, key)} was "
                            f"{campaign.settings.get(key)!r} there and is {value!r} now (use the same settings, "
                            "or another FILE)")
    return campaign


def save(path, campaign: Campaign) -> None:
    """Write ``campaign`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    fan = [campaign.fan[i] for i in sorted(campaign.fan)]
    arrays = dict(campaign.tally.state())
    arrays["settings"] = np.array(json.dumps(campaign.settings))
    arrays["clock"] = np.array(json.dumps(campaign.clock))
    arrays["fan_index"] = np.array(sorted(campaign.fan), np.int64)
    for k in FAN_KEYS:
        arrays[f"fan_{k}"] = np.array([f[k] for f in fan]) if fan else np.zeros(0)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)          # the permissions of any new file, not mkstemp's 0600
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
