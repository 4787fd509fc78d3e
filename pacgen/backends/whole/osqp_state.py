"""OSQP's generated workspace split into constant data (flash) and a caller-owned solver state.

OSQP's code generation (embedded mode 2) writes every array and struct of its solver as a mutable
global, so the library's solver data would be one static copy shared by all workspaces (no two
controllers of one library in two threads) and its constant index arrays would sit in RAM. All of
OSQP's functions reach their data only through the ``OSQPSolver *`` they are given, so the same
code runs on a copy of that struct graph anywhere. This module rewrites the generated
``<prefix>_osqp_workspace.{c,h}``:

* arrays the solver never writes (below, ``CONSTANT``) become ``static const``;
* every other array and every struct becomes a member of ``<prefix>_osqp_state``, a struct the
  rti glue embeds in the caller's workspace (as an aligned block of ``state_words`` 8-byte words,
  so the public header needs no OSQP type; the glue checks the size at compile time);
* ``<prefix>_osqp_bind(state)`` fills a state: zeroes it, copies the initial values of the arrays
  that need them (kept ``static const``), rebuilds the struct graph with pointers into the state
  (constant arrays through a cast: never written), and factorizes the KKT matrix once, so the
  factor L, D need no initial copy.

Which arrays are constant follows from OSQP 1.1.3's sources for the calls the rti glue makes
(``osqp_update_data_mat`` with A only, ``osqp_update_data_vec``, ``osqp_warm_start``,
``osqp_solve``; scaling and adaptive rho off): P is never updated; the CSC patterns of A, P and the
KKT matrix, the permutation, the index maps into the KKT matrix and the elimination tree with its
column counts are read only (``QDLDL_factor`` takes ``Lnz`` and ``etree`` const). Writes: A's
values, q, l, u, the KKT values, L (``Lp`` too), D, Dinv, rho and constraint types (changed by
``osqp_update_data_vec`` when a row's type changes), iterates, solution, info and the settings the
glue sets per QP.
"""

from __future__ import annotations

import re
from pathlib import Path

from pacgen.errors import SolverError

# Arrays never written by the solver (names after "<prefix>_osqp_").
CONSTANT = ("data_P_csc_p", "data_P_csc_i", "data_P_csc_x", "data_A_csc_p", "data_A_csc_i", "linsys_P",
            "linsys_KKT_p", "linsys_KKT_i", "linsys_PtoKKT", "linsys_AtoKKT", "linsys_rhotoKKT",
            "linsys_etree", "linsys_Lnz")
# Arrays whose initial values are never read: written in full before any read (q, l, u by
# osqp_update_data_vec; x, y, z by osqp_warm_start), or by the factorization in bind (L, D, Dinv).
NO_INITIAL = ("data_q_val", "data_l_val", "data_u_val", "work_x_val", "work_y_val", "work_z_val",
              "linsys_L_p", "linsys_L_i", "linsys_L_x", "linsys_D", "linsys_Dinv")

_COMMENT = re.compile(r"/\*.*?\*/", re.S)
_INCLUDE = re.compile(r"^#include .*$", re.M)
_STATEMENT = re.compile(r"^(?P<type>\w+)\s+(?P<name>\w+)(?:\[(?P<n>\d+)\])?\s*(?:=\s*\{(?P<body>.*?)\n\})?;",
                        re.S | re.M)


def _parse(text: str) -> list:
    """(type, name, length or None, initializer body or None) of every top-level definition."""
    stripped = _INCLUDE.sub("", _COMMENT.sub("", text))
    out = [(m["type"], m["name"], None if m["n"] is None else int(m["n"]), m["body"])
           for m in _STATEMENT.finditer(stripped)]
    if _STATEMENT.sub("", stripped).strip():
        raise SolverError("unexpected OSQP codegen output: the workspace has definitions pacgen does not know")
    return out


def const_message_tables(osqp_dir: Path) -> None:
    """OSQP's status and error message tables (arrays of string pointers, never written) made const."""
    edits = {"src/error.c": "OSQP_ERROR_MESSAGE", "src/auxil.c": "OSQP_STATUS_MESSAGE"}
    for rel, table in [*edits.items(), ("inc/public/osqp_api_constants.h", "OSQP_STATUS_MESSAGE"),
                       ("inc/public/osqp_api_constants.h", "OSQP_ERROR_MESSAGE")]:
        path = osqp_dir / rel
        text, n = re.subn(r"const char\s*\*\s*" + table + r"\[\]", f"const char *const {table}[]", path.read_text())
        if n != 1:
            raise SolverError(f"unexpected OSQP sources: {table} in {rel}")
        path.write_text(text)


