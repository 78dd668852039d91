// The compiled control cycle: Pinocchio model terms, task terms and PD laws, the stack's
// generalized projectors, and the command -- the analytical torque (paper eq. 5) or one of
// the two QP formulations assembled and solved with ProxQP's dense solver under a wall-clock
// budget -- in one call.
//
// The Python package holds the reference of every formula here (gproj_qp/controllers/*.py,
// gproj_qp/tasks/*.py, gproj_qp/state.py); tests hold the two equal along closed-loop runs.
// Units: q [rad or m], v [rad/s or m/s], torques [N m or N], task errors in task units,
// frame quantities in LOCAL_WORLD_ALIGNED (origin at the frame, axes of the world), linear
// rows first.
#pragma once

#include <array>
#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "gproj/limits.hpp"
#include "gproj/projector.hpp"
#include "gproj/qp_solve.hpp"
#include "gproj/tasks.hpp"
#include "gproj/timeline.hpp"

namespace gproj {

// Load a model serialised by pinocchio.Model.saveToString().
std::shared_ptr<Model> model_from_string(const std::string& text);

enum Mode { kAnalytical = 0, kWrench = 1, kDynamics = 2 };

// gproj_qp/controllers/qp_controller.py: LinearConstraint. lower <= E v <= upper on v = ddq
// [rad/s^2] (on = 0) or tau [N m] (on = 1), E k x nv; soft like the joint bounds: one slack
// per row, weighted slack_weight times the largest task weight.
struct UserConstraint {
  std::string name;
  int on = 0;
  Mat E;
  Vec lower, upper;
};

struct Options {
  int mode = kAnalytical;
  // projector
  double rtol = 1e-8, zero_tol = 1e-12, band = 1e-3;
  // limits (actuated joints, in joint order)
  bool torque_limits = true;
  Vec tau_limit;
  bool bounds = false;  // joint position / velocity bounds on ddq
  bool bound_position = true, bound_velocity = true, bound_damped = false;
  Vec q_min, q_max, v_max, a_max;  // q limits with the margin applied; inf where none
  double bound_dt = 1e-3, bound_w = 0.0, bound_tau_v = 1e-3;
  // model of the plant's damping
  Vec damping;
  double control_dt = 1e-3;
  bool implicit_damping = true;
  // formulations
  double priority_weight_ratio = 10.0, nullspace_regularisation = 1.0, singularity_band = 0.1;
  double wrench_regularisation = 1e-3, slack_weight = 1e6;
  std::vector<UserConstraint> constraints;  // the QP formulations' user constraints (fixed base)
  // the floating-base cycle (WholeBody): the dynamics formulation's floor on its QP's scale,
  // the force regularisation (rho_f, relative to the accelerations' scale, per kg^2), the
  // extra force weight of a contact released (kappa), the robot's mass [kg]
  double regularisation = 1e-8, force_regularisation = 1e-2, release_weight = 10.0, mass = 1.0;
  // the floating-base cycle's estimate of the plant's mass over the model's (mass_estimate.py):
  // 0 off, 1 from the joints that hold no engaged contact, 2 from measured normal loads
  int mass_estimate = 0;
  double mass_estimate_time_constant = 0.1;  // [s]
  bool skip_solve_when_feasible = true;
  bool warm_active_set = true;  // try the previous cycle's active set before the solver
  // the solver (the dual active-set method: a cap on its steps, 0 automatic) and the
  // cycle's wall-clock budget [s], from the cycle's start to its torque (<= 0: none)
  int max_iter = 0;
  double budget = 5e-4;
  // plausible measured states (gproj_qp/controllers/plausibility.py: StateBounds): per
  // actuated joint q in [plausible_q_lo, plausible_q_hi], |v| <= plausible_v_abs; a floating
  // base's quaternion norm within plausible_quaternion_tol of 1, |p_i| <= plausible_base_p,
  // its six |v_i| <= plausible_base_v. Empty vectors: no check.
  Vec plausible_q_lo, plausible_q_hi, plausible_v_abs;
  double plausible_quaternion_tol = 1e-3, plausible_base_p = 1e5, plausible_base_v = 1e4;
};

// The parts of Options the shared units take, and the check of its per-joint vectors (n
// actuated joints; std::invalid_argument naming the one that is not).
JointBoundSpec joint_bound_spec(const Options& o);
SolverSettings solver_settings(const Options& o);
void check_joint_options(const Options& o, int n, const char* what);

// Outcome codes of step().
enum Code {
  kUnconstrained = 0,  // the unconstrained optimum met every limit (or the analytical torque)
  kSolved = 1,         // the QP was solved
  kLimited = 2,        // solved with joint bounds relaxed: no torque within the limits meets them
  kNonFiniteState = -1,
  kNonFiniteCommand = -2,  // a non-finite task term or torque: the caller diagnoses it
  kNotPositiveDefinite = -3,
  kSolverFailed = -4,  // max iterations, infeasible or out of budget: the safe torque was sent
  kImplausibleState = -5,  // a finite state beyond plausible bounds (Options::plausible): the safe torque
};

class Controller {
 public:
  Controller(std::shared_ptr<Model> model, std::vector<TaskSpec> tasks, Options options);
  ~Controller();

