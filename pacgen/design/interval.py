"""Interval arithmetic over CasADi SX functions, and a branch and bound on a polytope with it.

The design's sampled checks ((23a), theta_Lambda of (23b)) are evidence at points; this module
turns them into bounds that hold on the whole terminal domain Z_f. An SX function is evaluated
instruction by instruction on boxes (numpy arrays of lower and upper ends, many boxes at once),
every result rounded outward by one unit in the last place (the IEEE operations +, -, *, /, sqrt
are correctly rounded; the library functions exp, log, tanh, sin, cos, pow get a few units more),
so the interval computed contains the function's value at every point of the box. An operation
the evaluator does not know raises :class:`Unsupported`: the caller then keeps the sampled check
alone and says so.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

_LIBM_ULPS = 4.0 * np.finfo(float).eps   # relative widening of the library functions' results


class Unsupported(Exception):
    """The SX function uses an operation without an interval rule."""


def _out(lo, hi):
    """One ulp outward (IEEE operations are correctly rounded)."""
    return np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf)


def _libm(lo, hi):
    """A few ulps outward, for library functions that are accurate but not correctly rounded."""
    lo2 = lo - _LIBM_ULPS * np.abs(lo) - 1e-300
    hi2 = hi + _LIBM_ULPS * np.abs(hi) + 1e-300
    return _out(lo2, hi2)


def _mul(al, ah, bl, bh):
    c = np.stack([al * bl, al * bh, ah * bl, ah * bh])
    c = np.where(np.isnan(c), 0.0, c)         # 0 * inf inside a box that reaches infinity
    return _out(c.min(0), c.max(0))


def _sq(l, h):
    lo = np.where(l >= 0, l * l, np.where(h <= 0, h * h, 0.0))
    hi = np.maximum(l * l, h * h)
    return _out(lo, hi)


def _inv(l, h):
    has0 = (l <= 0) & (h >= 0)
    with np.errstate(divide="ignore"):
        lo = np.where(has0, -np.inf, 1.0 / h)
        hi = np.where(has0, np.inf, 1.0 / l)
    return _out(lo, hi)


def _constpow(l, h, c):
    """x^c for a constant c (the same at every box)."""
    if float(c).is_integer():
        k = int(c)
        if k == 0:
            return np.ones_like(l), np.ones_like(h)
        if k < 0:
            il, ih = _inv(l, h)
            return _constpow(il, ih, -k)
        if k % 2 == 0:
            al = np.where(l >= 0, l, np.where(h <= 0, -h, 0.0))
            ah = np.maximum(np.abs(l), np.abs(h))
            return _libm(al ** k, ah ** k)
        return _libm(l ** k, h ** k)
    l0 = np.maximum(l, 0.0)                    # a real power of a negative base is NaN in CasADi too
    h0 = np.maximum(h, 0.0)
    with np.errstate(divide="ignore"):
        if c > 0:
            return _libm(l0 ** c, h0 ** c)
        return _libm(np.where(h0 > 0, h0 ** c, np.inf), np.where(l0 > 0, l0 ** c, np.inf))


def _periodic(l, h, f):
    """sin / cos: the value at the midpoint with the Lipschitz constant 1, within [-1, 1]."""
    mid, rad = 0.5 * (l + h), 0.5 * (h - l)
    v = f(mid)
    lo, hi = _libm(np.maximum(v - rad, -1.0), np.minimum(v + rad, 1.0))
    return _out(lo - np.abs(rad) * 1e-15, hi + np.abs(rad) * 1e-15)


_MONOTONE = {ca.OP_EXP: np.exp, ca.OP_TANH: np.tanh, ca.OP_ATAN: np.arctan}
_RULES = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_NEG,
          ca.OP_TWICE, ca.OP_SQ, ca.OP_INV, ca.OP_SQRT, ca.OP_FABS, ca.OP_LOG, ca.OP_SIN, ca.OP_COS,
          ca.OP_FMIN, ca.OP_FMAX, ca.OP_CONSTPOW, ca.OP_POW, ca.OP_ASSIGN, *_MONOTONE}


class IntervalFunction:
    """An SX ``ca.Function``'s algorithm replayed on intervals, over many boxes at once."""

    def __init__(self, f: ca.Function):
        if not f.is_a("SXFunction"):
            raise Unsupported(f"{f.name()} is not an SX function")
        self.f = f
        self.program = []
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            if op not in _RULES:
                raise Unsupported(f"no interval rule for CasADi operation {op} in {f.name()}")
            const = f.instruction_constant(k) if op == ca.OP_CONST else None
            self.program.append((op, f.instruction_input(k), f.instruction_output(k), const))
        self.n_work = f.sz_w()
        self.out_shapes = [f.size_out(i) for i in range(f.n_out())]
        self.out_nnz = [f.nnz_out(i) for i in range(f.n_out())]
        self.out_dense = [f.sparsity_out(i).is_dense() for i in range(f.n_out())]

    def __call__(self, lo: list, hi: list):
        """lo, hi: per input an array (boxes, nnz of the input); returns per output (lo, hi) arrays
        (boxes, nnz of the output), in the output's nonzero order."""
        n = lo[0].shape[0]
        wl = [None] * max(self.n_work, 1)
        wh = [None] * max(self.n_work, 1)
        outs = [(np.zeros((n, k)), np.zeros((n, k))) for k in self.out_nnz]
        for op, ins, outi, const in self.program:
            if op == ca.OP_INPUT:
                wl[outi[0]], wh[outi[0]] = lo[ins[0]][:, ins[1]], hi[ins[0]][:, ins[1]]
                continue
            if op == ca.OP_OUTPUT:
                outs[outi[0]][0][:, outi[1]] = wl[ins[0]]
                outs[outi[0]][1][:, outi[1]] = wh[ins[0]]
                continue
            if op == ca.OP_CONST:
                wl[outi[0]] = wh[outi[0]] = np.full(n, const)
                continue
            a = (wl[ins[0]], wh[ins[0]]) if ins else None
            b = (wl[ins[1]], wh[ins[1]]) if len(ins) > 1 else None
            wl[outi[0]], wh[outi[0]] = self._op(op, a, b, ins)
        return outs

    def _op(self, op, a, b, ins):
        al, ah = a
        if op == ca.OP_ADD:
            return _out(al + b[0], ah + b[1])
        if op == ca.OP_SUB:
            return _out(al - b[1], ah - b[0])
        if op == ca.OP_MUL:
            return _mul(al, ah, b[0], b[1])
        if op == ca.OP_DIV:
            il, ih = _inv(*b)
            return _mul(al, ah, il, ih)
        if op == ca.OP_NEG:
            return -ah, -al
        if op == ca.OP_TWICE:
            return 2.0 * al, 2.0 * ah
        if op == ca.OP_SQ:
            return _sq(al, ah)
        if op == ca.OP_INV:
            return _inv(al, ah)
        if op == ca.OP_SQRT:
            return _out(np.sqrt(np.maximum(al, 0.0)), np.sqrt(np.maximum(ah, 0.0)))
        if op == ca.OP_FABS:
            lo = np.where(al >= 0, al, np.where(ah <= 0, -ah, 0.0))
            return lo, np.maximum(np.abs(al), np.abs(ah))
        if op in _MONOTONE:
            return _libm(_MONOTONE[op](al), _MONOTONE[op](ah))
        if op == ca.OP_LOG:
            with np.errstate(divide="ignore", invalid="ignore"):
                return _libm(np.where(al > 0, np.log(np.maximum(al, 1e-300)), -np.inf),
                             np.where(ah > 0, np.log(np.maximum(ah, 1e-300)), -np.inf))
        if op == ca.OP_SIN:
            return _periodic(al, ah, np.sin)
        if op == ca.OP_COS:
            return _periodic(al, ah, np.cos)
        if op == ca.OP_FMIN:
            return np.minimum(al, b[0]), np.minimum(ah, b[1])
        if op == ca.OP_FMAX:
            return np.maximum(al, b[0]), np.maximum(ah, b[1])
        if op in (ca.OP_CONSTPOW, ca.OP_POW) and np.all(b[0] == b[1]) and np.all(b[0] == b[0][0]):
            return _constpow(al, ah, float(b[0][0]))
        if op == ca.OP_ASSIGN:
            return al, ah
        raise Unsupported(f"no interval rule for CasADi operation {op}")


