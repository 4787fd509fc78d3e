"""What a build returns, and the C symbol prefix of a build: all that a build served from the
cache needs, without the code generators (CasADi) or the design (scipy)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pacgen.errors import SpecError
from pacgen.problem.spec import NAME_RE, Problem


@dataclasses.dataclass
class BuildResult:
    directory: Path
    prefix: str
    files: list
    compile_time_s: float
    library_bytes: int
    workspace_bytes: int
    target: str = "host"
    footprint: dict | None = None   # cross targets: pacgen.backends.targets.Footprint as a dict
    cached: bool = False            # copied from the build cache (compile_time_s: the original build's)
    cache_key: str | None = None    # its entry in the build cache (None: no cache)
    certificate: dict | None = None  # the design certificate's outcome kept with the entry (cache.annotate)

    def __repr__(self) -> str:
        return (f"BuildResult('{self.directory}', prefix={self.prefix!r}, {len(self.files)} files, "
                f"library {self.library_bytes} B, workspace {self.workspace_bytes} B, "
                + ("from the cache)" if self.cached else f"compiled in {self.compile_time_s:.2f} s)"))


def default_prefix(problem: Problem, backend: str) -> str:
    return f"{problem.name}_{backend}"


def check_prefix(prefix: str) -> str:
    if not NAME_RE.match(prefix):
        raise SpecError("--name", f"{prefix!r} is not a C identifier prefix: use [a-z][a-z0-9_]*")
    return prefix
