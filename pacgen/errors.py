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
