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

from pacgen.controllers import arguments
from pacgen.controllers.result import SolveResult
from pacgen.errors import BuildMismatchError, SolverError, StatusError
from pacgen.problem import identity

CDEF = """
typedef {R} {P}_real;
typedef struct {{ int status; int detail; int iterations; {P}_real cost; {P}_real solve_time_s; int budget_used;
                 {P}_real kkt_residual; {P}_real violation; }}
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
const char *{P}_problem_digest(void);
const char *{P}_variant(void);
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
    """A generated C controller driven through its shared library (``pacgen.load_controller``).

    Attributes
    ----------
    prefix, backend, variant, label : str
        The C prefix, the backend, its solver stack and the build's name (``nlp (stage)``), read
        from the library itself.
    digest : str
        The digest of the problem the library was built for (``pacgen.problem.identity``).
    nx, nu, ne, nye, nzeta, horizon : int
        The dimensions of the problem.
    raise_on_status : bool
        Whether ``solve`` and ``estimate`` raise ``StatusError`` on a negative status.
    """

    def __init__(self, directory: str | Path, raise_on_status: bool = False):
        directory = Path(directory)
        meta = _meta(directory)
        self.meta, self.prefix, self.backend = meta, meta["prefix"], meta["backend"]
        self.directory = directory
        self.name = self.backend
        self.raise_on_status = bool(raise_on_status)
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
        self.digest, self.variant, self.label = self._identity(lib, meta)
        self.workspace_size = int(self._fn("workspace_size")())
        self._ws = self.ffi.new("char[]", self.workspace_size)
        self.ws = self.ffi.cast(f"{self.prefix}_workspace *", self._ws)
        self._u = self.ffi.new(self.ctype, self.nu)
        self.horizon = int(prob["horizon"])
        self._plan = self.ffi.new(self.ctype, self.horizon * self.nu)
        self._info = self.ffi.new(f"{self.prefix}_info *")
        self._fn("init")(self.ws)
        self.r_x, self.r_u = np.array(prob["r_x"], float), np.array(prob["r_u"], float)

    def __repr__(self) -> str:
        return (f"CController({self.label}, prefix={self.prefix!r}, digest={self.digest[:identity.SHOWN]}, "
                f"directory='{self.directory}')")

    def _identity(self, lib: Path, meta: dict) -> tuple:
        """(digest, variant, label) of the library, which must agree with its problem.json.

        Raises
        ------
        BuildMismatchError
            The library predates the digest, or its folder's problem.json is another build's.
        """
        try:
            digest = self.ffi.string(self._fn("problem_digest")()).decode()
            label = self.ffi.string(self._fn("variant")()).decode()
        except AttributeError:
            raise BuildMismatchError(f"{lib} records no problem digest (built by an older pacgen): rebuild it "
                                     "with `pacgen build`") from None
        if digest != meta.get("digest") or label != meta.get("label"):
            raise BuildMismatchError(
                f"{lib} was built for problem {digest[:identity.SHOWN]} ({label}), but {self.directory}/problem.json "
                f"records {str(meta.get('digest'))[:identity.SHOWN]} ({meta.get('label')}): the folder mixes two "
                "builds; rebuild it with `pacgen build`")
        variant = label.partition(" (")[2].rstrip(")")
        return digest, variant, label

    def check(self, problem=None, backend: str | None = None, variant: str | None = None) -> CController:
        """This controller when it was built for ``problem`` and, when given, ``backend`` and ``variant``.

        Parameters
        ----------
        problem : Problem, optional
            Compared by digest (``pacgen.problem.identity``): every field but the name and the
            closed-loop scenario.
        backend, variant : str, optional
            ``nlp`` / ``rti`` and the solver stack (``stage``, ``sqpmethod``, ``riccati``, ``osqp``).

        Returns
        -------
        CController
            ``self``.

        Raises
        ------
        BuildMismatchError
            Naming both digests (and the fields that differ) or both variants.
        """
        if problem is not None:
            theirs = identity.digest(problem)
            if theirs != self.digest:
                fields = identity.differences(self.meta["problem"], problem)
                raise BuildMismatchError(
                    f"the controller in {self.directory} ({self.label}) was built for problem digest "
                    f"{self.digest[:identity.SHOWN]}, not for the given problem {problem.name!r} (digest "
                    f"{theirs[:identity.SHOWN]}; they differ in {', '.join(fields) or 'a callable'}): rebuild it "
                    "for this problem (`pacgen build`, pacgen.build)")
        if (backend is not None and backend != self.backend) or (variant is not None and variant != self.variant):
            asked = f"{backend or self.backend} ({variant})" if variant is not None else backend
            raise BuildMismatchError(f"the controller in {self.directory} is {self.label}, not the {asked} asked for")
        return self

    def _fn(self, name):
        return getattr(self.lib, f"{self.prefix}_{name}")

    def _arr(self, a, n, name="values", dim="n"):
        a = arguments.vector(a, n, name, dim, self.dtype)
        return self.ffi.from_buffer(self.ctype, a), a

    def _args(self, **values) -> list:
        """The C arrays of the keyword arguments (x, u, mu, Sigma, y, xe; checked: ``arguments``), in
        the order given."""
        names = {"x": "x", "u": "u", "mu": "mu_e", "Sigma": "Sigma_e", "y": "y_e", "xe": "xe"}
        sizes = {"x": (self.nx, "nx"), "u": (self.nu, "nu"), "mu_e": (self.ne, "ne"), "y_e": (self.nye, "nye"),
                 "xe": (self.ne, "ne")}
        out = []
        for key, value in values.items():
            name = names[key]
            if name == "Sigma_e":
                a = arguments.square(value, self.ne, name, "ne", self.dtype).ravel()
            else:
                a = arguments.vector(value, *sizes[name][:1], name, sizes[name][1], self.dtype)
            out.append((self.ffi.from_buffer(self.ctype, a), a))
        return out

    def set_reference(self, r_x, r_u) -> int:
        """P_set_reference: a new steady state (r_x, r_u) inside the admissible reference set (14);
        returns 0, or INVALID_ARGUMENT (-6) outside it (the reference is then unchanged)."""
        (rx, _a), (ru, _b) = self._arr(r_x, self.nx, "r_x", "nx"), self._arr(r_u, self.nu, "r_u", "nu")
        code = self._fn("set_reference")(self.ws, rx, ru)
        if code == 0:
            self.r_x, self.r_u = np.array(r_x, float).ravel(), np.array(r_u, float).ravel()
        return code

    def set_budget(self, budget: int) -> int:
        """P_set_budget: the solve budget of this workspace (0, or INVALID_ARGUMENT out of range)."""
        return int(self._fn("set_budget")(self.ws, int(budget)))

    def reset(self):
        """Forget the previous plan (P_set_reference does, keeping the reference)."""
        self.set_reference(self.r_x, self.r_u)

    def solve(self, x, mu, Sigma) -> SolveResult:
        """P_solve: the input u_0 (10) of the OCP (8) for state ``x`` and estimate N(``mu``, ``Sigma``).

        The arguments, and the errors of a wrong shape or (with ``raise_on_status``) of a negative
        status, are those of ``ReferenceController.solve``; the result has ``u`` (inside the input
        bounds also on a negative status: the fallback), ``status``, ``detail``, ``iterations``,
        ``cost``, ``solve_time_s`` and ``plan_u`` (the C reports no other part of the plan).
        """
        (cx, _a), (cm, _b), (cS, _c) = self._args(x=x, mu=mu, Sigma=Sigma)
        code = self._fn("solve")(self.ws, cx, cm, cS, self._u)
        self._fn("get_info")(self.ws, self._info)
        info = self._info
        result = SolveResult(u=np.frombuffer(self.ffi.buffer(self._u), dtype=self.dtype).astype(float),
                             status=int(code), iterations=int(info.iterations), cost=float(info.cost),
                             solve_time_s=float(info.solve_time_s), detail=int(info.detail),
                             budget_used=int(info.budget_used), kkt_residual=float(info.kkt_residual),
                             violation=float(info.violation), plan_u=self.plan())
        return result.check() if self.raise_on_status else result

    def plan(self) -> np.ndarray | None:
        """P_get_plan: the inputs u_0..u_(N-1) of the last solve's plan (N x nu), None after a fallback."""
        if self._fn("get_plan")(self.ws, self._plan) != 0:
            return None
        return np.frombuffer(self.ffi.buffer(self._plan), dtype=self.dtype).astype(float).reshape(self.horizon, self.nu)

    def estimate(self, x, u, y, mu, Sigma) -> tuple:
        """P_estimate: the estimator (20), one step: N(mu, Sigma) of xe_k to that of xe_(k+1) after
        applying ``u`` at ``x`` and measuring ``y``.

        Parameters
        ----------
        x : array-like, shape (nx,)
        u : array-like, shape (nu,)
        y : array-like, shape (nye,)
            The measurement y^e of (19b).
        mu : array-like, shape (ne,)
        Sigma : array-like, shape (ne, ne)

        Returns
        -------
        tuple
            ``(status, mu_next, Sigma_next)``: the status code (0 on success; the arrays are then
            the input's copy, unchanged, on an error), mu_next (ne,) and Sigma_next (ne, ne).

        Raises
        ------
        SpecError
            Naming an argument of the wrong shape (``x``, ``u``, ``y_e``, ``mu_e``, ``Sigma_e``).
        StatusError
            On a negative status, for a controller loaded with ``raise_on_status=True``.
        """
        (cx, _a), (cu, _b), (cy, _c), (cmu, amu), (cS, aS) = self._args(x=x, u=u, y=y, mu=mu, Sigma=Sigma)
        amu, aS = amu.copy(), aS.copy()
        cmu, cS = self.ffi.from_buffer(self.ctype, amu), self.ffi.from_buffer(self.ctype, aS)
        code = int(self._fn("estimate")(self.ws, cx, cu, cy, cmu, cS))
        if code < 0 and self.raise_on_status:
            raise StatusError("estimate", code, self.status_message(code))
        return code, amu.astype(float), aS.astype(float).reshape(self.ne, self.ne)

    def sensing(self, x, u, xe) -> tuple:
        """P_sensing: the sensing matrices C^e(x, u, xe) and D^e(x, u, xe) of (19b).

        Parameters
        ----------
        x : array-like, shape (nx,)
        u : array-like, shape (nu,)
        xe : array-like, shape (ne,)

        Returns
        -------
        tuple
            ``(status, C, D)``: the status code (0 on success), C (nye, ne) and D (nye, nzeta).

        Raises
        ------
        SpecError, StatusError
            As ``estimate``.
        """
        C = np.zeros(self.nye * self.ne, self.dtype)
        D = np.zeros(self.nye * self.nzeta, self.dtype)
        (cx, _a), (cu, _b), (cxe, _c) = self._args(x=x, u=u, xe=xe)
        code = int(self._fn("sensing")(cx, cu, cxe, self.ffi.from_buffer(self.ctype, C),
                                       self.ffi.from_buffer(self.ctype, D)))
        if code < 0 and self.raise_on_status:
            raise StatusError("sensing", code, self.status_message(code))
        return code, C.astype(float).reshape(self.nye, self.ne), D.astype(float).reshape(self.nye, self.nzeta)

    def status_message(self, code: int) -> str:
        """The C ``P_status_message`` of a status code."""
        return self.ffi.string(self._fn("status_message")(code)).decode()

    def detail_message(self, code: int) -> str:
        """The C ``P_detail_message`` (the same text as pacgen.controllers.status.detail_message)."""
        return self.ffi.string(self._fn("detail_message")(code)).decode()


def load_controller(directory: str | Path, problem=None, backend: str | None = None, variant: str | None = None,
                    raise_on_status: bool = False) -> CController:
    """``pacgen.load_controller(DIR)``: the controller compiled in DIR, checked against ``problem``,
    ``backend`` and ``variant`` when given (``CController.check``)."""
    return CController(directory, raise_on_status).check(problem, backend, variant)
