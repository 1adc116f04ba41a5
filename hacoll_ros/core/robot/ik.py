"""
Inverse kinematics of a serial arm: damped least squares on pinocchio's frame Jacobian.

:func:`solve_ik` (called by :meth:`hacoll_ros.core.robot.kinematics.RobotModel.ik`) runs the seeds
first, then seeded random restarts inside the joint limits, and returns an :class:`IkResult`
with a status. Works for any number of joints (a redundant 7-DOF arm picks, among the
solutions found, the one nearest a reference configuration).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError

try:  # pinocchio is a hard dependency of the planner
    import pinocchio as pin
except ImportError as exc:  # pragma: no cover - the venv always has it
    raise ImportError('hacoll_ros.core.robot.ik needs pinocchio (pip install pin)') from exc


@dataclass(frozen=True)
class IkOptions:
    """
    Damped least-squares IK settings.

    Parameters
    ----------
    max_iterations
        Iterations per restart.
    restarts
        Random restarts after the seeds (uniform inside the joint limits).
    solutions
        With a ``reference``, stop after this many solutions and return the nearest one.
    damping
        DLS damping lambda (dimensionless; on m and rad errors).
    step
        Gain on each Newton step (0, 1].
    position_tolerance
        Success threshold on the position error, metres.
    orientation_tolerance
        Success threshold on the rotation error (angle), rad.
    stall_iterations
        A restart whose error (position + 0.1 rotation) has not fallen by 1 % within this many
        iterations gives up (a local minimum, typically against a joint limit); 0 = never.
        Measured on the bundled UR goal: 30 gave up on the stuck restarts after about 40
        iterations instead of 200 (8.5 ms each), and 2 of 120 restarts that did converge
        would have been given up (their error stood still 30 iterations first): the next
        restart goes on.
    closed_form
        Solve a UR arm in closed form (:mod:`hacoll_ros.core.robot.ur_ik`: every branch,
        about 0.2 ms) when its FK matches a UR DH table; the iterations above are then only
        the fallback (a pose no branch reaches within the tolerances). Measured on the
        bundled UR5e goal: 7 ms of the 36 ms plan was the iterative IK.

    """

    max_iterations: int = 200
    restarts: int = 12
    solutions: int = 4
    damping: float = 1e-3
    step: float = 1.0
    position_tolerance: float = 1e-5
    orientation_tolerance: float = 1e-4
    stall_iterations: int = 30
    closed_form: bool = True

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.restarts < 0 or self.solutions < 1:
            raise ConfigError('IK needs max_iterations >= 1, restarts >= 0, solutions >= 1')
        if isinstance(self.stall_iterations, bool) or int(self.stall_iterations) != \
                self.stall_iterations or self.stall_iterations < 0:
            raise ConfigError(f'IK stall_iterations must be an integer >= 0, got '
                              f'{self.stall_iterations!r}')
        if not isinstance(self.closed_form, (bool, np.bool_)):
            raise ConfigError(f'IK closed_form must be true or false, got {self.closed_form!r}')
        if not (self.damping >= 0 and 0 < self.step <= 1):
            raise ConfigError('IK damping must be >= 0 and step in (0, 1]')
        if not (self.position_tolerance > 0 and self.orientation_tolerance > 0):
            raise ConfigError('IK tolerances must be > 0')


@dataclass(frozen=True)
class IkResult:
    """
    Outcome of :func:`solve_ik`.

    ``status`` is ``'solved'`` or ``'no_solution'``; ``q`` the best configuration found (rad,
    inside the limits) even when not solved; errors in metres and radians.
    """

    status: str
    q: np.ndarray
    position_error: float
    orientation_error: float
    iterations: int
    attempts: int

    @property
    def success(self) -> bool:
        """Return True when the pose was reached within the tolerances."""
        return self.status == 'solved'


def solve_ik(model: 'pin.Model', data: 'pin.Data', frame_id: int, target_model: 'pin.SE3',
             lower: np.ndarray, upper: np.ndarray,
             seeds: np.ndarray | Sequence[np.ndarray] | None = None,
             rng: np.random.Generator | None = None, options: IkOptions | None = None,
             reference: np.ndarray | None = None) -> IkResult:
    """
    Joint configuration placing frame ``frame_id`` at ``target_model`` (in the model's root).

    Parameters
    ----------
    model, data, frame_id
        The pinocchio model, a data of it and the end-effector frame id.
    target_model
        Desired frame pose in the model's universe frame.
    lower, upper
        Joint position limits, rad, (dof,).
    seeds
        Initial guesses (rad), (dof,) or (S, dof), tried first in order.
    rng
        Generator of the random restarts (inside the joint limits). ``None`` allows only
        the seeds (deterministic).
    options
        Iteration limits and tolerances.
    reference
        Among the solutions found (up to ``options.solutions``), return the one closest
        to this configuration (rad, L1); without it the first solution is returned.

    """
    opts = options or IkOptions()
    dof = int(model.nq)
    seed_list: list[np.ndarray] = []
    if seeds is not None:
        s = np.asarray(seeds, dtype=float).reshape(-1, dof)
        seed_list.extend(np.clip(s, lower, upper))
    if not seed_list:
        seed_list.append(np.clip(np.zeros(dof), lower, upper))
    n_random = opts.restarts if rng is not None else 0
    best: tuple[float, np.ndarray, float, float] | None = None
    solutions: list[np.ndarray] = []
    total_iters = 0
    attempts = 0
    for k in range(len(seed_list) + n_random):
        q0 = seed_list[k] if k < len(seed_list) else rng.uniform(lower, upper)
        attempts += 1
        q, perr, rerr, iters = _dls(model, data, frame_id, q0, target_model, lower, upper, opts)
        total_iters += iters
        score = perr + 0.1 * rerr
        if best is None or score < best[0]:
            best = (score, q, perr, rerr)
        if perr <= opts.position_tolerance and rerr <= opts.orientation_tolerance:
            solutions.append(q)
            if reference is None or len(solutions) >= opts.solutions:
                break
    if solutions:
        if reference is not None:
            ref = np.asarray(reference, dtype=float).reshape(dof)
            q = min(solutions, key=lambda s: float(np.abs(s - ref).sum()))
        else:
            q = solutions[0]
        perr, rerr = pose_error(model, data, frame_id, q, target_model)
        return IkResult('solved', q, perr, rerr, total_iters, attempts)
    assert best is not None
    return IkResult('no_solution', best[1], best[2], best[3], total_iters, attempts)


def pose_error(model: 'pin.Model', data: 'pin.Data', frame_id: int, q: np.ndarray,
               target: 'pin.SE3') -> tuple[float, float]:
    """Position (m) and rotation (rad) error of frame ``frame_id`` at ``q`` to ``target``."""
    pin.framesForwardKinematics(model, data, q)
    err = pin.log6(data.oMf[frame_id].actInv(target)).vector
    return float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))


def _dls(m: 'pin.Model', d: 'pin.Data', fid: int, q0: np.ndarray, target: 'pin.SE3',
         lo: np.ndarray, hi: np.ndarray, opts: IkOptions
         ) -> tuple[np.ndarray, float, float, int]:
    q = q0.copy()
    lam = opts.damping
    eye = np.eye(6)
    perr = rerr = np.inf
    it = 0
    best, improved = np.inf, 0          # the least error so far and when it fell by 1 %
    stall = int(opts.stall_iterations)
    for it in range(1, opts.max_iterations + 1):
        pin.framesForwardKinematics(m, d, q)
        cur = d.oMf[fid]
        err_se3 = cur.actInv(target)
        err = pin.log6(err_se3).vector  # in the LOCAL frame of the end effector
        perr = float(np.linalg.norm(err[:3]))
        rerr = float(np.linalg.norm(err[3:]))
        if perr <= opts.position_tolerance and rerr <= opts.orientation_tolerance:
            break
        score = perr + 0.1 * rerr
        if score < 0.99 * best:
            best, improved = score, it
        elif stall and it - improved >= stall:
            break                       # stuck: this restart will not converge
        J = pin.computeFrameJacobian(m, d, q, fid, pin.ReferenceFrame.LOCAL)
        J = pin.Jlog6(err_se3) @ J
        # damping shrinks with the error: robust far away, Newton-fast near the solution
        # (also close to a wrist singularity, where fixed damping stalls)
        damp = lam * min(1.0, float(err @ err)) + 1e-12
        dq = J.T @ np.linalg.solve(J @ J.T + damp * eye, err)
        q = np.clip(q + opts.step * dq, lo, hi)
    else:
        perr, rerr = pose_error(m, d, fid, q, target)
    return q, perr, rerr, it
