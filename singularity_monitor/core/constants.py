"""Configuration-independent constants of a chain for certified margins (docs/derivation.md §3).

The *elements* are every real joint of the chain and the six virtual joints tx..rz (eq. 6) of
every configured uncertainty location, in MarginModel order (``joint_names`` then
``virtual_names``). Along the chain they sit in the order: the virtual joints at the base, joint
1, the virtual joints after joint 1, joint 2, ... ; :attr:`ElementTable.key` encodes that order.

Twist norms (docs/derivation.md §3). A rotation element (revolute/continuous joint, r* virtual
joint)
has a twist (nu, omega) with ||omega|| = W = 1 and ||nu|| = W * (distance of its axis from the
origin of the frame the twist is written in). A translation element (prismatic joint, t* virtual
joint) has omega = 0 and ||nu|| = 1. Two frames are used:

* spatial: the base origin. Lambda_e bounds, over every configuration, the distance of a point of
  e's axis from the base origin: the sum of the link offsets ||t_m|| before it (fixed joints
  folded in) plus the travel of every translation element before it. A prismatic joint travels
  max(|lower|, |upper|) (no limit -> Lambda = inf -> no certificate, with a reason) and, inside
  an uncertainty box of scale s, a translation element e travels s w_e more. So
  Lambda_e(s) = Lambda0_e + s Lambda1_e, both from the same walk along the chain.
* end_effector: the tip point (J_ee = A(p) J, p the tip origin). Lambda_tip_e bounds the distance
  from e's axis to the tip: the same sum taken from e to the tip.

Bracket bounds (docs/derivation.md §3, eq. 12-13 with the sign erratum of docs/derivation.md §5):
||nu_[a,b]|| <= W_a V_b + W_b V_a, ||omega_[a,b]|| <= W_a W_b. For elements e <= f (chain order)
the second derivative d2J/de df (eq. 12, 15 differentiated once more) has, per column d:

* spatial: columns after both: [eps_e, [eps_f, xi_d]] (Jacobi identity), bounded per part by
  lin = W_e (W_f V_d + W_d V_f) + W_f W_d V_e, ang = W_e W_f W_d; other columns 0.
* end_effector (derived here from J_ee = A(p) J by the product rule, see
  :mod:`singularity_monitor.core.certified`): in tip-relative coordinates xi^_d = A(p) xi_d a
  rotation element upstream of d rotates xi^_d rigidly, a translation leaves it unchanged, and a
  column upstream of an element gains (omega_d x dp, 0), dp = nu^_e the tip velocity. So
  columns at or after f: lin = W_e W_f V^_d, ang = W_e W_f W_d; columns before f:
  lin = W_e W_d V^_f, ang = 0.

N_ef = sqrt(sum_d lin^2 [translation rows] + ang^2 [rotation rows]). lin is linear in the V's,
which are affine in s, so by the triangle inequality N_ef(s) <= N0_ef + s N1_ef with N0 from
Lambda0 and N1 = sqrt(sum_d lin(Lambda1)^2); the box's w^T N w <= b0 + s b1. K_e (the global
bound on ||dJ/de||_F, the Lipschitz constant of sigma_min along e, docs/derivation.md §1) from the
first-derivative columns: spatial lin = W_e V_d + W_d V_e, ang = W_e W_d for d after e;
end_effector lin = W_e V^_d, ang = W_e W_d for d at/after e, lin = W_d V^_e for d before e.
An element with K_e = 0 provably cannot change J (e.g. a geometry error after the last joint
with the spatial reference, or a translation with rows = rotation).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from singularity_monitor.core.chain import MAX_CHAIN_JOINTS, Chain
from singularity_monitor.core.elements import VIRTUAL_AXES, virtual_key
from singularity_monitor.errors import ModelError

__all__ = ["MAX_ELEMENTS", "ChainConstants", "ElementTable", "chain_constants", "element_table"]

#: Most elements of one model: every location of the longest chain accepted (7 n + 6). With it
#: each (E, E) float table below is at most 4 MB (docs/reliability.md, Model size).
MAX_ELEMENTS = 7 * MAX_CHAIN_JOINTS + 6

@dataclass(frozen=True)
class ElementTable:
    """The elements of a (chain, locations) pair, in MarginModel order."""

    names: tuple[str, ...]     # joint name, or "location/axis"
    key: np.ndarray            # (E,) int: position along the chain (smaller = nearer the base)
    rotation: np.ndarray       # (E,) bool: rotation element (else translation)
    joint: np.ndarray          # (E,) int: chain column of a real joint, -1 for virtual joints
    frame: np.ndarray          # (E,) int: frame index of a virtual joint's location, -1 for joints
    axis: np.ndarray           # (E,) int: 0..5 (tx..rz) for virtual joints, -1 for joints

    @property
    def size(self) -> int:
        return len(self.names)


def _m(a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """Elementwise product in which a zero factor wins over inf (0 x unbounded = 0)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        prod = a * b
        if not np.isnan(prod).any():  # no 0 x inf: the product is already right (fast path
            return prod               # for the (E, E) tables of a long chain)
        return np.where((a == 0.0) | (b == 0.0), 0.0, prod)


