"""What the controllers on the stage functions and the stage QP core share: the rti backend's
``qp = "riccati"`` (riccati_rti.py) and the nlp backend's ``solver = "stage"`` (stage_sqp.py).

Both evaluate the same generated stage functions of pacgen.stages (``<prefix>_st_stages.c``,
N-free) at every stage, fill the stage QP of docs/stages.md in the step d_k = z_k - z_bar_k
(ds_0 = 0) and solve it with ``pacgen_qp.h`` in a memory block inside the caller's workspace.
Here: the QP core's memory size, the build's layout (the OCP (8), its stage functions and their
work sizes, the stage dimensions), the workspace members and template values of the shared C part
(templates/stage_qp.c) and the build files. Each controller adds its own loop.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

from pacgen.backends import common as cg
from pacgen.backends import precision as prec
from pacgen.backends.structured import qp_kernels, stage_code
from pacgen.design import Terminal
from pacgen.errors import SolverError
from pacgen.ocp import OCP
from pacgen.problem.spec import Problem
from pacgen.stages import Stages

# sizeof of the QP core's structs as pg_qp_memsize counts them, bounded for every target with
# pointers of at most 8 bytes and 4-byte int (checked by static asserts in the glue)
# struct pg_qp_ws: 3 int + 1 real + 6 pointers, by the size of a real (a float fits the ints' padding)
QP_WS_BYTES = {8: 72, 4: 64}
QP_STAGE_BYTES = 160   # pgqp_stage: 4 int + 18 pointers
QP_ALIGN = 16

# The header's thread-safety note of these controllers.
THREAD_NOTE = ("one workspace per thread is enough: every mutable byte, the QP core's memory included, is in the "
               "workspace and the library's data is const, so workspaces of one library may be used in several "
               "threads at once.")


def real_size(real: str) -> int:
    """sizeof(pg_qp_real) of a build in ``real`` ("double" or "float")."""
    return 4 if real == "float" else 8


def _round(b: int) -> int:
    return (b + QP_ALIGN - 1) // QP_ALIGN * QP_ALIGN


def qp_memsize(nx: list, nu: list, ng: list, real_bytes: int) -> int:
    """pg_qp_memsize of pacgen_qp.h for these stage dimensions (the same formula, evaluated here
    so that the workspace holds the QP memory as a fixed byte array)."""
    N = len(nx) - 1
    reals = sides = 0
    maxn, maxm = 1, 1
    for k in range(N + 1):
        n = nx[k] + nu[k]
        nx1 = nx[k + 1] if k < N else 0
        m = 2 * n + 2 * ng[k]
        maxn, maxm = max(maxn, n, nx1), max(maxm, m)
        reals += 3 * n + 3 * nx1 + 7 * m + ng[k] + n * (n + 1) // 2 + nx[k] + nu[k]
        sides += m
    reals += 2 * maxn * maxn + maxn + 2 * maxm
    return QP_ALIGN + _round(QP_WS_BYTES[real_bytes]) + _round((N + 1) * QP_STAGE_BYTES) + _round(reals * real_bytes) + sides


@dataclasses.dataclass
class StageBuild:
    """One controller's layout on the stage functions, its CasADi files already written.

    ``funcs`` are the whole-OCP functions of ``<prefix>_casadi.c`` (the plant's: estimator, Sigma^r,
    sensing, fallback rows), ``st_files`` the stage functions' files, ``sizes`` the CasADi work sizes
    over both, ``dims`` the stage dimensions (nx, nu, ng per stage), ``qpmem`` the QP core's memory
    and ``kernels`` the names of the QP core's generated kernels (qp_kernels.kernels).
    """

    problem: Problem
    terminal: Terminal
    prefix: str
    real: str
    ocp: OCP
    stages: Stages
    funcs: dict
    cg_name: str
    st_files: list
    sizes: dict
    dims: dict
    qpmem: int
    kernels: tuple


def setup(problem: Problem, out_dir: Path, prefix: str, terminal: Terminal, real: str,
          convexify: str = "blockwise-gn") -> StageBuild:
    """The OCP, the stage functions and their C (``<prefix>_casadi.c``, ``<prefix>_st_stages.c``);
    ``convexify`` is the Hessian block rule of the stage functions (pacgen.stages.Stages).

    Raises
    ------
    SolverError
        When the stage layout does not match the OCP's decision vector.
    """
    p = problem
    ocp = OCP(problem, terminal, stage_calls=True)
    stages = Stages(problem, terminal, convexify)
    nxs, nu, N = stages.nxs, p.nu, p.horizon
    if ocp.stage != nu + nxs or stages.n_terminal != ocp.n_terminal:
        raise SolverError("the stage layout does not match the OCP's decision vector")
    funcs = cg.plant_functions(ocp, prefix, rollout=False)
    out_dir.mkdir(parents=True, exist_ok=True)
    cg_name = cg.casadi_file(funcs, out_dir, prefix, real)
    kernels = qp_kernels.kernels(stages)
    st_files = stage_code.generate(stages, out_dir, f"{prefix}_st", real, kernels)
    st_funcs = stage_code.renamed(stages.functions, f"{prefix}_st")
    sizes = {k: max(1, max(int(getattr(f, f"sz_{k}")()) for f in list(funcs.values()) + list(st_funcs.values())))
             for k in stage_code.WORK}
    dims = {"nx": [nxs] * (N + 1), "nu": [nu] * N + [0], "ng": [stages.n_first] + [stages.nc] * (N - 1) + [stages.nc_N]}
    qpmem = qp_memsize(dims["nx"], dims["nu"], dims["ng"], real_size(real))
    return StageBuild(problem, terminal, prefix, real, ocp, stages, funcs, cg_name, st_files, sizes, dims, qpmem,
                      tuple(kernels))


def glue_values(b: StageBuild, values: dict, rules: cg.FallbackRules, primal_tol: float) -> dict:
    """The values of templates/stage_qp.c (and of the templates every glue shares): ``values`` are
    common_values; ``primal_tol`` the residual up to which a row or the terminal set counts as met."""
    st = b.stages

    def ints(v):
        return ", ".join(str(int(i)) for i in v)

    return dict(values, **cg.glue_values(b.problem, b.terminal, b.ocp, b.prefix, b.funcs, rules),
                nxs=st.nxs, ncs=st.nc, nc_n=st.nc_N, n_first=st.n_first, npar=st.npar, ne_s=st.ns,
                hat=int(st.separate_hat), lbs=cg.fmt(st.lbs), ubs=cg.fmt(st.ubs), lbu=cg.fmt(st.lbu),
                ubu=cg.fmt(st.ubu), ubc=cg.fmt(st.ubc), ubc_n=cg.fmt(st.ubc_N), primal_tol="%.17g" % primal_tol,
                dims_nx=ints(b.dims["nx"]), dims_nu=ints(b.dims["nu"]), dims_ng=ints(b.dims["ng"]),
                **{f"kernels_{kind}": ", ".join("NULL" if name is None else f"{b.prefix}_st_{name}"
                                                for name in table.values())
                   for kind, table in qp_kernels.tables(b.kernels).items()},
                stage_kernels=", ".join(f"&kernels_{kind}" for kind in qp_kernels.stage_tables(b.problem.horizon)),
                qp_ws_bytes=QP_WS_BYTES[real_size(b.real)], qp_stage_bytes=QP_STAGE_BYTES)


def workspace_members(b: StageBuild, own: list) -> str:
    """The workspace members templates/stage_qp.c uses, then the controller's ``own`` lines."""
    p, st = b.problem, b.stages
    N, nxs, nu = p.horizon, st.nxs, p.nu
    nz = nxs + nu
    nc, nc_n = st.nc, st.nc_N
    nrows = max(1, N * nc + nc_n)
    r, nw, sizes = f"{b.prefix}_real", b.ocp.nw, b.sizes
    return "\n".join([
        f"    const {r} *arg[{sizes['arg']}];  /* CasADi work arrays (whole-OCP and stage functions) */",
        f"    {r} *res[{sizes['res']}];",
        f"    {prec.CASADI_INT} iw[{max(1, sizes['iw'])}];",
        f"    {r} w[{max(1, sizes['w'])}];",
        f"    {r} z[{nw}], z_bar[{nw}];  /* plan and linearization point: decision vector of (8) */",
        f"    {r} p[{b.ocp.np_}];  /* OCP parameters (8i) */",
        f"    {r} pk[{(N + 1) * st.npar}];  /* stage data p_k = (mu_k, r^x, r^u, vech Sigma^r) */",
        f"    {r} s0[{nxs}], x0[{nxs}];  /* the measured first stage state and ds_0 = 0 */",
        f"    {r} H[{(N + 1) * nz * (nz + 1) // 2}], g[{(N + 1) * nz}];"
        "  /* stage QPs: Hessians (lower triangles, packed), gradients */",
        f"    {r} Hd[{nz * nz}];  /* one stage Hessian as evaluated (full) */",
        f"    {r} AB[{N * nxs * nz}], b[{N * nxs}];  /* linearized dynamics */",
        f"    {r} lb[{(N + 1) * nz}], ub[{(N + 1) * nz}];  /* bounds of the step */",
        f"    {r} G[{max(1, N * nc * nz + nc_n * nxs)}], ug[{nrows}];  /* rows and their upper sides */",
        f"    {r} pi[{N * nxs}], nu[{nrows}];  /* multipliers of the Hessian */",
        f"    {r} tmp[{max(1, nxs, nc, nc_n)}];",
        f"    const {r} *Hp[{N + 1}], *gp[{N + 1}], *ABp[{N}], *bp[{N}], *lbp[{N + 1}], *ubp[{N + 1}], *Gp[{N + 1}],"
        f" *ugp[{N + 1}];",
        f"    unsigned char qpmem[{b.qpmem}];  /* the QP core's memory (pg_qp_create) */",
        f"    {r} useq[{N * nu}];  /* current plan u_0..u_(N-1) */",
        f"    {r} r_x[{p.nx}], r_u[{p.nu}], sigma_r[{p.ne * p.ne}];",
        "    int has_plan, steps_since, relax;",
        "    int qp_warm;  /* qpmem holds the last QP's solution: the next QP may start from its multipliers */",
        "    int budget, budget_left;  /* the solve budget (P_set_budget) and what is left of it in this solve */",
        *own,
        f"    {b.prefix}_info info;",
    ])


