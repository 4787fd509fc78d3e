"""The identity of a problem as a controller sees it: the digest every build records.

A build writes the digest of its problem and the name of its variant (``nlp (stage)``) into
problem.json and into the library itself (``<prefix>_problem_digest()``, ``<prefix>_variant()``),
so that a library cannot be used with another problem or backend by mistake: the loader compares
them (``pacgen.controllers.cffi_loader.CController.check``).

The digest covers what the controller computes with: every field of the problem except its name
(which only names the files), the sampling time dt (which only the deadline counts read) and the
closed-loop scenario of ``[simulation]`` (x0, mu0, Sigma0, xe, steps, seed), which the analyses vary
run by run and the controller never reads. A Python callable
for C^e or D^e enters by its name only (``Problem.to_dict``).
"""

from __future__ import annotations

import hashlib
import json

SCENARIO = ("name", "dt", "x0", "mu0", "Sigma0", "xe", "steps", "seed")   # not part of the digest
SHOWN = 12   # hex digits of a digest in messages


def controller_fields(data: dict) -> dict:
    """The fields of ``data`` (``Problem.to_dict()``, or problem.json's "problem") the digest covers."""
    return {k: v for k, v in data.items() if k not in SCENARIO}


def digest_of(data: dict) -> str:
    """The hex SHA-256 of ``controller_fields(data)`` in canonical JSON."""
    text = json.dumps(controller_fields(data), sort_keys=True, default=float, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def digest(problem) -> str:
    """The digest of ``problem`` (a ``Problem``): equal for two problems exactly when a controller
    built for one computes the same as one built for the other."""
    return digest_of(problem.to_dict())


def differences(recorded: dict, problem) -> list:
    """The names of the fields in which ``problem`` differs from ``recorded`` (problem.json's
    "problem"), in the order of the problem's fields."""
    mine = controller_fields(json.loads(json.dumps(problem.to_dict(), default=float)))
    theirs = controller_fields(recorded)
    return [k for k in mine if mine.get(k) != theirs.get(k)] + sorted(set(theirs) - set(mine))