def element_table(chain: Chain, locations: Sequence[str]) -> ElementTable:
    """Elements of ``chain`` (real joints) and of the uncertainty chains at ``locations``."""
    if not bool(np.all(chain.is_real)):
        raise ModelError("certified margins need a chain of real joints only (virtual joints are "
                         "added through the uncertainty locations)")
    n = chain.n
    names, key, rot, joint, frame, axis = [], [], [], [], [], []
    for c, info in enumerate(chain.joints):
        names.append(info.name)
        key.append(7 * c + 6)
        rot.append(info.type != "prismatic")
        joint.append(c)
        frame.append(-1)
        axis.append(-1)
    for loc in locations:
        fi = chain.location_index(loc)
        if not 0 <= fi <= n:
            raise ModelError(f"location {loc!r} is outside the chain")
        for k, ax in enumerate(VIRTUAL_AXES):
            names.append(virtual_key(loc, ax))
            key.append(7 * fi + k)
            rot.append(k >= 3)
            joint.append(-1)
            frame.append(fi)
            axis.append(k)
    as_int = lambda v: np.array(v, dtype=np.int64)
    return ElementTable(tuple(names), as_int(key), np.array(rot, dtype=bool), as_int(joint),
                        as_int(frame), as_int(axis))


@dataclass(frozen=True)
class ChainConstants:
    """docs/derivation.md §3 constants for one (chain, locations, reference, rows).

    Arrays are indexed by element (MarginModel order). ``lam_base`` / ``lam_tip`` are Lambda0 and
    Lambda0_tip of rotation elements (0 for translations), with prismatic joints anywhere within
    their limits and no geometry error; ``N0`` (E, E) bounds ||d2J/de df||_F there; ``K`` (E,)
    bounds ||dJ/de||_F. :meth:`box` adds the growth with the travel of a box of scale s.
    """

    elements: ElementTable
    reference: str
    rows: str
    w: np.ndarray          # (E,) ||omega|| (1 for rotations, 0 for translations)
    lam_base: np.ndarray   # (E,)
    lam_tip: np.ndarray    # (E,)
    #: (E,) the farthest a prismatic joint's axis travels within its limits, as a length of
    #: the chain's (possibly scaled) unit: max |position| x ||nu|| (inf: no limits), else 0
    reach: np.ndarray
    N0: np.ndarray         # (E, E)
    K: np.ndarray          # (E,)
    cannot_change: np.ndarray  # (E,) bool: K_e == 0, the element provably cannot change J
    unlimited: tuple[str, ...]  # prismatic joints without limits
    _segments: tuple = ()   # (link offsets (n,), tip offset) for the walk
    #: (E,) ||nu|| of a translation element's twist (1, except a scaled chain's prismatic joints)
    tnorm: np.ndarray = field(default_factory=lambda: np.ones(0))
    #: (E,) max |position| of a prismatic joint in its own unit (metres, whatever the chain's
    #: length scale: joint positions are never scaled; inf: no limits), else 0. The box
    #: constants hold only while |q_c| <= limit_c (compare positions with this, not reach).
    limit: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def box(self, weights: np.ndarray) -> tuple[float, float, str | None]:
        """(b0, b1, reason): w^T N(s) w <= b0 + s b1 for the box |delta_e| <= s w_e.

        reason is None, or says why there is no certificate (b0 = inf): an unlimited prismatic
        joint that the box's second derivatives depend on.
        """
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.elements.size,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ModelError("box weights must be finite, >= 0, one per element")
        active = w > 0
        if not active.any():
            return 0.0, 0.0, None
        tnorm = self.tnorm if self.tnorm.shape == w.shape else np.ones_like(w)
        travel = np.where(self.elements.rotation, 0.0, w * tnorm)  # lengths moved in the box
        g_base, g_tip = _walk(self.elements, travel, self._segments, lengths=False)
        g = g_base if self.reference == "spatial" else g_tip
        v1 = np.where(self.elements.rotation, _m(self.w, g), 0.0)
        n1 = _second_bounds(self.elements, self.w, v1, self.reference, self.rows,
                            ang=False)[0]
        sub0 = self.N0[np.ix_(active, active)]
        if not np.isfinite(sub0).all():
            return math.inf, math.inf, (
                "the uncertainty box has no certificate: prismatic joint(s) "
                f"{', '.join(self.unlimited)} without position limits make the distance bound "
                "Lambda of docs/derivation.md §3 unbounded")
        wa = w[active]
        return float(wa @ sub0 @ wa), float(wa @ n1[np.ix_(active, active)] @ wa), None


