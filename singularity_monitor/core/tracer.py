"""The Sec. VI tracing task without ROS: a Lissajous target and one OSQP QP per control step.

Each step solves (variables x = (theta_dot, s), theta_dot in joint units/s, s in m/s)::

    minimise   1/2 |theta_dot|^2 + mu/2 |theta_dot - kappa (theta_rest - theta)|^2 + w/2 |s|^2
    subject to J theta_dot + s = -k (p(theta) - p_target) + p_dot_target   (eq. 17 with slack)
               max(-v, (theta_min - theta)/dt) <= theta_dot <= min(v, (theta_max - theta)/dt)

* ``J`` is the linear velocity Jacobian of the tip point in base axes (3 x n), from the margins
  core (:func:`singularity_monitor.core.kinematics.poe_kernel` + ``reference_jacobian``, the same
  kernels as :func:`singularity_monitor.core.kinematics.jacobian`); ``p`` the tip position.
* The translational task (17), J theta_dot = -k Delta d with Delta d = p(theta) - p_target, gets
  the target's velocity p_dot_target as a feed-forward term (``feedforward``; without it the
  error lags by |p_dot|/k). It is an equality with a slack s weighted ``slack_weight``: the QP is
  feasible at singularities and when the limits block the task, and s = 0 whenever the task
  can be met.
* Regularisation (``posture_weight`` mu, small): a pull of rate ``posture_gain`` kappa towards
  ``theta_rest`` (the start configuration by default). It picks, among the many joint velocities
  that meet the task on a redundant arm, those that drift back to the start posture, so the
  motion repeats period after period; with mu = 0 this is the paper's pure minimum-velocity QP.
* Position limits over the step (theta_min <= theta + theta_dot dt <= theta_max) and the URDF
  velocity limits are one box on theta_dot; continuous joints have only the velocity box.

The QP is set up once (OSQP, CSC matrices with a fully dense Jacobian block) and each step only
updates q, l, u and the Jacobian values of A in place, then warm-starts from the previous
solution. Integration is explicit Euler: theta <- theta + theta_dot dt.
"""
from __future__ import annotations

import math
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from singularity_monitor.core import kinematics
from singularity_monitor.core.chain import Chain
from singularity_monitor.errors import TracerError

__all__ = ["Lissajous", "QpSettings", "IkQp", "QpSolution", "Tracer", "StepResult", "Trace",
           "TracerError", "tip_position", "tip_kinematics"]


def _vec3(value: Sequence[float] | np.ndarray, what: str) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise TracerError(f"{what} must be 3 numbers, got {value!r}") from None
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise TracerError(f"{what} must be 3 finite numbers, got {list(value)!r}")
    return out


@dataclass(frozen=True)
class Lissajous:
    """p(t) = c + (Ax sin(a t + delta), Ay sin(b t), Az sin(c' t)), (a, b, c') = omega * harmonics.

    ``center`` c and ``amplitude`` (Ax, Ay, Az) in m (base_link axes), ``omega`` in rad/s,
    ``harmonics`` three positive integers (so the curve closes after :attr:`period`),
    ``phase`` delta in rad.
    """

    center: tuple[float, float, float]
    amplitude: tuple[float, float, float]
    omega: float
    harmonics: tuple[int, int, int] = (1, 2, 3)
    phase: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3(self.center, "center"))
        object.__setattr__(self, "amplitude", _vec3(self.amplitude, "amplitude"))
        h = tuple(self.harmonics)
        if len(h) != 3 or not all(float(x) == int(x) and int(x) >= 1 for x in h):
            raise TracerError(f"harmonics must be 3 positive integers, got {list(h)!r}")
        object.__setattr__(self, "harmonics", tuple(int(x) for x in h))
        if not (math.isfinite(self.omega) and self.omega > 0):
            raise TracerError(f"omega must be a finite number > 0, got {self.omega!r}")
        if not math.isfinite(self.phase):
            raise TracerError(f"phase must be finite, got {self.phase!r}")

    @property
    def frequencies(self) -> np.ndarray:
        """(a, b, c') in rad/s."""
        return self.omega * np.asarray(self.harmonics, dtype=float)

    @property
    def period(self) -> float:
        """Time after which the curve closes: 2 pi / (omega gcd(harmonics))."""
        return 2.0 * math.pi / (self.omega * math.gcd(*self.harmonics))

    def _phases(self) -> np.ndarray:
        return np.array([self.phase, 0.0, 0.0])

    def position(self, t: float) -> np.ndarray:
        return np.asarray(self.center) + np.asarray(self.amplitude) * np.sin(
            self.frequencies * t + self._phases())

    def velocity(self, t: float) -> np.ndarray:
        f = self.frequencies
        return np.asarray(self.amplitude) * f * np.cos(f * t + self._phases())

    def through(self, point: Sequence[float] | np.ndarray) -> Lissajous:
        """The same curve moved so that p(0) = point (c = point - p(0) + c)."""
        offset = np.asarray(_vec3(point, "point")) - self.position(0.0)
        return Lissajous(tuple(np.asarray(self.center) + offset), self.amplitude, self.omega,
                         self.harmonics, self.phase)