def rewrite(osqp_dir: Path, prefix: str, elsize: dict) -> int:
    """Rewrite ``<prefix>_osqp_workspace.{c,h}`` in ``osqp_dir``; returns the state's size bound in
    8-byte words. ``elsize`` maps OSQP's scalar types (OSQPFloat, OSQPInt, ...) to their bytes."""
    pre = f"{prefix}_osqp_"
    c_path, h_path = osqp_dir / f"{prefix}_osqp_workspace.c", osqp_dir / f"{prefix}_osqp_workspace.h"
    defs = _parse(c_path.read_text())
    names = {name for _, name, _, _ in defs}
    if f"{pre}solver" not in names or any(pre + k not in names for k in CONSTANT):
        raise SolverError("unexpected OSQP codegen output: the solver or a constant array is missing")
    const = {pre + k for k in CONSTANT}
    types = {name: t for t, name, _, _ in defs}

    def ref(m):
        word = m.group(0)
        if word in const:
            return f"({types[word]} *){word}"
        return f"s->{word}" if word in names else word

    ident = re.compile(r"\b[A-Za-z_]\w*\b")
    data, members, copies, binds = [], [], [], []
    words = 0
    for t, name, n, body in defs:
        if n is not None:
            if t not in elsize:
                raise SolverError(f"unexpected OSQP codegen output: array type {t}")
            words += -(-n * elsize[t] // 8)
            if name in const:
                data.append(f"static const {t} {name}[{n}] = {{{body}\n}};")
                words -= -(-n * elsize[t] // 8)
                continue
            members.append(f"    {t} {name}[{n}];")
            if body is not None and name[len(pre):] not in NO_INITIAL:
                data.append(f"static const {t} {name}_init[{n}] = {{{body}\n}};")
                copies.append(f"    memcpy(s->{name}, {name}_init, sizeof s->{name});")
        else:
            if body is None:
                raise SolverError(f"unexpected OSQP codegen output: struct {name} without initializer")
            entries = [e.strip() for e in body.strip().rstrip(",").split(",\n")]
            if any(re.search(r"&\s*" + re.escape(c) + r"\b", body) for c in const):
                raise SolverError("unexpected OSQP codegen output: the address of a constant array is taken")
            members.append(f"    {t} {name};")
            binds.append(f"    s->{name} = ({t}){{\n        " + ",\n        ".join(ident.sub(ref, e) for e in entries)
                         + "\n    };")
            # a struct bound: 8 bytes per initializer entry, strings (OSQPInfo's status) 32 more, padding
            words += len(entries) + 4 * body.count('"') // 2 + 1
    header = f"""/*
 * OSQP's solver workspace for {prefix}, rewritten by pacgen (pacgen/backends/osqp_state.py): the
 * mutable part is {pre}state, which the caller's workspace holds; {pre}bind fills one.
 */
#ifndef {pre.upper()}STATE_H
#define {pre.upper()}STATE_H

#include "types.h"
#include "algebra_impl.h"
#include "qdldl_interface.h"

typedef struct {{
{chr(10).join(members)}
}} {pre}state;

/* Fill *s: initial values, the struct graph with pointers into *s, the KKT factorization.
 * Returns 0, or OSQP's nonzero code when the factorization failed. */
OSQPInt {pre}bind({pre}state *s);

#endif
"""
    source = f"""/*
 * OSQP's solver workspace for {prefix}, rewritten by pacgen (pacgen/backends/osqp_state.py) from
 * OSQP's code generation: constant arrays (never written by the solver) and the initial values of
 * the mutable ones are const (flash); the mutable part lives in the caller's {pre}state.
 */
#include <string.h>
#include "osqp.h"
#include "{prefix}_osqp_workspace.h"

{chr(10).join(data)}

OSQPInt {pre}bind({pre}state *s) {{
    memset(s, 0, sizeof *s);
{chr(10).join(copies)}
{chr(10).join(binds)}
    /* the factor L, D of the KKT matrix at the initial A (every A value rewritten by itself) */
    return osqp_update_data_mat(&s->{pre}solver, OSQP_NULL, OSQP_NULL, 0, s->{pre}data_A_csc_x, OSQP_NULL,
                                s->{pre}data_A_csc.nzmax);
}}
"""
    c_path.write_text(source)
    h_path.write_text(header)
    return words