  int nv() const { return nv_; }
  int m() const { return m_; }
  int nt() const { return nt_; }
  int task_dim(int i) const { return row0_[(size_t)i + 1] - row0_[(size_t)i]; }  // i in [0, nt)
  int nx() const { return nx_; }
  int n_in() const { return n_in_; }

  // Gains (dim x dim, row-major) and the wrench feed-forward (dim) of task i.
  void set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda, const double* ff,
                 bool has_accel);
  // The same from vectors: kp, kd d x d row-major (gproj::diagonal), the acceleration gains
  // (both or neither; empty: none) and the wrench feed-forward (empty: zero); sizes checked.
  void set_gains(int i, const std::vector<double>& kp, const std::vector<double>& kd,
                 const std::vector<double>& accel_kp = {}, const std::vector<double>& accel_kd = {},
                 const std::vector<double>& ff = {});
  // Task i's scalar weight (the next cycle uses it).
  void set_weight(int i, double w);
  // Target of task i: position, velocity, acceleration (dim for posture, 3 for frame tasks).
  void set_target(int i, const double* p, const double* v, const double* a);
  // Target rotation of task i (3 x 3, row-major, frame to world).
  void set_rotation(int i, const double* R);
  void reset();
  // The QP solve's wall-clock budget [s] (<= 0: none), as Options::budget.
  void set_budget(double seconds) { o_.budget = seconds; }
  double budget() const { return o_.budget; }
  // Whether a cycle whose unconstrained optimum meets every limit skips the solver.
  void set_skip_solve(bool on) { o_.skip_solve_when_feasible = on; }
  bool skip_solve() const { return o_.skip_solve_when_feasible; }

  // One cycle at q (nq), v (nv) with priority matrix alpha (nt x nt, row-major).
  int step(const double* q, const double* v, const double* alpha);
  // One cycle at q, v and time t [s]: alpha and the paths' targets sampled from the timeline.
  int step_at(const double* q, const double* v, double t);

  // The priority schedule and the tasks' target paths (filled by the caller).
  Timeline timeline;

  // Every result of the last step in one buffer (one copy for the caller), as layout() says:
  // (name, offset, size) of tau, E, W, alpha, and in the QP modes ddq, active (as -1, 0, 1, 2),
  // W0 (wrench) or Y, Y0 and the stacked Jacobian J (dynamics, m x nv row-major).
  Vec out;
  struct Slot {
    std::string name;
    int offset, size;
  };
  const std::vector<Slot>& layout() const { return layout_; }