class _Kin:
    """Preallocated buffers around the core's POE kernel: tip position and J_translation."""

    def __init__(self, chain: Chain):
        self.arrays = kinematics.chain_arrays(chain)
        n = chain.n
        self.jac_s = np.empty((6, n))
        self.frames = np.empty((n + 1, 4, 4))
        self.tip = np.empty((4, 4))
        self.jac = np.empty((6, int(self.arrays[4].sum())))

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        twists, frames0, tip0, prismatic, real = self.arrays
        kinematics.poe_kernel(q, twists, frames0, tip0, prismatic, self.jac_s, self.frames,
                              self.tip)
        kinematics.reference_jacobian(self.jac_s, self.tip, real, kinematics.END_EFFECTOR, self.jac)
        return self.tip[:3, 3].copy(), self.jac[:3].copy()


def tip_kinematics(chain: Chain, q: Sequence[float] | np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(tip position (3,), linear velocity Jacobian of the tip point (3, n)) in base axes."""
    return _Kin(chain)(np.ascontiguousarray(q, dtype=np.float64))


def tip_position(chain: Chain, q: Sequence[float] | np.ndarray) -> np.ndarray:
    return tip_kinematics(chain, q)[0]


@dataclass(frozen=True)
class QpSettings:
    """Gains and solver settings of the IK QP (see the module doc for the problem)."""

    gain: float = 10.0            # k of eq. 17, 1/s
    dt: float = 0.01              # control step, s
    slack_weight: float = 1.0e4   # w: task slack penalty (m/s)^-2 relative to |theta_dot|^2
    posture_weight: float = 1.0e-2  # mu (dimensionless, small)
    posture_gain: float = 0.5     # kappa, 1/s
    feedforward: bool = True      # add p_dot_target to the task's right-hand side
    eps_abs: float = 1.0e-6
    eps_rel: float = 1.0e-6
    max_iter: int = 4000

    def __post_init__(self) -> None:
        for name in ("gain", "dt", "slack_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TracerError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("posture_weight", "posture_gain"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise TracerError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.max_iter, int) and self.max_iter > 0):
            raise TracerError(f"max_iter must be a positive integer, got {self.max_iter!r}")


_OSQP_INFTY = 1e30  # osqp's OSQP_INFTY: a bound at or beyond it fails data validation


@dataclass(frozen=True)
class QpSolution:
    qdot: np.ndarray
    slack: np.ndarray
    status: str
    solved: bool
    iterations: int


class IkQp:
    """The per-step QP, built once for a chain and updated in place (module doc)."""

    def __init__(self, chain: Chain, settings: QpSettings = QpSettings()):
        self.chain = chain
        self.settings = settings
        n = self.n = chain.n
        self.lower = chain.lower.astype(float)
        self.upper = chain.upper.astype(float)
        vel = chain.velocity.astype(float)
        self.vmax = np.where(np.isfinite(vel) & (vel > 0), vel, np.inf)
        mu, w = settings.posture_weight, settings.slack_weight
        self.P = sp.diags(np.r_[np.full(n, 1.0 + mu), np.full(3, w)], format="csc")
        # A = [[J, I3], [I_n, 0]] in CSC with a dense J block: column j holds J[0..2, j] then
        # the 1 of row 3 + j; the slack columns hold the I3.
        indptr = np.r_[np.arange(0, 4 * n + 1, 4), 4 * n + np.arange(1, 4)]
        indices = np.r_[np.column_stack([np.zeros((n, 3), int) + np.arange(3), 3 + np.arange(n)])
                        .reshape(-1), np.arange(3)]
        data = np.ones(4 * n + 3)
        self._jac_idx = np.array([4 * j + i for j in range(n) for i in range(3)], dtype=np.int64)
        data[self._jac_idx] = 1.0  # placeholder values: the pattern is what matters here
        self.A = sp.csc_matrix((data, indices, indptr), shape=(3 + n, n + 3))
        self._l = np.zeros(3 + n)
        self._u = np.zeros(3 + n)
        self._q = np.zeros(n + 3)
        self._prob = osqp.OSQP()
        self._prob.setup(sp.triu(self.P, format="csc"), self._q, self.A, self._l, self._u,
                         eps_abs=settings.eps_abs, eps_rel=settings.eps_rel,
                         max_iter=settings.max_iter, polishing=False, warm_starting=True,
                         verbose=False, adaptive_rho=True)
        self._x = np.zeros(n + 3)

    def bounds(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The velocity box: joint limits over one step and URDF velocity limits."""
        dt = self.settings.dt
        with np.errstate(invalid="ignore"):
            lo = np.maximum(-self.vmax, (self.lower - theta) / dt)
            hi = np.minimum(self.vmax, (self.upper - theta) / dt)
        lo = np.where(np.isnan(lo), -self.vmax, lo)
        hi = np.where(np.isnan(hi), self.vmax, hi)
        # A configuration already past a limit (outside input) may not move further out.
        lo = np.minimum(lo, np.maximum(hi, 0.0))
        hi = np.maximum(hi, np.minimum(lo, 0.0))
        return lo, hi

    def gradient(self, theta: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Linear cost term: -mu kappa (theta_rest - theta) on theta_dot, 0 on the slack."""
        st = self.settings
        out = np.zeros(self.n + 3)
        out[:self.n] = -st.posture_weight * st.posture_gain * (rest - theta)
        return out

    def solve(self, theta: np.ndarray, jac: np.ndarray, rhs: np.ndarray,
              rest: np.ndarray) -> QpSolution:
        """One QP: J theta_dot + s = rhs, box on theta_dot, at joint positions theta."""
        n = self.n
        lo, hi = self.bounds(theta)
        self._l[:3] = rhs
        self._u[:3] = rhs
        self._l[3:] = lo
        self._u[3:] = hi
        grad = self.gradient(theta, rest)
        # OSQP refuses non-finite data and bounds beyond its infinity (1e30) in update() with
        # only a printed line, then solves the *previous* problem and says "solved" (the arm
        # froze while "0 unsolved QPs" was reported): such a step is not solved, and counted.
        if not (np.isfinite(jac).all() and np.isfinite(grad).all()
                and np.isfinite(rhs).all() and np.all(np.abs(rhs) < _OSQP_INFTY)):
            return QpSolution(qdot=np.zeros(n), slack=np.zeros(3), solved=False, iterations=0,
                              status="QP data refused (non-finite, or beyond OSQP's 1e30)")
        self._prob.update(q=grad, l=self._l, u=self._u,
                          Ax=np.ascontiguousarray(jac.T).reshape(-1), Ax_idx=self._jac_idx)
        res = self._solve_through_sigint()
        status = str(res.info.status)
        solved = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        x = np.asarray(res.x, dtype=float)
        if not np.isfinite(x).all():
            x = np.zeros(n + 3)
            solved = False
        self._x = x.copy()
        qdot = np.clip(x[:n], lo, hi)  # solver tolerance (~eps_abs) must never cross a limit
        return QpSolution(qdot=qdot, slack=x[n:].copy(), status=status, solved=solved,
                          iterations=int(res.info.iter))


    def _solve_through_sigint(self) -> Any:  # OSQP's result object (untyped)
        """One OSQP solve that loses no Ctrl-C. OSQP installs its own SIGINT handler for the
        length of a solve, which only records the signal (and ends the solve early when it
        comes before the last iteration): the Python handler (the tracer's stop request, the
        offline commands' KeyboardInterrupt) never saw it, and a tracer at 1 kHz, mostly inside
        OSQP, could ignore Ctrl-C. A signal OSQP recorded is raised again once OSQP has put the
        handler back, and an interrupted step is solved again, so the step is not lost either;
        after three interrupted solves in a row the step is reported as it is."""
        res = None
        for _ in range(3):
            self._prob.warm_start(x=self._x)
            res = self._prob.solve(raise_error=False)
            if not _osqp_saw_sigint(res):
                break
            signal.raise_signal(signal.SIGINT)  # the handler OSQP restored runs now
            if res.info.status_val != osqp.SolverStatus.OSQP_SIGINT:
                break
        return res


def _osqp_is_interrupted() -> Callable[[], int] | None:
    """OSQP's own ``osqp_is_interrupted`` (its flag, set by its SIGINT handler, reset when the
    next solve starts) from the loaded extension, or None where it is not exported."""
    import ctypes

    try:
        from osqp import ext_builtin

        fn = ctypes.CDLL(ext_builtin.__file__).osqp_is_interrupted
    except (ImportError, OSError, AttributeError):
        return None
    fn.restype = ctypes.c_int
    fn.argtypes = []
    return fn


_IS_INTERRUPTED = _osqp_is_interrupted()


def _osqp_saw_sigint(res: Any) -> bool:
    """Whether a SIGINT reached OSQP's handler during the solve that returned ``res``: its flag
    (also a signal after the last iteration's check), else the 'interrupted' status."""
    if res.info.status_val == osqp.SolverStatus.OSQP_SIGINT:
        return True
    return _IS_INTERRUPTED is not None and _IS_INTERRUPTED() != 0


@dataclass(frozen=True)
class StepResult:
    """One control step: time t at its start, the target, the tip before the step, the error
    |p(theta) - p_target| at t, the joint velocities applied and the QP's outcome."""

    t: float
    theta: np.ndarray        # after the step
    qdot: np.ndarray
    target: np.ndarray
    position: np.ndarray
    error: float
    slack: np.ndarray
    solved: bool
    status: str


@dataclass
class Trace:
    """Arrays of a run: one row per step."""

    t: np.ndarray
    theta: np.ndarray      # (N, n), after each step
    qdot: np.ndarray
    target: np.ndarray
    position: np.ndarray
    error: np.ndarray
    unsolved: int

    @property
    def rms_error(self) -> float:
        return float(np.sqrt(np.mean(self.error ** 2)))

    @property
    def max_error(self) -> float:
        return float(self.error.max())


@dataclass
class Tracer:
    """Tracks ``curve`` with the QP from ``theta0`` (default: a start configuration the caller
    chose so that p(0) = tip(theta0)); ``step()`` advances the simulation by settings.dt."""

    chain: Chain
    curve: Lissajous
    theta0: np.ndarray
    settings: QpSettings = field(default_factory=QpSettings)
    rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.theta0 = np.array(self.theta0, dtype=float).reshape(-1)
        if self.theta0.shape != (self.chain.n,) or not np.isfinite(self.theta0).all():
            raise TracerError(f"start configuration must be {self.chain.n} finite numbers "
                              f"({', '.join(self.chain.names)})")
        lo, hi = self.chain.lower, self.chain.upper
        bad = [nm for nm, v, a, b in zip(self.chain.names, self.theta0, lo, hi) if not a <= v <= b]
        if bad:
            raise TracerError(f"start configuration outside the joint limits of {', '.join(bad)}")
        self.rest = self.theta0.copy() if self.rest is None else np.array(self.rest, dtype=float)
        self.qp = IkQp(self.chain, self.settings)
        self._kin = _Kin(self.chain)
        self.reset()

    def reset(self) -> None:
        self.theta = self.theta0.copy()
        self.steps = 0
        self.unsolved = 0

    @property
    def t(self) -> float:
        return self.steps * self.settings.dt

    def task(self, theta: np.ndarray, t: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tip position, J, target, right-hand side of eq. 17) at theta and time t."""
        p, jac = self._kin(np.ascontiguousarray(theta))
        target = self.curve.position(t)
        rhs = -self.settings.gain * (p - target)
        if self.settings.feedforward:
            rhs = rhs + self.curve.velocity(t)
        return p, jac, target, rhs

    def step(self) -> StepResult:
        t = self.t
        p, jac, target, rhs = self.task(self.theta, t)
        if self.rest is None:  # __post_init__ fills it; only a later assignment clears it
            raise TracerError("the rest configuration (Tracer.rest) is None: set it to "
                              f"{self.chain.n} joint positions")
        sol = self.qp.solve(self.theta, jac, rhs, self.rest)
        if not sol.solved:
            self.unsolved += 1
        theta = self.theta + sol.qdot * self.settings.dt
        # Limits hold exactly (float rounding of theta + qdot dt could cross by 1 ulp).
        self.theta = np.minimum(np.maximum(theta, self.chain.lower), self.chain.upper)
        self.steps += 1
        return StepResult(t=t, theta=self.theta.copy(), qdot=sol.qdot, target=target, position=p,
                          error=float(np.linalg.norm(p - target)), slack=sol.slack,
                          solved=sol.solved, status=sol.status)

    def run(self, steps: int) -> Trace:
        rows = [self.step() for _ in range(int(steps))]
        return Trace(
            t=np.array([r.t for r in rows]), theta=np.array([r.theta for r in rows]),
            qdot=np.array([r.qdot for r in rows]), target=np.array([r.target for r in rows]),
            position=np.array([r.position for r in rows]),
            error=np.array([r.error for r in rows]), unsolved=self.unsolved)

    def steps_per_period(self) -> int:
        return int(round(self.curve.period / self.settings.dt))
