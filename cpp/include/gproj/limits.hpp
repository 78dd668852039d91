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

// gproj_qp/controllers/qp_controller.py: priority_factors (the hierarchy rank of each task
// in alpha (nt x nt, row-major), clipped): factors (nt) written.
void priority_factors(const double* alpha, int nt, double ratio, Eigen::VectorXd& factors);

}  // namespace gproj
