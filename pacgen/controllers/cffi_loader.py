"""Load a compiled pacgen controller with cffi; same interface as the reference controller.

The cdef is written here (cffi cannot parse CasADi's macros) from the sizes in problem.json;
the workspace is opaque to Python and allocated once with ``P_workspace_size()`` bytes. The
arrays of the API are ``P_real``: double, or float in a ``--float`` build (problem.json "real");
numbers are converted at this boundary.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import shutil
import tempfile
from pathlib import Path

import cffi
import numpy as np

from pacgen.controllers.result import SolveResult
from pacgen.errors import SolverError

CDEF = """
typedef {R} {P}_real;
typedef struct {{ int status; int detail; int iterations; {P}_real cost; {P}_real solve_time_s; int budget_used; }}
    {P}_info;
typedef struct {P}_workspace {P}_workspace;
unsigned long {P}_workspace_size(void);
int {P}_init({P}_workspace *ws);
int {P}_set_reference({P}_workspace *ws, const {P}_real *r_x, const {P}_real *r_u);
int {P}_set_budget({P}_workspace *ws, int budget);
int {P}_solve({P}_workspace *ws, const {P}_real *x, const {P}_real *mu_e, const {P}_real *Sigma_e, {P}_real *u);
int {P}_estimate({P}_workspace *ws, const {P}_real *x, const {P}_real *u, const {P}_real *y_e,
                 {P}_real *mu_e, {P}_real *Sigma_e);