# ----------------------------------------------------------------------------- boxes in a polytope

def contract(H, h, lo, hi, passes=2):
    """Shrink boxes [lo, hi] (boxes x dim) to what the polytope H y <= h allows (bound
    propagation on each row, rounded outward); returns the new ends and a mask of boxes the
    polytope certainly misses."""
    Hp, Hm = np.maximum(H, 0.0), np.minimum(H, 0.0)
    slack = 1e-12 * (1.0 + np.abs(h))
    empty = np.zeros(lo.shape[0], bool)
    for _ in range(passes):
        row_min = lo @ Hp.T + hi @ Hm.T                        # (boxes, rows)
        empty |= np.any(row_min > h + slack, axis=1)
        for j in range(H.shape[1]):
            c = H[:, j]
            pos, neg = c > 1e-12, c < -1e-12
            rest = row_min - np.where(c > 0, c * lo[:, [j]], c * hi[:, [j]])
            room = (h + slack) - rest                           # c_j y_j <= room
            if pos.any():
                ub = np.min(room[:, pos] / c[pos], axis=1)
                hi[:, j] = np.minimum(hi[:, j], np.nextafter(ub, np.inf))
            if neg.any():
                lb = np.max(room[:, neg] / c[neg], axis=1)
                lo[:, j] = np.maximum(lo[:, j], np.nextafter(lb, -np.inf))
            row_min = lo @ Hp.T + hi @ Hm.T
        empty |= np.any(lo > hi, axis=1)
    return lo, hi, empty