def _walk(table: ElementTable, travel: np.ndarray, segments: tuple, lengths: bool = True
          ) -> tuple[np.ndarray, np.ndarray]:
    """Lambda and Lambda_tip of every rotation element by a walk along the chain.

    Link offsets (if ``lengths``) and the travel of translation elements are lengths; a
    rotation element's axis point sits after every length before it (Lambda) and before every
    length after it (Lambda_tip). Sort keys put the offset into joint c's frame after the
    virtual joints at frame c (keys 7c..7c+5) and before joint c (7c+6), the tip offset last.
    """
    seg, tip_seg = segments
    n = len(seg)
    E = table.size
    items = [(7 * c + 5.5, float(seg[c]) if lengths else 0.0, -1) for c in range(n)]
    items.append((7 * n + 6.5, float(tip_seg) if lengths else 0.0, -1))
    items += [(float(table.key[e]), float(travel[e]), e) for e in range(E)]
    items.sort(key=lambda it: it[0])
    lam_base, lam_tip = np.zeros(E), np.zeros(E)
    acc = 0.0
    for _, length, e in items:  # forward: inf after an unlimited prismatic joint stays inf
        if e >= 0 and table.rotation[e]:
            lam_base[e] = acc
        acc += length
    acc = 0.0
    for _, length, e in reversed(items):  # backward, so that no inf - inf appears
        if e >= 0 and table.rotation[e]:
            lam_tip[e] = acc
        acc += length
    return lam_base, lam_tip


