"""Exceptions that the CLI turns into a message and an exit code (2: bad input, 1: solver failure)."""


class PacgenError(Exception):
    """Base class: every error pacgen raises on purpose."""

    exit_code = 1


class SpecError(PacgenError, ValueError):
    """A problem specification is invalid; ``field`` names the offending entry."""

    exit_code = 2

    def __init__(self, field: str, reason: str):
        self.field, self.reason = field, reason
        super().__init__(f"{field}: {reason}")


class DesignError(PacgenError):
    """No stabilizing design (Corollary 3) exists for the problem; the message says why."""

    exit_code = 2


class SolverError(PacgenError):
    """A solver or compiler failed where a result was required."""

    exit_code = 1


class BuildMismatchError(PacgenError, ValueError):
    """A compiled controller is used with a problem, backend or variant other than the one it was
    built for (or its folder mixes two builds); the message names both."""

    exit_code = 2


class StatusError(PacgenError):
    """A controller call returned a negative status (``SolveResult.check()``, or a controller made with
    ``raise_on_status=True``): ``status`` is the code, ``result`` what the call returned (a ``SolveResult``
    of ``solve`` still carries the safe fallback input)."""

    exit_code = 1

    def __init__(self, what: str, status: int, message: str, result: object = None) -> None:
        self.status, self.result = status, result
        super().__init__(f"{what} returned status {status}: {message}")
