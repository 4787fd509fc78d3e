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
import tempfile
from pathlib import Path

import casadi as ca

from pacgen.backends import precision as prec
from pacgen.backends.common import casadi_source
from pacgen.stages import Stages

WORK = ("arg", "res", "iw", "w")

# a static object that is not const: what would make the functions non-reentrant
_MUTABLE_STATIC = re.compile(r"^\s*static\s+(?!const\b)(?!inline\b)(?:casadi_real|casadi_int|int|double|float)\b"
                             r"[^(]*[;=\[]", re.M)


# a use of CasADi's integer or real work array in generated code
_WORK_USE = re.compile(r"\b(?:iw|w)\[")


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


_ARG_READ = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_RES_WRITE = re.compile(r"if \(res\[(\d+)\]!=0\) (res\[\1\]\[\d+\]=)")


def without_null_checks(c_text: str, names) -> str:
    """``c_text`` with the bodies of the functions ``names`` reading and writing their arguments
    directly: CasADi's code tests every argument pointer at every entry it reads or writes (a NULL
    input is zero, a NULL output not wanted), which the QP core's kernels never need (it passes
    every pointer, pacgen_qp.h's pg_qp_kernel) and which costs a test and a branch per entry."""
    for name in names:
        m = re.search(rf"int {re.escape(name)}\(const casadi_real\*\* arg[^{{]*\{{\s*return (casadi_f\d+)\(", c_text)
        if m is None:
            raise RuntimeError(f"no generated body of {name}")
        start = c_text.index(f"static int {m.group(1)}(")
        end = c_text.index("\n}\n", start)
        body = _RES_WRITE.sub(r"\2", _ARG_READ.sub(r"arg[\1][\2]", c_text[start:end]))
        c_text = c_text[:start] + body + c_text[end:]
    return c_text


def kernel_work_free(kernels: dict, real: str) -> None:
    """Raise unless the generated code of ``kernels`` keeps every value in locals: the QP core
    calls them with NULL iw and w (pacgen_qp.h, pg_qp_kernel)."""
    with tempfile.TemporaryDirectory() as tmp:
        casadi_source(kernels.values(), Path(tmp), "kernels", real)
        text = (Path(tmp) / "kernels.c").read_text()
    if _WORK_USE.search(text) or any(int(f.sz_iw()) for f in kernels.values()):
        raise RuntimeError("CasADi's code of the QP kernels uses its work arrays; the QP core passes none")


def generate(stages: Stages, out_dir: Path, prefix: str, real: str = "double", kernels: dict | None = None) -> list:
    """Write ``<prefix>_stages.c`` and ``<prefix>_stages.h`` into ``out_dir``.

    Parameters
    ----------
    stages : Stages
        The stage functions of one problem.
    out_dir, prefix
        The output folder and the C symbol prefix.
    real : {"double", "float"}
        CasADi's ``casadi_real``.
    kernels : dict, optional
        The QP core's generated kernels by name (qp_kernels.kernels), written into the same file
        as ``<prefix>_<name>``; they need no work arrays, so the work sizes are the stage
        functions' alone.

    Returns
    -------
    list of str
        The written file names.
    """
    funcs = renamed(stages.functions, prefix)
    extra = renamed(kernels or {}, prefix)
    if extra:
        kernel_work_free(extra, real)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{prefix}_stages"
    casadi_source([*funcs.values(), *extra.values()], out_dir, name, real, header=True)
    c_path = out_dir / f"{name}.c"
    c_text = without_null_checks(c_path.read_text(), extra)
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