def _column_sums(w: np.ndarray, v: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """Sums over the chain's columns (the first ``n`` elements, in chain order), each indexed
    by i = 0..n: ``vv``, ``wv``, ``ww`` over the columns d >= i of V_d^2, W_d V_d, W_d^2, and
    ``ww_before`` over d < i of W_d^2. Every term is >= 0, so inf stays inf (no subtraction)."""
    wd, vd = w[:n], v[:n]

    def suffix(x: np.ndarray) -> np.ndarray:
        out = np.zeros(n + 1)
        out[:n] = np.cumsum(x[::-1])[::-1]
        return out

    ww = _m(wd, wd)
    before = np.zeros(n + 1)
    before[1:] = np.cumsum(ww)
    return {"vv": suffix(_m(vd, vd)), "wv": suffix(_m(wd, vd)), "ww": suffix(ww),
            "ww_before": before}


def _second_bounds(table: ElementTable, w: np.ndarray, v: np.ndarray, reference: str,
                   rows: str, ang: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(N (E, E), K (E,)) from per-element bounds W (``w``) and V (``v``) (module docstring).

    With ``ang=False`` the rotation-row parts are left out (used for the growth N1, whose
    angular parts do not grow with travel).

    Memory O(E^2), time O(E^2 + E n) (issue 16: the per-column (E, E, n) table of the direct
    sum was 2 GB at 100 joints). The column sum of N_ef^2 is expanded so that only sums over
    columns remain, and those are suffix sums over the chain's columns (columns are in chain
    order, so "d after f" is "d >= the first column after f"). For e at or before f:

    * spatial, lin_d = A V_d + B W_d with A = W_e W_f, B = W_e V_f + W_f V_e, ang_d = A W_d:
      sum_{d after f} lin_d^2 = A^2 S_vv + 2 A B S_vw + B^2 S_ww, sum ang_d^2 = A^2 S_ww;
    * end_effector, d at/after f: lin_d = A V_d, ang_d = A W_d; d before f:
      lin_d = W_e V_f W_d: sum lin^2 = A^2 S_vv(>= f) + (W_e V_f)^2 S_ww(< f),
      sum ang^2 = A^2 S_ww(>= f).

    Every term is >= 0 (no cancellation: the result equals the direct sum to a few ulps,
    test/test_model_size.py) and a zero factor wins over inf, as in the direct sum.
    """
    n = int((table.joint >= 0).sum())
    lin_rows = rows in ("full", "translation")
    ang_rows = ang and rows in ("full", "rotation")
    key = table.key
    sums = _column_sums(w, v, n)
    cuts = key[:n]  # the chain columns' keys, increasing
    e1, d1 = w[:, None], w[None, :n]
    v1e, v1d = v[:, None], v[None, :n]
    k1e, k1d = key[:, None], key[None, :n]

    def norm1(lin: np.ndarray, angular: np.ndarray, keep: np.ndarray) -> np.ndarray:
        s = np.zeros(np.broadcast_shapes(lin.shape, angular.shape, keep.shape))
        if lin_rows:
            s = s + _m(lin, lin)
        if ang_rows:
            s = s + _m(angular, angular)
        return np.sqrt(np.where(keep, s, 0.0).sum(axis=1))

    upper = key[:, None] <= key[None, :]  # e at or before f, in chain order
    wa = _m(w[:, None], w[None, :])       # A = W_e W_f (symmetric)
    a2 = _m(wa, wa)
    if reference == "spatial":
        # dJ/de, column d after e: [eps_e, xi_d]  (E x n: no cube)
        K = norm1(_m(e1, v1d) + _m(d1, v1e), _m(e1, d1), k1d > k1e)
        # columns after both e and f: d >= the first column after the later of the two
        first = np.searchsorted(cuts, key, side="right")
        p = np.maximum(first[:, None], first[None, :])
        b = _m(w[:, None], v[None, :]) + _m(v[:, None], w[None, :])
        total = np.zeros((table.size, table.size))
        if lin_rows:
            total = total + (_m(a2, sums["vv"][p]) + 2.0 * _m(_m(wa, b), sums["wv"][p])
                             + _m(_m(b, b), sums["ww"][p]))
        if ang_rows:
            total = total + _m(a2, sums["ww"][p])
        return np.sqrt(total), K
    down = k1d >= k1e
    lin1 = np.where(down, _m(e1, v1d), _m(d1, v1e))
    K = norm1(lin1, np.where(down, _m(e1, d1), 0.0), np.ones_like(down))
    # the formulas hold for e at or before f: N_up[e, f] for that order, then mirrored
    at_f = np.searchsorted(cuts, key, side="left")[None, :]  # first column at or after f
    total = np.zeros((table.size, table.size))
    if lin_rows:
        wv = _m(w[:, None], v[None, :])  # W_e V_f
        total = total + _m(a2, sums["vv"][at_f]) + _m(_m(wv, wv), sums["ww_before"][at_f])
    if ang_rows:
        total = total + _m(a2, sums["ww"][at_f])
    N = np.sqrt(total)
    return np.where(upper, N, N.T), K


def chain_constants(chain: Chain, locations: Sequence[str], reference: str, rows: str
                    ) -> ChainConstants:
    """Lambda0, N0_ef and K_e of docs/derivation.md §3 for a chain and its uncertainty locations."""
    if reference not in ("spatial", "end_effector"):
        raise ModelError(f"reference must be spatial or end_effector, got {reference!r}")
    if rows not in ("full", "translation", "rotation"):
        raise ModelError(f"rows must be full, translation or rotation, got {rows!r}")
    table = element_table(chain, locations)
    if table.size > MAX_ELEMENTS:  # the (E, E) tables below: memory bounded before they exist
        raise ModelError(f"{table.size} elements (joints and virtual joints) are over the limit "
                         f"of {MAX_ELEMENTS} (docs/reliability.md, Model size)")
    n = chain.n
    origins = np.vstack([np.zeros(3), chain.frames[:, :3, 3]])  # base, then joint frames at 0
    segments = (np.linalg.norm(np.diff(origins, axis=0), axis=1),  # ||t_m||, fixed joints folded
                float(np.linalg.norm(chain.tip[:3, 3] - origins[-1])))
    reach = np.zeros(table.size)
    limit = np.zeros(table.size)
    unlimited = []
    for c in range(n):
        info = chain.joints[c]
        if info.type == "prismatic":
            limit[c] = max(abs(info.lower), abs(info.upper))
            reach[c] = limit[c] * float(np.linalg.norm(chain.twists[c, :3]))
            if not math.isfinite(reach[c]):
                unlimited.append(info.name)
    lam_base, lam_tip = _walk(table, reach, segments)
    w = np.where(table.rotation, 1.0, 0.0)
    lam = lam_base if reference == "spatial" else lam_tip
    # V = W Lambda for rotations; for translations the norm of the twist: 1 for a unit axis,
    # another value for a prismatic joint of a chain whose lengths were scaled (length_scale)
    tnorm = np.ones(table.size)
    tnorm[:n] = np.linalg.norm(chain.twists[:, :3], axis=1)
    v = np.where(table.rotation, _m(w, lam), tnorm)
    N0, K = _second_bounds(table, w, v, reference, rows)
    return ChainConstants(elements=table, reference=reference, rows=rows, w=w,
                          lam_base=lam_base, lam_tip=lam_tip, reach=reach, N0=N0, K=K,
                          cannot_change=K == 0.0, unlimited=tuple(unlimited),
                          _segments=segments, tnorm=tnorm, limit=limit)
