/* Estimator (20), sensing model (19b), diagnostics and status texts: the part of the public API
 * that is the same for every backend (appended to each backend's glue by pacgen). */

API int ${P}_estimate(${P}_workspace *ws, const double x[${P}_NX], const double u[${P}_NU],
                      const double y_e[${P}_NYE], double mu_e[${P}_NE], double Sigma_e[${P}_NE * ${P}_NE]) {
    double mu_n[NE], S_n[NE * NE];
    int reason, i, j;
    if (!ws || !x || !u || !y_e || !mu_e || !Sigma_e) return ${P}_NULL_POINTER;
    if (!pgrt_all_finite(u, NU) || !pgrt_all_finite(y_e, NYE)) return ${P}_NONFINITE_INPUT;
    reason = pgrt_check_inputs(x, NX, mu_e, NE, Sigma_e);
    if (reason) return reason;
    ws->arg[0] = x;
    ws->arg[1] = u;
    ws->arg[2] = y_e;
    ws->arg[3] = mu_e;
    ws->arg[4] = Sigma_e; /* symmetric: column-major equals row-major */
    ws->res[0] = mu_n;
    ws->res[1] = S_n;
    if (call(${prefix}_cs_estimator, ws)) return ${P}_SOLVER_FAILED;
    if (!pgrt_all_finite(mu_n, NE) || !pgrt_all_finite(S_n, NE * NE)) return ${P}_NONFINITE_INPUT;
    pgrt_copy(mu_n, mu_e, NE);
    for (i = 0; i < NE; ++i) {
        for (j = 0; j < NE; ++j) Sigma_e[i * NE + j] = 0.5 * (S_n[i * NE + j] + S_n[j * NE + i]);
    }
    return ${P}_OK;
}

API int ${P}_sensing(const double x[${P}_NX], const double u[${P}_NU], const double xe[${P}_NE],
                     double C[${P}_NYE * ${P}_NE], double D[${P}_NYE * ${nzeta}]) {
    const casadi_real *arg[${sensing_sz_arg}];
    casadi_real *res[${sensing_sz_res}];
    casadi_int iw[${sensing_sz_iw}];
    casadi_real w[${sensing_sz_w}];
    double Cc[NYE * NE], Dc[NYE * NZ];
    int i, j;
    if (!x || !u || !xe || !C || !D) return ${P}_NULL_POINTER;
    arg[0] = x;
    arg[1] = u;
    arg[2] = xe;
    res[0] = Cc;
    res[1] = Dc;
    if (${prefix}_cs_sensing(arg, res, iw, w, 0)) return ${P}_SOLVER_FAILED;
    for (i = 0; i < NYE; ++i) { /* CasADi is column-major */
        for (j = 0; j < NE; ++j) C[i * NE + j] = Cc[j * NYE + i];
        for (j = 0; j < NZ; ++j) D[i * NZ + j] = Dc[j * NYE + i];
    }
    return ${P}_OK;
}

API void ${P}_get_info(const ${P}_workspace *ws, ${P}_info *info) {
    if (ws && info) *info = ws->info;
}

API const char *${P}_status_message(int status) {
    switch (status) {
${status_cases}
    default: return "unknown status";
    }
}
