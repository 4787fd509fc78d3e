"""Deadline misses: the steps whose solve took longer than the sampling time ``dt`` of the spec.

A controller that runs once per sampling time must return its input within dt; a slower solve
is a missed deadline on the machine that timed it (the host here, not a target board). Without
``dt`` in the spec there is no deadline and every function here says nothing (None).
"""

from __future__ import annotations

import numpy as np


def count(times_s, dt: float | None) -> dict | None:
    """``{"dt_s", "misses", "solves", "worst_s"}`` over the solve times ``times_s`` (seconds, any
    shape; NaN entries are solves that were not timed and do not count), None without ``dt``."""
    if dt is None:
        return None
    t = np.asarray(times_s, float).ravel()
    t = t[np.isfinite(t)]
    return {"dt_s": float(dt), "misses": int(np.count_nonzero(t > dt)), "solves": int(t.size),
            "worst_s": float(t.max()) if t.size else None}


def merged(parts, dt: float | None) -> dict | None:
    """The counts of several ``count`` results (chunks or sessions of one campaign) as one."""
    parts = [p for p in parts if p]
    if dt is None:
        return None
    worst = [p["worst_s"] for p in parts if p.get("worst_s") is not None]
    return {"dt_s": float(dt), "misses": sum(p["misses"] for p in parts), "solves": sum(p["solves"] for p in parts),
            "worst_s": max(worst) if worst else None}


def line(d: dict | None, what: str = "solves") -> str | None:
    """One sentence for a text report (None without a deadline)."""
    if not d:
        return None
    worst = "" if d["worst_s"] is None else f"; slowest {1e3 * d['worst_s']:.3g} ms"
    share = f" ({100.0 * d['misses'] / d['solves']:.2g}%)" if d["solves"] else ""
    return (f"deadline misses (solve slower than dt = {1e3 * d['dt_s']:.4g} ms, on this host): "
            f"{d['misses']:,} of {d['solves']:,} {what}{share}{worst}")
