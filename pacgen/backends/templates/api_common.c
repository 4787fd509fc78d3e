/* Estimator (20), sensing model (19b), diagnostics and status texts: the part of the public API
 * that is the same for every backend (appended to each backend's glue by pacgen). */

/* The API and the CasADi functions share one arithmetic, pg_real (double, or float with `pacgen
 * build --float`): inputs are copied so that the caller's arrays stay untouched. */
static void to_real(const pg_real *src, casadi_real *dst, int n) {
    int i;
    for (i = 0; i < n; ++i) dst[i] = (casadi_real)src[i];
}

API int ${prefix}_estimate(${prefix}_workspace *ws, const pg_real x[${prefix}_NX], const pg_real u[${prefix}_NU],
                      const pg_real y_e[${prefix}_NYE], pg_real mu_e[${prefix}_NE], pg_real Sigma_e[${prefix}_NE * ${prefix}_NE]) {
    casadi_real xr[NX], ur[NU], yr[NYE], mur[NE], Sr[NE * NE], mu_n[NE], S_n[NE * NE];
    const casadi_real *arg[sizeof ws->arg / sizeof ws->arg[0]];
    casadi_real *res[sizeof ws->res / sizeof ws->res[0]];
    int reason, i, j;
    if (!ws || !x || !u || !y_e || !mu_e || !Sigma_e) return ${prefix}_NULL_POINTER;
    if (!pgrt_all_finite(u, NU) || !pgrt_all_finite(y_e, NYE)) return ${prefix}_NONFINITE_INPUT;
    reason = pgrt_check_inputs(x, NX, mu_e, NE, Sigma_e);
    if (reason) return reason;
    to_real(x, xr, NX);
    to_real(u, ur, NU);
    to_real(y_e, yr, NYE);
    to_real(mu_e, mur, NE);
    to_real(Sigma_e, Sr, NE * NE); /* symmetric: column-major equals row-major */
    arg[0] = xr;
    arg[1] = ur;
    arg[2] = yr;
    arg[3] = mur;
    arg[4] = Sr;
    res[0] = mu_n;
    res[1] = S_n;
    if (${prefix}_cs_estimator(arg, res, ws->iw, ws->w, 0)) return ${prefix}_SOLVER_FAILED;
    for (i = 0; i < NE; ++i) {
        if (!isfinite(mu_n[i])) return ${prefix}_NONFINITE_INPUT;
        for (j = 0; j < NE; ++j) {
            if (!isfinite(S_n[i * NE + j])) return ${prefix}_NONFINITE_INPUT;
        }
    }
    for (i = 0; i < NE; ++i) {
        mu_e[i] = (pg_real)mu_n[i];
        for (j = 0; j < NE; ++j) Sigma_e[i * NE + j] = (pg_real)0.5 * ((pg_real)S_n[i * NE + j] + (pg_real)S_n[j * NE + i]);
    }
    return ${prefix}_OK;
}

API int ${prefix}_sensing(const pg_real x[${prefix}_NX], const pg_real u[${prefix}_NU], const pg_real xe[${prefix}_NE],
                     pg_real C[${prefix}_NYE * ${prefix}_NE], pg_real D[${prefix}_NYE * ${nzeta}]) {
    const casadi_real *arg[${sensing_sz_arg}];
    casadi_real *res[${sensing_sz_res}];
    casadi_int iw[${sensing_sz_iw}];
    casadi_real w[${sensing_sz_w}];
    casadi_real xr[NX], ur[NU], xer[NE], Cc[NYE * NE], Dc[NYE * NZETA];
    int i, j;
    if (!x || !u || !xe || !C || !D) return ${prefix}_NULL_POINTER;
    if (!pgrt_all_finite(x, NX) || !pgrt_all_finite(u, NU) || !pgrt_all_finite(xe, NE)) return ${prefix}_NONFINITE_INPUT;
    to_real(x, xr, NX);
    to_real(u, ur, NU);
    to_real(xe, xer, NE);
    arg[0] = xr;
    arg[1] = ur;
    arg[2] = xer;
    res[0] = Cc;
    res[1] = Dc;
    if (${prefix}_cs_sensing(arg, res, iw, w, 0)) return ${prefix}_SOLVER_FAILED;
    for (i = 0; i < NYE * NE; ++i) {
        if (!isfinite(Cc[i])) return ${prefix}_NONFINITE_INPUT; /* overflow: C and D are left unchanged */
    }
    for (i = 0; i < NYE * NZETA; ++i) {
        if (!isfinite(Dc[i])) return ${prefix}_NONFINITE_INPUT;
    }
    for (i = 0; i < NYE; ++i) { /* CasADi is column-major */
        for (j = 0; j < NE; ++j) C[i * NE + j] = (pg_real)Cc[j * NYE + i];
        for (j = 0; j < NZETA; ++j) D[i * NZETA + j] = (pg_real)Dc[j * NYE + i];
    }
    return ${prefix}_OK;
}

API void ${prefix}_get_info(const ${prefix}_workspace *ws, ${prefix}_info *info) {
    if (ws && info) *info = ws->info;
}

API int ${prefix}_get_plan(const ${prefix}_workspace *ws, pg_real u_plan[${prefix}_N * ${prefix}_NU]) {
    if (!ws || !u_plan) return ${prefix}_NULL_POINTER;
    if (!ws->has_plan || ws->steps_since != 0) return ${prefix}_INVALID_ARGUMENT;
    pgrt_copy(ws->useq, u_plan, N * NU);
    return ${prefix}_OK;
}

API const char *${prefix}_status_message(int status) {
    switch (status) {
${status_cases}
    default: return "unknown status";
    }
}

API const char *${prefix}_detail_message(int detail) {
    switch (detail) {
${detail_cases}
    default: return "unknown detail";
    }
}

API const char *${prefix}_problem_digest(void) { return "${digest}"; }

API const char *${prefix}_variant(void) { return "${label}"; }
