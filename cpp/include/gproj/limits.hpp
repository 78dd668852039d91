// What the compiled cycles share besides the tasks and the solver: the joints' viable
// acceleration bounds and the priority factors of the QP formulations.
#pragma once

#include <Eigen/Core>

namespace gproj {

// gproj_qp/controllers/joint_limits.py: JointLimitBounds (limits of the actuated joints, in
// joint order; inf where none; the margin already applied to q_min, q_max).
struct JointBoundSpec {
  bool position = true, velocity = true, damped = false;
  Eigen::VectorXd q_min, q_max, v_max, a_max;
  double dt = 1e-3, w = 0.0, tau_v = 1e-3;
};

// The bounds lo <= ddq <= hi [rad/s^2] of n joints at positions q and velocities v.
void joint_bounds(const JointBoundSpec& b, const double* q, const double* v, int n, Eigen::VectorXd& lo,
                  Eigen::VectorXd& hi);

// gproj_qp/controllers/plausibility.py: StateBounds.check, the comparisons (not the message):
// whether q (nq) and v (nv) of a robot with n actuated joints after a base of nq0 / nv0
// coordinates (0 / 0, or a free flyer's 7 / 6: position, quaternion x y z w) lie within the
// bounds (empty: none).
bool plausible(const double* q, const double* v, int n, bool floating, const Eigen::VectorXd& q_lo,
               const Eigen::VectorXd& q_hi, const Eigen::VectorXd& v_abs, double quat_tol, double base_p,
               double base_v);

// gproj_qp/controllers/qp_controller.py: priority_factors (the hierarchy rank of each task
// in alpha (nt x nt, row-major), clipped): factors (nt) written.
void priority_factors(const double* alpha, int nt, double ratio, Eigen::VectorXd& factors);

}  // namespace gproj