  // results of the last step (views)
  Vec tau, ddq, safe_tau;
  Vec E, dE, W;  // task errors, error rates, commands (wrenches, or desired accelerations)
  Vec Y;         // dynamics: per-task joint accelerations ddq_i (nt * nv)
  Vec W0, Y0;    // before the last QP solve: the unconstrained W and Y (diagnostics: who yielded)
  Vec x;         // the QP solution (when solved)
  Eigen::VectorXi active;  // per inequality row: -1 at its lower bound, +1 at its upper, 0
  Vec row_lo, row_hi, row_val;  // the QP's inequality rows at the solution (for diagnostics)
  Vec gravity;                  // g(q) [N m] of the last step
  int iterations = 0, solves = 0, n_active = 0;
  bool polished = false;  // the last solution is the exact optimum of its active set
  bool solved_by_active_set = false;  // the previous active set was still optimal: no solver ran
  double solve_time = 0.0, cycle_time = 0.0;
  // where the last step's time went [s]: model terms, task terms, projectors, the command
  // (its QP's assembly included), the QP solve (0 when none ran), the timeline (step_at)
  std::array<double, 6> stage_times{};
  std::string status, message;

  // the stack's projectors of the last step, nt x nv x nv (row-major)
  const std::vector<double>& projectors() const { return P_; }
  // the stacked task Jacobian of the last step (m x nv)
  const RowMat& jacobian() const { return J_; }
  // the last step's measured q and v (once checked finite)
  const Vec& q_in() const;
  const Vec& q_safe() const;  // the measured q of the last cycle that gave a torque (code >= 0)
  const Vec& v_in() const;
  // h(q, v) = C v + g [N m] of the last step that reached the model terms (QP formulations)
  const Vec& nonlinear_effects() const;
  // the QP of the last solve: H (nx x nx), g, C (n_in x nx), l, u
  const Mat& qp_H() const { return H_; }
  const Vec& qp_g() const { return gq_; }
  const Mat& qp_C() const { return C_; }
  const Vec& qp_l() const { return l_; }
  const Vec& qp_u() const { return u_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int nv_, m_, nt_, nx_, n_in_, ns_, nu_ = 0;
  bool bad_time_ = false;  // step_at's t is not finite: the cycle fails (non-finite state)
  bool relaxed_ = false;  // the last solve needed the slacks (its rows could not all hold)  // ns_: joint-bound slacks, nu_: user rows (each a slack)
  Options o_;
  std::vector<int> row0_;
  std::vector<std::pair<int, int>> hblocks_;  // the QP Hessian's diagonal blocks (start, size)
  RowMat J_;
  std::vector<double> P_;
  Mat H_, C_;
  Vec gq_, l_, u_;

  std::vector<Slot> layout_;

  int cycle(const double* q, const double* v, const double* alpha);
  void pack(const double* alpha);
  bool update_model(const double* q, const double* v);
  bool task_terms();
  void priority_factors(const double* alpha);
  void joint_bounds(Vec& lo, Vec& hi) const;
  void user_rows(int r, int nvar, const Vec& tau0, const Mat& tau_map, const Vec& ddq0, const Mat& ddq_map);
  bool user_feasible(const Vec& tau, const Vec& ddq) const;
  int command_analytical();
  int command_wrench();
  bool nullspace_from_svd(const double* Ji, int d, int r0, double* N);
  bool dynamics_block(int i, double wi, bool llt);
  int command_dynamics();
  int solve_qp();
  int solved_status();
  std::string row_label(int k) const;
  void put_row_label(std::string& out, int k) const;  // (appended, no allocation)
  int fail(int code, const char* st, const char* msg);
  bool gravity_diagnosis_needed() const;
  bool gravity_diagnosis(std::string& out) const;
  void compute_safe_torque();
};

// Append part `name` of `size` values to a results layout, after the parts already there;
// the layout's total size.
inline void add_slot(std::vector<Controller::Slot>& layout, const char* name, int size) {
  const int off = layout.empty() ? 0 : layout.back().offset + layout.back().size;
  layout.push_back({name, off, size});
}
inline int layout_size(const std::vector<Controller::Slot>& layout) {
  return layout.empty() ? 0 : layout.back().offset + layout.back().size;
}

}  // namespace gproj