def write(b: StageBuild, out_dir: Path, files: dict, values: dict, backend: str, variant: str, meta: dict) -> list:
    """Write the controller: ``files`` (header and glue by name) with the simulator, build files,
    main.c and problem.json (the ``variant`` of ``backend``, ``meta`` added), the runtime headers; the
    file names, sorted."""
    files = dict(files)
    own = [f"{b.prefix}.c"]
    if cg.has_simulator(b.real):
        sim_name, files[sim_name] = cg.sim_source(b.problem, b.prefix, values)
        own.append(sim_name)
    gen_sources = [f"{b.cg_name}.c", f"{b.prefix}_st_stages.c"]
    build_vals = dict(values, own_sources=" ".join(own), gen_sources=" ".join(gen_sources),
                      generated_list=", ".join(gen_sources), gen_silence=" ".join(cg.GEN_SILENCE),
                      gen_silence_cmake=";".join(cg.GEN_SILENCE), extra_include="", cmake_include="")
    files["Makefile"] = cg.render("rti_Makefile", **build_vals)
    files["CMakeLists.txt"] = cg.render("CMakeLists.txt", **build_vals)
    files["main.c"] = cg.render("main.c", **values, **cg.main_values(b.problem, b.prefix))
    files["problem.json"] = cg.problem_json(b.problem, b.terminal, backend, variant, {
        "prefix": b.prefix, "nw": b.ocp.nw, "np": b.ocp.np_, "qp_memory_bytes": b.qpmem,
        "stage_dims": b.dims, "sigma_r_uses_mu": bool(b.ocp.model.sensing_uses_xe), "real": b.real, **meta})
    for name, text in files.items():
        (out_dir / name).write_text(text)
    shutil.copyfile(cg.runtime_header(), out_dir / "pacgen_rt.h")
    shutil.copyfile(cg.qp_header(), out_dir / "pacgen_qp.h")
    return sorted(list(files) + [f"{b.cg_name}.c", "pacgen_rt.h", "pacgen_qp.h"] + b.st_files)