@dataclasses.dataclass
class Proof:
    """Outcome of a branch and bound: ``proven`` when every box of the polytope passed."""

    proven: bool
    boxes: int                # boxes tested
    open_boxes: int           # boxes left unproven when the budget ran out (0 when proven)
    open_share: float         # their share of the starting box's volume (an upper bound)
    note: str = ""
    witnesses: np.ndarray | None = None  # points where the property is false, when found


def branch_and_bound(H, h, lo, hi, test, max_boxes=200_000, batch=4_096, witness=None, max_witnesses=64):
    """Prove ``test`` on every point of {y : H y <= h} inside [lo, hi].

    ``test(lo, hi)`` gets boxes (rows) and returns a mask of those it proves for all their points,
    or (mask, scores): scores (boxes x sides) rank the sides to split, from what the test computed
    anyway (by default the side's width relative to the starting box). Unproven boxes are halved
    along their highest-scored side until every box is proven, outside the polytope, or
    ``max_boxes`` were tested. ``witness(points)``, where given, marks the centers of
    unproven boxes at which the property is false; the search then stops with those points."""
    width0 = np.maximum(hi - lo, 1e-300)
    vol0 = float(np.prod(width0))
    queue_lo, queue_hi = [np.atleast_2d(lo).astype(float)], [np.atleast_2d(hi).astype(float)]
    tested = 0
    while queue_lo:
        L = np.vstack(queue_lo)
        U = np.vstack(queue_hi)
        queue_lo, queue_hi = [], []
        L, U, empty = contract(H, h, L.copy(), U.copy())
        L, U = L[~empty], U[~empty]
        if not len(L):
            break
        if tested + len(L) > max_boxes:
            share = float(np.sum(np.prod(np.maximum(U - L, 0.0), axis=1))) / vol0
            return Proof(False, tested, len(L), min(share, 1.0), "box budget spent")
        out = [test(L[i:i + batch], U[i:i + batch]) for i in range(0, len(L), batch)]
        scored = isinstance(out[0], tuple)
        ok = np.concatenate([o[0] for o in out] if scored else out)
        score = np.vstack([o[1] for o in out])[~ok] if scored else None
        tested += len(L)
        L, U = L[~ok], U[~ok]
        if not len(L):
            break
        if witness is not None:
            cen = 0.5 * (L + U)
            inside = np.all(cen @ H.T <= h, axis=1)
            bad = np.zeros(len(L), bool)
            if inside.any():
                bad[inside] = witness(cen[inside])
            if bad.any():
                share = float(np.sum(np.prod(U - L, axis=1))) / vol0
                return Proof(False, tested, len(L), min(share, 1.0), "false at points of the set",
                             cen[bad][:max_witnesses])
        if score is None:
            score = (U - L) / width0
        k = np.argmax(score, axis=1)
        mid = 0.5 * (L[np.arange(len(L)), k] + U[np.arange(len(L)), k])
        U1 = U.copy()
        U1[np.arange(len(L)), k] = mid
        L2 = L.copy()
        L2[np.arange(len(L)), k] = mid
        queue_lo += [L, L2]
        queue_hi += [U1, U]
    return Proof(True, tested, 0, 0.0)


def bound_max(f: IntervalFunction, H, h, lo, hi, threshold, max_boxes=200_000) -> Proof:
    """Prove f(y) <= threshold on {H y <= h} within [lo, hi] (f scalar, one input y)."""
    def test(L, U):
        return f([L], [U])[0][1][:, 0] <= threshold

    return branch_and_bound(H, h, lo, hi, test, max_boxes)
