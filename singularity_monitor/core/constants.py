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

from singularity_monitor.core.elements import VIRTUAL_AXES, virtual_key
from singularity_monitor.errors import ModelError

__all__ = ["ChainConstants", "ElementTable", "chain_constants", "element_table"]

@dataclass(frozen=True)
class ElementTable:
    """The elements of a (chain, locations) pair, in MarginModel order."""

    names: tuple[str, ...]     # joint name, or "location/axis"
    key: np.ndarray            # (E,) int: position along the chain (smaller = nearer the base)
    rotation: np.ndarray       # (E,) bool: rotation element (else translation)
    joint: np.ndarray          # (E,) int: chain column of a real joint, -1 for virtual joints
    frame: np.ndarray          # (E,) int: frame index of a virtual joint's location, -1 for joints
    axis: np.ndarray           # (E,) int: 0..5 (tx..rz) for virtual joints, -1 for joints
    first_after: np.ndarray    # (E,) int: first chain column an element moves (spatial)

    @property
    def size(self) -> int:
        return len(self.names)


def _m(a, b):
    """Elementwise product in which a zero factor wins over inf (0 x unbounded = 0)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.where((a == 0.0) | (b == 0.0), 0.0, a * b)


def element_table(chain, locations: Sequence[str]) -> ElementTable:
    """Elements of ``chain`` (real joints) and of the uncertainty chains at ``locations``."""
    if not bool(np.all(chain.is_real)):
        raise ModelError("certified margins need a chain of real joints only (virtual joints are "
                         "added through the uncertainty locations)")
    n = chain.n
    names, key, rot, joint, frame, axis, first = [], [], [], [], [], [], []
    for c, info in enumerate(chain.joints):
        names.append(info.name)
        key.append(7 * c + 6)
        rot.append(info.type != "prismatic")
        joint.append(c)
        frame.append(-1)
        axis.append(-1)
        first.append(c + 1)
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
            first.append(fi)
    as_int = lambda v: np.array(v, dtype=np.int64)
    return ElementTable(tuple(names), as_int(key), np.array(rot, dtype=bool), as_int(joint),
                        as_int(frame), as_int(axis), as_int(first))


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


def _second_bounds(table: ElementTable, w: np.ndarray, v: np.ndarray, reference: str,
                   rows: str, ang: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(N (E, E), K (E,)) from per-element bounds W (``w``) and V (``v``) (module docstring).

    With ``ang=False`` the rotation-row parts are left out (used for the growth N1, whose
    angular parts do not grow with travel).
    """
    n = int((table.joint >= 0).sum())
    lin_rows = rows in ("full", "translation")
    ang_rows = ang and rows in ("full", "rotation")
    key = table.key

    def norm(lin: np.ndarray, angular: np.ndarray, keep: np.ndarray, axis: int) -> np.ndarray:
        s = np.zeros(np.broadcast_shapes(lin.shape, angular.shape, keep.shape))
        if lin_rows:
            s = s + _m(lin, lin)
        if ang_rows:
            s = s + _m(angular, angular)
        return np.sqrt(np.where(keep, s, 0.0).sum(axis=axis))

    # element e -> [:, None, None], f -> [None, :, None], column d -> [None, None, :]
    we, wf, wd = w[:, None, None], w[None, :, None], w[None, None, :n]
    ve, vf, vd = v[:, None, None], v[None, :, None], v[None, None, :n]
    kf, kd = key[None, :, None], key[None, None, :n]
    e1, d1 = w[:, None], w[None, :n]
    v1e, v1d = v[:, None], v[None, :n]
    k1e, k1d = key[:, None], key[None, :n]
    if reference == "spatial":
        # dJ/de, column d after e: [eps_e, xi_d]
        K = norm(_m(e1, v1d) + _m(d1, v1e), _m(e1, d1), k1d > k1e, axis=1)
        # d2J/de df for e at or before f, column d after both: [eps_e, [eps_f, xi_d]]
        lin = _m(we, _m(wf, vd) + _m(wd, vf)) + _m(_m(wf, wd), ve)
        N = norm(lin, _m(_m(we, wf), wd), kd > kf, axis=2)
    else:
        down = k1d >= k1e
        lin1 = np.where(down, _m(e1, v1d), _m(d1, v1e))
        K = norm(lin1, np.where(down, _m(e1, d1), 0.0), np.ones_like(down), axis=1)
        down2 = kd >= kf
        lin = np.where(down2, _m(_m(we, wf), vd), _m(_m(we, wd), vf))
        angular = np.where(down2, _m(_m(we, wf), wd), 0.0)
        N = norm(lin, angular, np.ones_like(down2), axis=2)
    # the formulas hold for e at or before f: mirror the upper triangle (in chain order)
    upper = key[:, None] <= key[None, :]
    return np.where(upper, N, N.T), K


def chain_constants(chain, locations: Sequence[str], reference: str, rows: str
                    ) -> ChainConstants:
    """Lambda0, N0_ef and K_e of docs/derivation.md §3 for a chain and its uncertainty locations."""
    if reference not in ("spatial", "end_effector"):
        raise ModelError(f"reference must be spatial or end_effector, got {reference!r}")
    if rows not in ("full", "translation", "rotation"):
        raise ModelError(f"rows must be full, translation or rotation, got {rows!r}")
    table = element_table(chain, locations)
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
