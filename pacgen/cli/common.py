"""What the sub-commands share: the SPEC argument, the backend choice and its options, output
paths checked before any work, progress and log output."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from pacgen import backends
from pacgen.analysis.progress import ProgressBar
from pacgen.errors import SpecError


def add_spec(parser) -> None:
    """The positional SPEC of every command that reads a problem."""
    parser.add_argument("spec", nargs="?", default="paper_input",
                        help="TOML file or built-in example name (default paper_input)")


def add_backend(parser, default: str, with_reference: bool = False, multiple: bool = False) -> None:
    """--backend with the choices of the backend registry (plus ``reference`` and ``all``)."""
    choices = list(backends.CONTROLLERS if with_reference else backends.NAMES) + ["all"]
    kwargs = {"nargs": "+"} if multiple else {}
    parser.add_argument("--backend", choices=choices, default=[default] if multiple else default,
                        help=f"controller(s): {', '.join(choices)} (default {default})", **kwargs)


def add_scale(parser) -> None:
    """``--scale``: a size class of the random family (``pacgen.family.SCALES``)."""
    from pacgen import family  # only the commands that draw problems load the family (scipy)

    parser.add_argument("--scale", choices=list(family.SCALES), default="full",
                        help="size class of the family (docs/problems.md; default full)")


def add_cache(parser) -> None:
    """``--cache DIR`` / ``--no-cache``: the build cache (``pacgen.backends.cache``)."""
    from pacgen.backends import cache

    add_output(parser, "--cache", "dir", metavar="DIR",
               help=f"build cache folder (default ${cache.ENV}, else {cache.default_dir_text()}; "
                    f"{cache.LIMIT_BYTES // 1024 ** 3} GiB at most, oldest entries removed first)")
    parser.add_argument("--no-cache", action="store_true", help="build without the cache")


def cache_dir(args):
    """The build cache folder of the command line (None: no cache)."""
    from pacgen.backends import cache

    if getattr(args, "no_cache", False):
        return None
    return getattr(args, "cache", None) or cache.default_dir()


def add_backend_options(parser, several: bool = False) -> None:
    """The build options of every backend (``--budget`` and ``Backend.cli_options``), defaults from
    the code: the one way a command that builds or runs a controller takes them (read them back with
    ``backend_options``, or ``backend_variants`` where ``several`` lets the flag of a backend's
    ``variant_key`` take several values, compared side by side).

    The variant flags take one or more values in every command, so that a second value is refused
    by ``backend_options`` naming the flag (exit 2) rather than taken for SPEC.
    """
    parser.add_argument("--budget", type=int, metavar="N", help="the solve budget of every P_solve: " + "; ".join(
        f"{b.name} ({v}), {b.budget_unit(v)} (default {b.budget(v)})"
        for b in backends.REGISTRY.values() for v in b.variants()) + "; P_set_budget changes it at run time")
    for b in backends.REGISTRY.values():
        for o in b.cli_options:
            default = b.default(o.key)
            variant = o.key == b.variant_key
            more = (" (several values: one variant each, side by side)" if several else
                    " (one value; `pacgen bench` compares several)") if variant else ""
            parser.add_argument(o.flag, type=o.type, metavar=o.metavar, nargs="+" if variant else None,
                                help=f"{b.name} backend: {o.help} (default "
                                     f"{default if isinstance(default, str) else format(default, 'g')}){more}")


def _given(backend: str, args) -> list:
    """(CliOption, value or list of values) of every build option of ``backend`` on the command line."""
    given = [(backends.CliOption("--budget", "budget", "N", ""), getattr(args, "budget", None))]
    given += [(o, getattr(args, o.dest, None)) for o in backends.get(backend).cli_options]
    return [(o, v) for o, v in given if v is not None]


def backend_options(backend: str, args) -> dict | None:
    """The build options of ``backend`` from the command line (None when none is given, or for the
    IPOPT reference, which takes none): the one check of every value.

    Raises
    ------
    SpecError
        Naming the flag of a value out of its range (``CliOption.check``), or a variant flag given
        several values in a command that runs one variant.
    """
    if backend not in backends.REGISTRY:
        return None
    out = {}
    for o, value in _given(backend, args):
        if isinstance(value, list):
            if len(value) > 1:
                raise SpecError(o.flag, f"takes one value here, got {' '.join(map(str, value))} (SPEC goes "
                                "before the options; `pacgen bench` compares several variants side by side)")
            value = value[0]
        out[o.key] = o.check(value)
    return out or None


def backend_variants(backend: str, args) -> list:
    """The build options of each variant of ``backend`` the command line asks for: one entry per
    value of its variant flag (``Backend.variant_key``), the other options shared; ``[None]`` when
    no option is given. The IPOPT reference has one, ``[None]``.

    Raises
    ------
    SpecError
        As ``backend_options``, and for a variant value given twice.
    """
    if backend not in backends.REGISTRY:
        return [None]
    key = backends.get(backend).variant_key
    shared, values = {}, [None]
    for o, value in _given(backend, args):
        if o.key == key and isinstance(value, list):
            if len(set(value)) < len(value):
                raise SpecError(o.flag, f"a value is given twice: {' '.join(value)}")
            values = [o.check(v) for v in value]
        else:
            shared[o.key] = o.check(value[0] if isinstance(value, list) else value)
    return [({**shared, key: v} if v is not None else shared) or None for v in values]


def selected_options(names, args, several: bool = False) -> dict:
    """Controller name -> its build options for the controllers ``names`` a command runs (the
    IPOPT reference included: it takes none), each value checked once (``backend_options``; with
    ``several``, ``backend_variants``: a list of the variants' options where a variant flag has
    several values). A flag of a backend the command does not run is refused, not ignored.

    Raises
    ------
    SpecError
        As ``backend_options``, or naming a flag that no controller of ``names`` takes.
    """
    runs = [n for n in names if n in backends.REGISTRY]
    for b in backends.REGISTRY.values():
        flags = [o.flag for o in b.cli_options if getattr(args, o.dest, None) is not None]
        if flags and b.name not in runs:
            raise SpecError(flags[0], f"is an option of the {b.name} backend, which this command does not run "
                            f"here (controllers: {', '.join(names) or 'none'})")
    if getattr(args, "budget", None) is not None and not runs:
        raise SpecError("--budget", f"the {', '.join(names)} controller has no solve budget to set")
    if several:
        return {n: (v if len(v := backend_variants(n, args)) > 1 else v[0]) for n in names}
    return {n: backend_options(n, args) for n in names}


def add_output(parser, flag: str, kind: str = "file", **kwargs) -> None:
    """An output path option (``kind`` "file" or "dir"), checked before the command does any work."""
    parser.add_argument(flag, **kwargs)
    outputs = parser.get_default("outputs") or ()
    parser.set_defaults(outputs=outputs + ((flag, flag.lstrip("-").replace("-", "_"), kind),))


def check_outputs(args) -> None:
    """Every output path given to the command can be written (see ``add_output``)."""
    for flag, dest, kind in getattr(args, "outputs", None) or ():
        value = getattr(args, dest, None)
        if value is not None:
            check_writable(Path(value), flag, kind)


def check_writable(path: Path, option: str, kind: str) -> None:
    """A file (its folder must exist) or a folder (its nearest existing folder must take new
    entries) that can be written: a test file is made and removed there, so read-only file systems
    and pseudo-files fail here too. Nothing is created: a command that fails later for another
    reason (a missing compiler) leaves no empty folder behind.

    Raises
    ------
    SpecError
        Naming ``option`` and the part of the path in the way.
    """
    if kind == "file":
        if path.is_dir():
            raise SpecError(option, f"'{path}' is a folder; give a file name")
        folder = path.parent
        if not folder.is_dir():
            what = "is not a folder" if folder.exists() else "does not exist"
            raise SpecError(option, f"cannot write '{path}': '{folder}' {what}")
    else:
        if path.exists() and not path.is_dir():
            raise SpecError(option, f"'{path}' exists and is not a folder")
        folder = path
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            raise SpecError(option, f"cannot create the folder '{path}': '{folder}' is not a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".pacgen-write-test-"):
            pass
    except OSError as exc:
        raise SpecError(option, f"cannot write '{path}': {exc.strerror or exc}") from None


def check_build_dir(directory) -> None:
    """``--dir DIR``: a ``pacgen build`` output (its problem.json), checked before any work.

    Raises
    ------
    SpecError
        Naming --dir.
    """
    if directory is not None and not (Path(directory) / "problem.json").is_file():
        raise SpecError("--dir", f"'{directory}' holds no problem.json: give the folder `pacgen build` wrote "
                        "(out/<prefix>/)")


def log(msg: str) -> None:
    """One progress message on stderr."""
    print(msg, file=sys.stderr, flush=True)


def progress(label: str, unit: str = "steps"):
    """A ``progress(done, total)`` callback drawing the shared progress bar on stderr."""
    return ProgressBar(0, label, unit).callback()
