// The compiled floating-base cycle: the whole-body QP of gproj_qp/controllers/wholebody.py
// (its reference) for the ``dynamics`` formulation with blend contact switching, in one call:
// Pinocchio's model terms (free-flyer root: q = [base position, base quaternion (x, y, z,
// w), joints], v = [base linear, base angular (local frame), joints]), the task terms, the
// contacts' terms, the generalized projectors over the tasks and the engaged contacts, the
// QP (the base rows of the equation of motion as equalities; torque limits, the joints'
// viable acceleration bounds, unilateral point forces in the inscribed friction pyramid and
// each contact's load bound) solved with ProxQP under the cycle's budget, and the blend of
// the QPs at the ends of every running contact switch.
//
// Units: torques [N m], forces [N] (world axes, at each contact point), accelerations of
// the base in Pinocchio's convention, task terms in task units.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "gproj/controller.hpp"
#include "gproj/timeline.hpp"

namespace gproj {

// the contacts up to which every set of loaded contacts has its solver made at construction
constexpr int kPreallocatedContacts = 6;

struct ContactSpec {
  int frame = -1;
  int kind = 0;                // 0: surface (6 rows, forces at the points), 1: point (3 rows, one force)
  std::vector<double> points;  // n_points x 3 [m] in the frame, row-major (a point contact: its origin)
  double mu = 0.7;             // friction coefficient (the inscribed pyramid is used)
  double f_max = 1e3;          // [N] the contact's largest normal load
  std::string name;            // for the messages (a row's label)
};

class WholeBody {
 public:
  // options: mode must be kDynamics; tau_limit, damping, q_min... per actuated joint.
  WholeBody(std::shared_ptr<Model> model, std::vector<TaskSpec> tasks, std::vector<ContactSpec> contacts,
            Options options);
  ~WholeBody();

  int nv() const { return nv_; }
  int nq() const { return nq_; }
  int n_act() const { return na_; }
  int m() const { return m_; }
  int nt() const { return nt_; }
  int task_dim(int i) const;  // i in [0, nt)
  int nc() const { return nc_; }
  int nf() const { return nf_; }
  int n_in() const { return n_in_; }

  void set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda, const double* ff,
                 bool has_accel);
  void set_target(int i, const double* p, const double* v, const double* a);
  void set_weight(int i, double w);  // task i's scalar weight (the next cycle uses it)
  void set_rotation(int i, const double* R);
  void reset();
  void set_budget(double seconds) { o_.budget = seconds; }
  // The contacts' measured normal loads this cycle, summed [N] (Options::mass_estimate 2).
  void observe_loads(double total);
  double mass_scale() const;  // the estimate of the plant's mass over the model's (1 when off)
  // Set it (mass_estimate 0 only: a twin that follows another controller's estimate).
  void set_mass_scale(double alpha);
  double budget() const { return o_.budget; }

  // One cycle at q (nq), v (nv), the tasks' priority matrix alpha (nt x nt, row-major), the
  // contacts' activations s (nc, in [0, 1]) and, for each contact being switched, whether it
  // is being engaged (engaging, nc: 1 or 0). Returns a Code (controller.hpp).
  int step(const double* q, const double* v, const double* alpha, const double* s, const double* engaging);
  // One cycle at q, v and time t [s]: alpha, the contacts' activations and engagements (at
  // t - lag [s]) and the paths' targets sampled from the timeline.
  int step_at(const double* q, const double* v, double t, double lag);

  // The priority and contact schedules and the tasks' target paths (filled by the caller).
  Timeline timeline;

  // Every result of the last step in one buffer (one copy for the caller), as layout() says:
  // tau, E, W, alpha, ddq, forces, s (the activations used), loads (each contact's commanded
  // normal load [N]: the sum of its points' f_z), active (-1, 0, 1, 2), moved (1 when an
  // activation differs from the last solved cycle's, or no cycle was solved since the reset).
  Vec out;
  const std::vector<Controller::Slot>& layout() const { return layout_; }

  // results of the last step
  Vec tau;     // actuated joints [N m]
  Vec ddq;     // nv
  Vec forces;  // nf: each contact's point forces [N], world axes
  Vec E, dE, W;  // task errors, rates, commands (desired task accelerations), blended
  Eigen::VectorXi active;  // the main end's inequality rows: -1 at the lower bound, 1 upper, 2 both, 0
  int iterations = 0, solves = 0, ends = 0, n_active = 0;
  bool polished = false, solved_by_active_set = false;
  double solve_time = 0.0, cycle_time = 0.0;
  // where the last step's time went [s]: model terms; task and contact terms; projectors;
  // the command (task blocks, each end's QP assembly, the blend); the QP solves
  std::array<double, 6> stage_times{};
  std::string status, message;

  const RowMat& jacobian() const { return J_; }  // the tasks' stacked Jacobian (m x nv)
  const std::vector<double>& projectors() const { return P_; }  // the main end's task projectors, nt x nv x nv
  const Vec& q_in() const;  // the last step's measured q and v (once checked finite)
  const Vec& v_in() const;
  // h(q, v) = C v + g [N m, N] of the last step that reached the model terms
  const Vec& nonlinear_effects() const;
  // the QP of the last solve: H, g, A, b, C, l, u
  const Mat& qp_H() const;
  const Vec& qp_g() const;
  const Mat& qp_A() const;
  const Vec& qp_b() const;
  const Mat& qp_C() const;
  const Vec& qp_l() const;
  const Vec& qp_u() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
  int nv_, nq_, na_, m_, nt_, nc_, nf_, nx_, n_in_;
  bool bad_time_ = false;  // step_at's t or lag is not finite: the cycle fails (non-finite state)
  Options o_;
  RowMat J_;
  std::vector<double> P_;
  std::vector<Controller::Slot> layout_;

  int cycle(const double* q, const double* v, const double* alpha, const double* s, const double* engaging);
  void pack(const double* alpha, const double* s);
  void mark_moved(int code, const double* s);
  std::string row_label(int k) const;
  void put_row_label(std::string& out, int k) const;  // (appended, no allocation)
  std::vector<double> s_prev_;  // the activations of the last solved cycle (NaN: none)
};

}  // namespace gproj
