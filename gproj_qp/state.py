"""The robot state of one control cycle.

:class:`RobotState` runs the Pinocchio algorithms once per cycle and caches the frame
quantities that tasks ask for. Tasks read it; they never call Pinocchio themselves.

Valid after :meth:`RobotState.update`:
    q [rad], dq [rad/s], M(q) [kg m^2], h(q, dq) = C(q, dq) dq + g(q) [N m], g(q) [N m],
    joint Jacobians, frame placements. Frame Jacobians, velocities and drifts are computed
    on first request and cached until the next update. With ``dynamics=False`` the update
    runs the kinematics only (forward kinematics and joint Jacobians) and M, h and g are
    computed on first request: a backend that needs only g (the analytical one) does not
    pay for the mass matrix and the Coriolis terms.

Frames: every frame quantity is expressed in ``LOCAL_WORLD_ALIGNED`` (origin at the
frame, axes of the world): linear rows first, angular rows second.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .validation import as_vector

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["RobotState"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class RobotState:
    """Kinematics and dynamics of a robot at one ``(q, dq)``, computed once per cycle."""

    def __init__(self, robot: Robot, *, dynamics: bool = True) -> None:
        self.robot = robot
        #: compute M, h and g in :meth:`update` (one pass); False: on first request
        self.eager_dynamics = bool(dynamics)
        self.model = robot.model
        self.data = robot.model.createData()
        self.nv = robot.nv
        self.nq = robot.nq
        self.q = np.zeros(self.nq)
        self.dq = np.zeros(self.nv)
        self.t = 0.0
        self._valid = False
        self._jac: dict[int, np.ndarray] = {}
        self._pose: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._drift: dict[int, np.ndarray] = {}
        self._dj_valid = False
        self._com: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._com_drift: np.ndarray | None = None
        self._com_data = None  # a second data: centerOfMass with accelerations overwrites the first's
        self._dyn_valid = False  # M, h, g of the current q, dq
        self._g_valid = False  # g of the current q

    def update(self, q: np.ndarray, dq: np.ndarray, t: float = 0.0, *, check: bool = True) -> None:
        """Recompute everything at joint positions ``q`` [rad] and velocities ``dq`` [rad/s]."""
        if check:
            q = as_vector(q, self.nq, "q")
            dq = as_vector(dq, self.nv, "dq")
        self.q[:] = q
        self.dq[:] = dq
        self.t = float(t)
        if self.eager_dynamics:
            # One pass: FK (positions, velocities), joint Jacobians, M, h = C dq + g, g.
            pin.computeAllTerms(self.model, self.data, self.q, self.dq)
        else:
            pin.computeJointJacobians(self.model, self.data, self.q)  # FK and joint Jacobians
        pin.updateFramePlacements(self.model, self.data)
        self._dyn_valid = self._g_valid = self.eager_dynamics
        self._jac.clear()
        self._pose.clear()
        self._drift.clear()
        self._dj_valid = False
        self._com = self._com_drift = None
        self._valid = True

    def _dynamics(self) -> None:
        # the same pass as the eager update (it recomputes the kinematics of the same q:
        # the frame placements and joint Jacobians it leaves are the ones already there)
        pin.computeAllTerms(self.model, self.data, self.q, self.dq)
        self._dyn_valid = self._g_valid = True

    # --------------------------------------------------------------- joint space
    @property
    def mass_matrix(self) -> np.ndarray:
        """M(q) [kg m^2], symmetric positive definite."""
        if not self._dyn_valid:
            self._dynamics()
        return self.data.M

    @property
    def nonlinear_effects(self) -> np.ndarray:
        """h(q, dq) = C(q, dq) dq + g(q) [N m]."""
        if not self._dyn_valid:
            self._dynamics()
        return self.data.nle

    @property
    def gravity(self) -> np.ndarray:
        """g(q) [N m], the torque that holds the arm still against gravity."""
        if not self._g_valid:
            pin.computeGeneralizedGravity(self.model, self.data, self.q)
            self._g_valid = True
        return self.data.g

    # --------------------------------------------------------------- frames
    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """6 x nv Jacobian of a frame in LOCAL_WORLD_ALIGNED: [v; w] = J dq."""
        J = self._jac.get(frame_id)
        if J is None:
            J = pin.getFrameJacobian(self.model, self.data, frame_id, _LWA)
            self._jac[frame_id] = J
        return J

    def frame_pose(self, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position [m] in world, rotation matrix frame-to-world) of a frame."""
        pose = self._pose.get(frame_id)
        if pose is None:
            oMf = self.data.oMf[frame_id]
            pose = (oMf.translation, oMf.rotation)
            self._pose[frame_id] = pose
        return pose

    def frame_position(self, frame_id: int) -> np.ndarray:
        return self.frame_pose(frame_id)[0]

    def frame_rotation(self, frame_id: int) -> np.ndarray:
        return self.frame_pose(frame_id)[1]

    def frame_velocity(self, frame_id: int) -> np.ndarray:
        """[v; w]: linear velocity [m/s] of the frame origin and angular velocity [rad/s], world axes."""
        return self.frame_jacobian(frame_id) @ self.dq

    # --------------------------------------------------------------- centre of mass
    def com(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], Jacobian 3 x nv, velocity [m/s]) of the centre of mass, world frame."""
        c = self._com
        if c is None:
            J = pin.jacobianCenterOfMass(self.model, self.data, self.q, False)
            p = np.array(self.data.com[0])
            c = self._com = (p, J, J @ self.dq)
        return c

    def com_drift(self) -> np.ndarray:
        """dJ_com/dt dq [m/s^2]: the centre of mass's acceleration when ddq = 0."""
        if self._com_drift is None:
            d = self.model.createData() if self._com_data is None else self._com_data
            self._com_data = d
            pin.centerOfMass(self.model, d, self.q, self.dq, np.zeros(self.nv))
            self._com_drift = np.array(d.acom[0])
        return self._com_drift

    def frame_drift(self, frame_id: int) -> np.ndarray:
        """dJ/dt dq: the frame's classical acceleration [m/s^2; rad/s^2] when ddq = 0."""
        a = self._drift.get(frame_id)
        if a is None:
            if not self._dj_valid:
                pin.computeJointJacobiansTimeVariation(self.model, self.data, self.q, self.dq)
                self._dj_valid = True
            dJ = pin.getFrameJacobianTimeVariation(self.model, self.data, frame_id, _LWA)
            a = dJ @ self.dq
            self._drift[frame_id] = a
        return a
