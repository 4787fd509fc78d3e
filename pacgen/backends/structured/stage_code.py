"""C code of the stage functions of the OCP (8) (pacgen.stages): one file, generated once, N-free.

``<prefix>_stages.c`` holds every function of ``Stages.functions`` as ``<prefix>_<name>`` with
CasADi's calling convention ``f(arg, res, iw, w, mem)``; ``<prefix>_stages.h`` declares them and
defines the dimensions and the largest work sizes (``<PREFIX>_STAGES_SZ_ARG`` ... ``_SZ_W``), so a
caller can own one work buffer for all of them at compile time. The generated functions are SX
functions: they keep no memory between calls (``mem`` is unused and ``checkout`` returns 0), every
static object they define is const, so any number of callers in any threads can use them with
their own work buffers (tests/test_stage_code.py checks the text and runs them from C).
"""

from __future__ import annotations

import re
from pathlib import Path

import casadi as ca

from pacgen.backends import precision as prec
from pacgen.backends.common import casadi_source
from pacgen.stages import Stages

WORK = ("arg", "res", "iw", "w")

# a static object that is not const: what would make the functions non-reentrant
_MUTABLE_STATIC = re.compile(r"^\s*static\s+(?!const\b)(?!inline\b)(?:casadi_real|casadi_int|int|double|float)\b"
                             r"[^(]*[;=\[]", re.M)


def renamed(functions: dict, prefix: str) -> dict:
    """The stage functions as ``<prefix>_<name>`` (same expressions and names of inputs/outputs)."""
    out = {}
    for name, f in functions.items():
        ins = f.sx_in()
        out[f"{prefix}_{name}"] = ca.Function(f"{prefix}_{name}", ins, f.call(ins), f.name_in(), f.name_out())
    return out


def work_sizes(functions: dict) -> dict:
    """The largest sz_arg, sz_res, sz_iw, sz_w over ``functions``."""
    return {k: max(1, max(int(getattr(f, f"sz_{k}")()) for f in functions.values())) for k in WORK}


def mutable_statics(c_text: str) -> list:
    """Lines of generated C that define a static object that is not const."""
    return [m.group(0).strip() for m in _MUTABLE_STATIC.finditer(c_text)]


def generate(stages: Stages, out_dir: Path, prefix: str, real: str = "double") -> list:
    """Write ``<prefix>_stages.c`` and ``<prefix>_stages.h`` into ``out_dir``.

    Parameters
    ----------
    stages : Stages
        The stage functions of one problem.
    out_dir, prefix
        The output folder and the C symbol prefix.
    real : {"double", "float"}
        CasADi's ``casadi_real``.

    Returns
    -------
    list of str
        The written file names.
    """
    funcs = renamed(stages.functions, prefix)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{prefix}_stages"
    casadi_source(funcs.values(), out_dir, name, real, header=True)
    c_path = out_dir / f"{name}.c"
    c_text = c_path.read_text()
    if real == "float":
        c_text = prec.float_math(c_text)
        c_path.write_text(c_text)
    bad = mutable_statics(c_text)
    if bad:
        raise RuntimeError(f"CasADi's code of the stage functions has mutable static storage: {bad[:3]}")
    p = stages.problem
    sizes = work_sizes(funcs)
    dims = {"NX": p.nx, "NU": p.nu, "NE": p.ne, "NS": stages.nxs, "NP": stages.npar, "NC": stages.nc,
            "NC_FIRST": stages.n_first, "NC_N": stages.nc_N, "NC_TERMINAL": stages.n_terminal}
    lines = ["\n/* pacgen: the stage dimensions of (8) and the largest CasADi work sizes (docs/stages.md) */"]
    lines += [f"#define {prefix}_STAGES_{k} {v}" for k, v in dims.items()]
    lines += [f"#define {prefix}_STAGES_SZ_{k.upper()} {v}" for k, v in sizes.items()]
    header = out_dir / f"{name}.h"
    header.write_text(header.read_text() + "\n".join(lines) + "\n")
    return [f"{name}.c", f"{name}.h"]
