"""An independent lambda_min for the certified-margin proofs: plain numpy, from the URDF text.

Nothing here imports the package. The chain is walked in URDF convention (child = parent *
origin * motion(axis, q)), with the six virtual joints of eq. 6 (tx, ty, tz along, then rx, ry,
rz about, the axes of a link's frame) written in after the link of every uncertainty location,
exactly as test/robots.py's insert_virtual_chain does for Pinocchio. Jacobian columns come from
the joint frames directly (omega = axis in base coordinates, linear part = omega x (point - o)
at the reference point), not from twists or adjoints, and everything is vectorised over
samples, so 10^5 samples take well under a second.

Conventions match the package: spatial J = velocity of the point at the base origin; end
effector J = velocity of the tip origin, both in base_link axes; rows pick rows of J.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

ROWS = {"full": [0, 1, 2, 3, 4, 5], "translation": [0, 1, 2], "rotation": [3, 4, 5]}
AXES = np.eye(3)


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _floats(text, default):
    return np.array([float(v) for v in text.split()]) if text else np.array(default, float)


class IndependentArm:
    """lambda_min of J J^T with joint errors and geometry errors at ``locations``.

    ``locations``: 'base' or names of chain joints (the uncertainty chain sits after that
    joint's child link), in any order; virtual errors are given per location in that order,
    six each (tx..rz).
    """

    def __init__(self, urdf_text: str, base: str, tip: str, locations=()):
        root = ET.fromstring(urdf_text)
        by_child = {}
        for j in root.findall("joint"):
            by_child[j.find("child").get("link")] = j
        path = []
        link = tip
        while link != base:
            j = by_child[link]
            path.append(j)
            link = j.find("parent").get("link")
        path.reverse()
        self.steps = []  # ("fixed", R, t) | ("joint", kind, axis, index) | ("virtual", loc)
        self.joint_names = []
        locs = list(locations)
        self.locations = locs
        if "base" in locs:
            self.steps.append(("virtual", locs.index("base")))
        for j in path:
            origin = j.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, (0, 0, 0))
            rpy = _floats(origin.get("rpy") if origin is not None else None, (0, 0, 0))
            self.steps.append(("fixed", _rpy(*rpy), xyz))
            kind = j.get("type")
            if kind == "fixed":
                continue
            ax_el = j.find("axis")
            axis = _floats(ax_el.get("xyz") if ax_el is not None else None, (1, 0, 0))
            axis = axis / np.linalg.norm(axis)
            self.steps.append(("joint", kind, axis, len(self.joint_names)))
            self.joint_names.append(j.get("name"))
            if j.get("name") in locs:
                self.steps.append(("virtual", locs.index(j.get("name"))))
        self.n = len(self.joint_names)

    def jacobian(self, q: np.ndarray, virtual: np.ndarray | None = None,
                 reference: str = "spatial") -> np.ndarray:
        """(N, 6, n) Jacobians at joint positions q (N, n) and virtual errors (N, 6 L)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        N = q.shape[0]
        if virtual is None:
            virtual = np.zeros((N, 6 * len(self.locations)))
        virtual = np.atleast_2d(np.asarray(virtual, dtype=float))
        R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
        t = np.zeros((N, 3))
        cols = [None] * self.n
        for step in self.steps:
            if step[0] == "fixed":
                _, Ro, to = step
                t = t + R @ to
                R = R @ Ro
            elif step[0] == "virtual":
                base = 6 * step[1]
                for k in range(3):
                    t = t + R[:, :, k] * virtual[:, base + k, None]
                for k in range(3):
                    R = R @ _rot(AXES[k], virtual[:, base + 3 + k])
            else:
                _, kind, axis, idx = step
                w = R @ axis
                if kind == "prismatic":
                    cols[idx] = ("p", w, None)
                    t = t + w * q[:, idx, None]
                else:
                    cols[idx] = ("r", w, t.copy())
                    R = R @ _rot(axis, q[:, idx])
        self._tip = t  # tip origin (the last fixed step is the tip link's origin)
        J = np.zeros((N, 6, self.n))
        p = t if reference == "end_effector" else np.zeros((N, 3))
        for idx, (kind, w, o) in enumerate(cols):
            if kind == "p":
                J[:, :3, idx] = w
            else:
                J[:, :3, idx] = np.cross(w, p - o)  # velocity of point p: omega x (p - o)
                J[:, 3:, idx] = w
        return J

    def lambda_min(self, q, virtual=None, reference="spatial", rows="full") -> np.ndarray:
        J = self.jacobian(q, virtual, reference)[:, ROWS[rows], :]
        return np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))[:, 0]

    def lambda_min_chunked(self, q, virtual=None, reference="spatial", rows="full",
                           chunk: int = 20000) -> np.ndarray:
        q = np.atleast_2d(q)
        out = np.empty(q.shape[0])
        for s in range(0, q.shape[0], chunk):
            v = None if virtual is None else virtual[s:s + chunk]
            out[s:s + chunk] = self.lambda_min(q[s:s + chunk], v, reference, rows)
        return out


def _rot(axis: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rodrigues, batched: (N, 3, 3) rotations about a unit axis by theta (N,)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


# ----------------------------------------------------------------------------------------------
# Sample sets of the Monte-Carlo proofs (docs/derivation.md §2): error vectors in element order
# (joints, then six virtual joints per location).


def segment_samples(radii: np.ndarray, points: int = 8) -> np.ndarray:
    """Each element alone on [-r_e, r_e] (endpoints included), for every finite r_e > 0."""
    E = len(radii)
    fr = np.concatenate([-np.linspace(1.0, 0.0, points // 2, endpoint=False),
                         np.linspace(1.0, 0.0, points // 2, endpoint=False)])
    out = []
    for e in np.flatnonzero(np.isfinite(radii) & (radii > 0)):
        d = np.zeros((len(fr), E))
        d[:, e] = radii[e] * fr
        out.append(d)
    return np.vstack(out) if out else np.zeros((0, E))


def box_samples(half: np.ndarray, n_joints: int, signs: np.ndarray, rng: np.random.Generator,
                vertices: int = 256, uniform: int = 256, flips: int = 128) -> np.ndarray:
    """Points of the box |delta| <= half: the first-order worst corner (signs), every sign
    vertex of the joints (up to 2^7, the virtual joints at the worst-corner signs), random
    vertices, uniform points, and the worst corner with about 10 % of its signs flipped."""
    E = len(half)
    out = [(signs * half)[None]]
    nj = min(n_joints, 7)
    grid = np.array(np.meshgrid(*([[-1.0, 1.0]] * nj), indexing="ij")).reshape(nj, -1).T
    d = np.tile(signs * half, (len(grid), 1))
    d[:, :nj] = grid * half[:nj]
    out.append(d)
    out.append(rng.choice([-1.0, 1.0], (vertices, E)) * half)
    out.append(rng.uniform(-1.0, 1.0, (uniform, E)) * half)
    fl = np.tile(signs, (flips, 1))
    fl[rng.random((flips, E)) < 0.1] *= -1.0
    out.append(fl * half)
    return np.vstack(out)