int {P}_sensing(const {P}_real *x, const {P}_real *u, const {P}_real *xe, {P}_real *C, {P}_real *D);
void {P}_get_info(const {P}_workspace *ws, {P}_info *info);
int {P}_get_plan(const {P}_workspace *ws, {P}_real *u_plan);
const char *{P}_status_message(int status);
const char *{P}_detail_message(int detail);
typedef struct {{
    long runs, steps;
    const double *x0, *mu0, *Sigma0;
    const double *r_x, *r_u;
    const double *xe0;
    const double *psi;
    const double *zeta;
    const double *Sigma_r;
}} {P}_sim_input;
typedef struct {{
    unsigned char *violated;
    int *status, *detail, *iterations;
    double *solve_time_s;
    double *stage_cost;
    double *x, *xe, *mu, *Sigma;
    double *u;
}} {P}_sim_record;
int {P}_simulate({P}_workspace *ws, const {P}_sim_input *in, const {P}_sim_record *rec);
"""


def _meta(directory: Path) -> dict:
    path = directory / "problem.json"
    if not path.is_file():
        raise SolverError(f"{directory} holds no problem.json: is it a `pacgen build` output directory?")
    return json.loads(path.read_text())


_COPIES: list = []   # the folder of this process's library copies, made on first use


def content_copy(lib: Path) -> Path:
    """A copy of the shared library ``lib`` named by its content, in a folder of this process.

    ``dlopen`` hands back the library already loaded under a path, also when the file at that
    path was rebuilt since: a controller rebuilt into the same folder would silently run the old
    code. A copy per content makes a rebuilt library a new load and the same library one load.
    """
    data = lib.read_bytes()
    if not _COPIES:
        _COPIES.append(Path(tempfile.mkdtemp(prefix="pacgen-lib-")))
        atexit.register(shutil.rmtree, _COPIES[0], True)
    dst = _COPIES[0] / f"{lib.stem}-{hashlib.sha256(data).hexdigest()[:16]}{lib.suffix}"
    if not dst.exists():
        tmp = dst.with_suffix(".part")
        tmp.write_bytes(data)
        tmp.replace(dst)
    return dst


def workspace_bytes(directory: Path) -> int:
    return CController(directory).workspace_size


class CController:
    """A generated C controller driven through its shared library."""

    def __init__(self, directory: str | Path):
        directory = Path(directory)
        meta = _meta(directory)
        self.meta, self.prefix, self.backend = meta, meta["prefix"], meta["backend"]
        self.directory = directory
        self.name = self.backend
        # the solver stack (Backend.variant) and the build's name in tables: "nlp (stage)"
        self.variant = meta.get("variant", "")
        self.label = f"{self.backend} ({self.variant})" if self.variant else self.backend
        lib = directory / f"lib{self.prefix}.so"
        if not lib.is_file():
            raise SolverError(f"{lib} is missing: run `pacgen build` (or `make`) in {directory}")
        prob = meta["problem"]
        self.nx, self.nu = len(prob["A"]), len(prob["B"][0])
        self.ne, self.nye = len(prob["Ae"]), len(prob["Sigma_y"])
        self.nzeta = len(prob["Sigma_zeta"])
        self.u_min, self.u_max = np.array(prob["u_min"], float), np.array(prob["u_max"], float)
        self.ffi = cffi.FFI()
        real = meta.get("real", "double")
        self.ctype, self.dtype = f"{real}[]", np.float32 if real == "float" else np.float64
        self.ffi.cdef(CDEF.format(P=self.prefix, R=real))
        self.lib = self.ffi.dlopen(str(content_copy(lib)))
        self.workspace_size = int(self._fn("workspace_size")())
        self._ws = self.ffi.new("char[]", self.workspace_size)
        self.ws = self.ffi.cast(f"{self.prefix}_workspace *", self._ws)
        self._u = self.ffi.new(self.ctype, self.nu)
        self.horizon = int(prob["horizon"])
        self._plan = self.ffi.new(self.ctype, self.horizon * self.nu)
        self._info = self.ffi.new(f"{self.prefix}_info *")
        self._fn("init")(self.ws)
        self.r_x, self.r_u = np.array(prob["r_x"], float), np.array(prob["r_u"], float)

    def _fn(self, name):
        return getattr(self.lib, f"{self.prefix}_{name}")

    def _arr(self, a, n):
        a = np.ascontiguousarray(np.asarray(a, dtype=self.dtype).ravel())
        if a.size != n:
            raise ValueError(f"expected {n} values, got {a.size}")
        return self.ffi.from_buffer(self.ctype, a), a

    def set_reference(self, r_x, r_u) -> int:
        (rx, _a), (ru, _b) = self._arr(r_x, self.nx), self._arr(r_u, self.nu)
        code = self._fn("set_reference")(self.ws, rx, ru)
        if code == 0:
            self.r_x, self.r_u = np.array(r_x, float), np.array(r_u, float)
        return code

    def set_budget(self, budget: int) -> int:
        """P_set_budget: the solve budget of this workspace (0, or INVALID_ARGUMENT out of range)."""
        return int(self._fn("set_budget")(self.ws, int(budget)))

    def reset(self):
        """Forget the previous plan (P_set_reference does, keeping the reference)."""
        self.set_reference(self.r_x, self.r_u)

    def solve(self, x, mu, Sigma) -> SolveResult:
        (cx, _a), (cm, _b), (cS, _c) = self._arr(x, self.nx), self._arr(mu, self.ne), \
            self._arr(Sigma, self.ne * self.ne)
        code = self._fn("solve")(self.ws, cx, cm, cS, self._u)
        self._fn("get_info")(self.ws, self._info)
        info = self._info
        return SolveResult(u=np.frombuffer(self.ffi.buffer(self._u), dtype=self.dtype).astype(float), status=int(code),
                           iterations=int(info.iterations), cost=float(info.cost),
                           solve_time_s=float(info.solve_time_s), detail=int(info.detail),
                           budget_used=int(info.budget_used), plan_u=self.plan())

    def plan(self) -> np.ndarray | None:
        """P_get_plan: the inputs u_0..u_(N-1) of the last solve's plan (N x nu), None after a fallback."""
        if self._fn("get_plan")(self.ws, self._plan) != 0:
            return None
        return np.frombuffer(self.ffi.buffer(self._plan), dtype=self.dtype).astype(float).reshape(self.horizon, self.nu)

    def estimate(self, x, u, y, mu, Sigma):
        mu = np.array(mu, self.dtype)
        Sigma = np.array(Sigma, self.dtype)
        args = [self._arr(x, self.nx), self._arr(u, self.nu), self._arr(y, self.nye)]
        cmu = self.ffi.from_buffer(self.ctype, mu)
        cS = self.ffi.from_buffer(self.ctype, Sigma)
        code = self._fn("estimate")(self.ws, args[0][0], args[1][0], args[2][0], cmu, cS)
        return code, mu.astype(float), Sigma.astype(float)

    def sensing(self, x, u, xe):
        C = np.zeros(self.nye * self.ne, self.dtype)
        D = np.zeros(self.nye * self.nzeta, self.dtype)
        code = self._fn("sensing")(self._arr(x, self.nx)[0], self._arr(u, self.nu)[0], self._arr(xe, self.ne)[0],
                                   self.ffi.from_buffer(self.ctype, C), self.ffi.from_buffer(self.ctype, D))
        return code, C.astype(float).reshape(self.nye, self.ne), D.astype(float).reshape(self.nye, self.nzeta)

    def status_message(self, code: int) -> str:
        return self.ffi.string(self._fn("status_message")(code)).decode()

    def detail_message(self, code: int) -> str:
        """The C ``P_detail_message`` (the same text as pacgen.controllers.status.detail_message)."""
        return self.ffi.string(self._fn("detail_message")(code)).decode()


def load_controller(directory: str | Path) -> CController:
    """``pacgen.load_controller(DIR)``: the controller compiled in DIR."""
    return CController(directory)
