// The compiled control cycle: see controller.hpp. Every formula mirrors the Python
// reference named in the comments; the order of operations follows it where that matters.
#include "gproj/controller.hpp"
#include "gproj/model_terms.hpp"
#include "gproj/small.hpp"
#include "gproj/util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <Eigen/Cholesky>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>

namespace gproj {

JointBoundSpec joint_bound_spec(const Options& o) {
  JointBoundSpec b;
  b.position = o.bound_position;
  b.velocity = o.bound_velocity;
  b.damped = o.bound_damped;
  b.q_min = o.q_min;
  b.q_max = o.q_max;
  b.v_max = o.v_max;
  b.a_max = o.a_max;
  b.dt = o.bound_dt;
  b.w = o.bound_w;
  b.tau_v = o.bound_tau_v;
  return b;
}

SolverSettings solver_settings(const Options& o) {
  SolverSettings s;
  s.max_iter = o.max_iter;
  s.warm_active_set = o.warm_active_set;
  return s;
}

void check_joint_options(const Options& o, int n, const char* what) {
  auto check = [n, what](const Vec& x, const char* name) {
    if (x.size() != n) throw std::invalid_argument(std::string(name) + " must have one entry per " + what);
  };
  check(o.damping, "damping");
  if (o.torque_limits) check(o.tau_limit, "tau_limit");
  if (o.bounds) {
    check(o.q_min, "q_min");
    check(o.q_max, "q_max");
    check(o.v_max, "v_max");
    check(o.a_max, "a_max");
  }
}

struct Controller::Impl {
  std::shared_ptr<Model> model;
  Data data, data_safe, data_com;
  BiasTerms bias_terms;  // h from the CRBA's joint placements (nonLinearEffects' passes)
  TaskSet tasks;
  ProjectorKernel kernel;
  JointBoundSpec bounds;
  SolverSettings solver;
  std::unique_ptr<BudgetedQP> qp;       // the QP with its slacks (joint bounds, user rows soft)
  std::unique_ptr<BudgetedQP> qp_hard;  // the same rows held exactly, without the slacks' columns
  Mat Hh, Ch, Ah;                       // the hard QP's H and C (the command variables' part)
  Vec gh;
  std::vector<int> hard_conflict;       // the last hard solve's certificate, when it was infeasible
  // cycle state
  Vec q, v, q_safe, drift, B, factors, lo, hi;
  Mat M, G, K, Z, YJ, Mt, Sdyn;  // Z = L^-1 G, YJ = L^-1 J^T (M~ = L L^T)
  Mat Cu_map;  // dynamics: Mt S, the torque's map (user constraints on tau)
  Vec ubase;   // the user constraints' rows at the unconstrained or constant part
  std::vector<double> N;  // nt x nv x nv, row-major
  // per task: the Jacobian block its N, singular values and vectors were computed from (a
  // block that did not move, a posture's, keeps them)
  std::vector<Vec> Jseen;
  std::vector<char> seen_valid;
  std::vector<double> w_seen, h_seen;  // and the weight its LLT, its block H_i were computed with (NaN: none)
  std::vector<double> sub_mass;  // per joint: its subtree's mass and mass times centre of mass (analytical g)
  std::vector<Eigen::Vector3d> sub_mc;
  std::vector<char> kept;  // per row of the SVDs: its direction kept in the span (not in N_i)
  std::vector<char> spectral;  // its SVD decides N_i: y_i from S and V (no H_i, no LLT)
  RowMat Vsv;
  Vec bias, g, tau0, ddq0, a_free, Ssv;
  std::vector<Mat> Hblk, JWblk, Tblk;
  std::vector<Vec> fblk;
  std::vector<SmallLLT> lltblk;
  Vec tmp_n, tmp_n2;
  Mat A0;  // no equalities
  Vec b0;
  SmallLLT llt;  // of M~ (the wrench formulation)
  Clock::time_point t_start;
  std::vector<std::string> joint_names;

  Impl(std::shared_ptr<Model> m, std::vector<TaskSpec> specs, const Options& o)
      : model(std::move(m)),
        data(*model),
        data_safe(*model),
        data_com(*model),
        bias_terms(*model),
        tasks(*model, std::move(specs)),
        kernel(tasks.sizes(), model->nv, o.rtol, o.zero_tol, o.band) {}
};

Controller::Controller(std::shared_ptr<Model> model, std::vector<TaskSpec> tasks, Options options)
    : nv_(model->nv), m_(0), nt_((int)tasks.size()), nx_(0), n_in_(0), ns_(0), o_(std::move(options)) {
  if (nt_ == 0) throw std::invalid_argument("a controller needs at least one task");
  if (model->nq != model->nv) throw std::invalid_argument("the compiled cycle needs nq == nv (no free-flyer yet)");
  for (const TaskSpec& t : tasks)
    if (t.type == kCom) throw std::invalid_argument("a fixed-base compiled cycle has no centre-of-mass task");
  const int n = nv_;
  if (o_.mode != kAnalytical) check_joint_options(o_, n, "joint");
  if (o_.tau_limit.size() != n) o_.tau_limit = Vec::Constant(n, std::numeric_limits<double>::infinity());
  impl_ = std::make_unique<Impl>(std::move(model), std::move(tasks), o_);
  status.reserve(kStatusCapacity);  // (a cycle's status and message then allocate nothing)
  message.reserve(kMessageCapacity);
  Impl& s = *impl_;
  m_ = s.tasks.m();
  row0_ = s.tasks.row0();
  const std::vector<int>& sizes = s.tasks.sizes();
  s.bounds = joint_bound_spec(o_);
  s.solver = solver_settings(o_);
  for (int j = 0; j < n; ++j) s.joint_names.push_back("j" + std::to_string(j + 1));
  if ((int)s.model->names.size() == n + 1)
    for (int j = 0; j < n; ++j) s.joint_names[j] = s.model->names[j + 1];
  for (int i = 0; i < nt_; ++i) {
    const int d = sizes[i];
    s.Hblk.push_back(Mat::Zero(n, n));
    s.JWblk.push_back(Mat::Zero(n, d));
    s.Tblk.push_back(Mat::Zero(d, d));
    s.fblk.push_back(Vec::Zero(n));
    s.lltblk.emplace_back();
  }
  J_ = RowMat::Zero(m_, n);
  P_.assign((size_t)nt_ * n * n, 0.0);
  tau = ddq = safe_tau = gravity = Vec::Zero(n);
  E = dE = W = W0 = Vec::Zero(m_);
  Y = Y0 = Vec::Zero((Eigen::Index)nt_ * n);
  s.q = s.v = Vec::Zero(n);
  s.q_safe = Vec::Zero(s.model->nq);
  s.drift = s.B = Vec::Zero(m_);
  s.factors = Vec::Ones(nt_);
  s.tmp_n = s.tmp_n2 = Vec::Zero(n);
  s.lo = s.hi = Vec::Zero(n);
  s.M = s.Mt = Mat::Zero(n, n);
  s.G = s.K = s.Z = s.YJ = Mat::Zero(n, m_);
  s.bias = s.g = s.tau0 = s.ddq0 = s.a_free = Vec::Zero(n);
  s.N.assign((size_t)nt_ * n * n, 0.0);
  s.Ssv = Vec::Zero(m_);
  s.kept.assign(m_, 0);
  s.sub_mass.assign((size_t)s.model->njoints, 0.0);
  s.sub_mc.assign((size_t)s.model->njoints, Eigen::Vector3d::Zero());
  s.Vsv = RowMat::Zero(m_, n);
  ns_ = o_.bounds ? n : 0;
  if (o_.mode == kAnalytical && !o_.constraints.empty())
    throw std::invalid_argument("user constraints need a QP formulation");
  for (const UserConstraint& c : o_.constraints) {
    const int k = (int)c.E.rows();
    if (c.E.cols() != n || k < 1 || c.lower.size() != k || c.upper.size() != k || (c.on != 0 && c.on != 1))
      throw std::invalid_argument("constraint '" + c.name + "': E must be k x " + std::to_string(n) +
                                  " (k >= 1), lower and upper k entries, on 0 (ddq) or 1 (tau)");
    for (int i = 0; i < k; ++i)
      if (!(c.lower[i] <= c.upper[i]) || !c.E.row(i).allFinite())
        throw std::invalid_argument("constraint '" + c.name + "': need finite E and lower <= upper (no NaN)");
    nu_ += k;
  }
  if (o_.mode == kWrench) nx_ = m_ + ns_ + nu_;
  if (o_.mode == kDynamics) nx_ = nt_ * n + ns_ + nu_;
  n_in_ = o_.mode == kAnalytical ? 0 : (o_.torque_limits ? n : 0) + ns_ + nu_;
  H_ = Mat::Zero(nx_, nx_);
  C_ = Mat::Zero(n_in_, nx_);
  gq_ = Vec::Zero(nx_);
  l_ = u_ = Vec::Zero(n_in_);
  x = Vec::Zero(nx_);
  active = Eigen::VectorXi::Zero(n_in_);
  row_lo = row_hi = row_val = Vec::Zero(n_in_);
  if (o_.mode == kDynamics) s.Sdyn = s.Cu_map = Mat::Zero(n, (Eigen::Index)nt_ * n);
  s.ubase = Vec::Zero(nu_);
  // the QP Hessian's diagonal blocks: one per task (wrench: its rows; dynamics: its nv
  // joint accelerations), then one per slack
  if (o_.mode == kWrench)
    for (int i = 0; i < nt_; ++i) hblocks_.emplace_back(row0_[i], row0_[i + 1] - row0_[i]);
  if (o_.mode == kDynamics)
    for (int i = 0; i < nt_; ++i) hblocks_.emplace_back(i * n, n);
  for (int k = 0; k < ns_ + nu_; ++k) hblocks_.emplace_back(nx_ - ns_ - nu_ + k, 1);
  s.qp = std::make_unique<BudgetedQP>(nx_, 0, n_in_, hblocks_);
  s.hard_conflict.reserve((size_t)n_in_ + 1);  // (copied from the hard solve's: no allocation)
  s.A0 = Mat::Zero(0, nx_);
  s.b0 = Vec::Zero(0);
  if (ns_ + nu_ > 0) {
    const int nvar = nx_ - ns_ - nu_;
    std::vector<std::pair<int, int>> hard(hblocks_.begin(), hblocks_.end() - (ns_ + nu_));
    s.qp_hard = std::make_unique<BudgetedQP>(nvar, 0, n_in_, hard);
    s.Hh = Mat::Zero(nvar, nvar);
    s.Ch = Mat::Zero(n_in_, nvar);
    s.Ah = Mat::Zero(0, nvar);
    s.gh = Vec::Zero(nvar);
  }
  timeline = Timeline(nt_, s.tasks.target_sizes(), 0);
  // the results' buffer
  auto slot = [&](const char* name, int size) { add_slot(layout_, name, size); };
  slot("tau", n);
  slot("E", m_);
  slot("W", m_);
  slot("alpha", nt_ * nt_);
  slot("info", 3);  // the solve's time [s], iterations and active rows
  if (o_.mode != kAnalytical) {
    slot("ddq", n);
    slot("active", n_in_);
  }
  if (o_.mode == kWrench) slot("W0", m_);
  if (o_.mode == kDynamics) {
    slot("Y", nt_ * n);
    slot("Y0", nt_ * n);
    slot("J", m_ * n);
  }
  out = Vec::Zero(layout_size(layout_));
}

Controller::~Controller() = default;

void Controller::pack(const double* alpha) {
  double* o = out.data();
  auto put = [&](const double* src, int size) {
    std::copy(src, src + size, o);
    o += size;
  };
  const int n = nv_;
  put(tau.data(), n);
  put(E.data(), m_);
  put(W.data(), m_);
  put(alpha, nt_ * nt_);
  *o++ = solve_time;
  *o++ = iterations;
  *o++ = n_active;
  if (o_.mode != kAnalytical) {
    put(ddq.data(), n);
    for (int k = 0; k < n_in_; ++k) *o++ = active[k];
  }
  if (o_.mode == kWrench) put(W0.data(), m_);
  if (o_.mode == kDynamics) {
    put(Y.data(), nt_ * n);
    put(Y0.data(), nt_ * n);
    put(J_.data(), m_ * n);
  }
}

int Controller::step(const double* q, const double* v, const double* alpha) {
  const int code = cycle(q, v, alpha);
  pack(alpha);
  return code;
}

int Controller::step_at(const double* q, const double* v, double t) {
  const Clock::time_point t0 = Clock::now();
  bad_time_ = !std::isfinite(t);  // (the schedules keep their last values; the cycle fails)
  if (!bad_time_) timeline.evaluate(t, 0.0);
  if (!bad_time_ && timeline.has_paths())
    for (int i = 0; i < nt_; ++i)
      if (timeline.path_kind(i))
        impl_->tasks.set_target(i, timeline.p[i].data(), timeline.v[i].data(), timeline.a[i].data());
  const double sampled = seconds_since(t0);
  const int code = cycle(q, v, timeline.alpha.data());
  pack(timeline.alpha.data());
  stage_times[5] = sampled;
  cycle_time += sampled;
  return code;
}

const Vec& Controller::q_in() const { return impl_->q; }
const Vec& Controller::q_safe() const { return impl_->q_safe; }
const Vec& Controller::v_in() const { return impl_->v; }
const Vec& Controller::nonlinear_effects() const { return impl_->data.nle; }

void Controller::set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda,
                           const double* ff, bool has_accel) {
  impl_->tasks.set_gains(i, kp, kd, kpa, kda, ff, has_accel);
}

void Controller::set_gains(int i, const std::vector<double>& kp, const std::vector<double>& kd,
                           const std::vector<double>& kpa, const std::vector<double>& kda, const std::vector<double>& ff) {
  if (i < 0 || i >= nt_) throw std::out_of_range("set_gains: task index out of range");
  const size_t d = (size_t)task_dim(i);
  const bool accel = !kpa.empty() || !kda.empty();
  if (kp.size() != d * d || kd.size() != d * d || (accel && (kpa.size() != d * d || kda.size() != d * d)) ||
      (!ff.empty() && ff.size() != d))
    throw std::invalid_argument("set_gains: task " + std::to_string(i) + " takes " + std::to_string(d) + " x " +
                                std::to_string(d) + " gains and a feed-forward of " + std::to_string(d));
  const std::vector<double> zero(d, 0.0);
  set_gains(i, kp.data(), kd.data(), accel ? kpa.data() : nullptr, accel ? kda.data() : nullptr,
            ff.empty() ? zero.data() : ff.data(), accel);
}

void Controller::set_target(int i, const double* p, const double* v, const double* a) {
  impl_->tasks.set_target(i, p, v, a);
}

void Controller::set_rotation(int i, const double* R) { impl_->tasks.set_rotation(i, R); }
void Controller::set_weight(int i, double w) { impl_->tasks.set_weight(i, w); }

void Controller::reset() {
  impl_->qp->reset();
  if (impl_->qp_hard) impl_->qp_hard->reset();
  solves = 0;
}

// ------------------------------------------------------------------------------ model
// g (into data.g) from what computeJointJacobians leaves (the placements data.oMi and the
// joint Jacobians data.J, world frame), no pass of computeGeneralizedGravity: gravity's
// wrench on the subtree of each joint j, at the world origin, is (m g0, c x m g0) with m the
// subtree's mass and c its centre of mass, and g_k = -J_k . that wrench for each of j's
// columns k (the power of gravity at unit joint velocity, negated). mass, mc: njoints each.
static void gravity_from_jacobians(const Model& model, Data& data, std::vector<double>& mass, std::vector<Eigen::Vector3d>& mc) {
  const int nj = model.njoints;
  const Eigen::Vector3d g0 = model.gravity.linear();
  for (int j = 1; j < nj; ++j) {
    const pinocchio::Inertia& Y = model.inertias[(size_t)j];
    mass[(size_t)j] = Y.mass();
    mc[(size_t)j] = Y.mass() * data.oMi[(size_t)j].act(Y.lever());
  }
  for (int j = nj - 1; j > 0; --j) {
    const auto p = model.parents[(size_t)j];
    if (p > 0) {
      mass[p] += mass[(size_t)j];
      mc[p] += mc[(size_t)j];
    }
    const Eigen::Vector3d f = mass[(size_t)j] * g0, n = mc[(size_t)j].cross(g0);
    const int iv = model.idx_vs[(size_t)j], nvj = model.nvs[(size_t)j];
    for (int k = iv; k < iv + nvj; ++k)
      data.g[k] = -(data.J.col(k).head<3>().dot(f) + data.J.col(k).tail<3>().dot(n));
  }
}

// gproj_qp/state.py: computeAllTerms (QP backends) or the kinematics and g (analytical).
bool Controller::update_model(const double* q, const double* v) {
  Impl& s = *impl_;
  const int n = nv_;
  if (!all_finite(q, s.model->nq) || !all_finite(v, n)) return false;
  s.q = Eigen::Map<const Vec>(q, s.model->nq);
  s.v = Eigen::Map<const Vec>(v, n);
  const Model& model = *s.model;
  Data& data = s.data;
  if (o_.mode == kAnalytical) {
    pinocchio::computeJointJacobians(model, data, pin_arg(s.q));
    for (int f : s.tasks.frames()) pinocchio::updateFramePlacement(model, data, (pinocchio::FrameIndex)f);
    gravity_from_jacobians(model, data, s.sub_mass, s.sub_mc);
  } else {
    // what computeAllTerms gives the reference (M, h, g, joint Jacobians, frames), without
    // the terms it adds that no formulation uses (centre of mass, energies): 3.2 -> 2.6 us.
    // The world-convention CRBA leaves the joint placements and Jacobians (what
    // computeJointJacobians computes) on its way to M.
    pinocchio::crba(model, data, pin_arg(s.q), pinocchio::Convention::WORLD);
    for (int f : s.tasks.frames()) pinocchio::updateFramePlacement(model, data, (pinocchio::FrameIndex)f);  // the tasks' only
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    s.bias_terms.compute(model, data, s.q, s.v);  // nonLinearEffects on the CRBA's placements
    // g = -Ag_lin^T g0 (computeAllTerms' formula): the world-convention CRBA leaves the
    // momentum matrix Ag (each subtree's composite inertia times its joint's column), so
    // gravity needs no pass of its own
    data.g.noalias() = -data.Ag.middleRows<3>(pinocchio::Force::LINEAR).transpose() * model.gravity.linear();
    // the dynamics formulation's task drifts come from nonLinearEffects' accelerations at
    // ddq = 0 (frame_drift): no pass of computeJointJacobiansTimeVariation
  }
  gravity = data.g;
  return true;
}

// gproj_qp/tasks/*.py (TaskSet); dynamics: b = a* - drift
bool Controller::task_terms() {
  Impl& s = *impl_;
  const bool accel = o_.mode == kDynamics;
  if (s.tasks.compute(*s.model, s.data, s.data_com, s.q, s.v, accel, E, dE, J_, s.drift, W) != 0) return false;
  if (accel) s.B = W - s.drift;
  return true;
}

void Controller::priority_factors(const double* alpha) {
  gproj::priority_factors(alpha, nt_, o_.priority_weight_ratio, impl_->factors);
}

void Controller::joint_bounds(Vec& lo, Vec& hi) const {
  gproj::joint_bounds(impl_->bounds, impl_->q.data(), impl_->v.data(), nv_, lo, hi);
}

// ------------------------------------------------------------------------------ commands
// gproj_qp/controllers/analytical.py: tau = g + sum_i P_i J_i^T w_i
int Controller::command_analytical() {
  Impl& s = *impl_;
  const int n = nv_;
  tau = s.data.g;
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    s.tmp_n.noalias() = J_.middleRows(r0, d).transpose() * W.segment(r0, d);
    tau.noalias() += Eigen::Map<const RowMat>(P_.data() + (size_t)i * n * n, n, n) * s.tmp_n;
  }
  if (!all_finite(tau.data(), n)) return kNonFiniteCommand;
  ddq.setConstant(std::numeric_limits<double>::quiet_NaN());
  status = "ok";
  return kUnconstrained;
}

// gproj_qp/controllers/qp_controller.py: _command_wrench
int Controller::command_wrench() {
  Impl& s = *impl_;
  const int n = nv_, m = m_;
  const Data& data = s.data;
  // tau0 = g + sum_i P_i (J_i^T w_i), as the analytical torque: G = [P_i J_i^T] only when
  // the QP is solved
  s.g = data.g;
  s.tau0 = s.g;
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    s.tmp_n.noalias() = J_.middleRows(r0, d).transpose() * W.segment(r0, d);
    s.tau0.noalias() += Eigen::Map<const RowMat>(P_.data() + (size_t)i * n * n, n, n) * s.tmp_n;
  }
  s.Mt = data.M;
  if (o_.implicit_damping) s.Mt.diagonal() += o_.control_dt * o_.damping;
  if (!s.llt.compute(s.Mt)) return kNotPositiveDefinite;
  s.bias = data.nle + o_.damping.cwiseProduct(s.v);
  s.ddq0 = s.tau0 - s.bias;
  s.llt.solve_in_place(s.ddq0);
  if (o_.bounds) joint_bounds(s.lo, s.hi);
  bool feasible = true;
  if (o_.torque_limits && ((s.tau0.cwiseAbs() - o_.tau_limit).maxCoeff() > 0.0)) feasible = false;
  if (o_.bounds && ((s.lo - s.ddq0).maxCoeff() > 0.0 || (s.ddq0 - s.hi).maxCoeff() > 0.0)) feasible = false;
  if (feasible && nu_ && !user_feasible(s.tau0, s.ddq0)) feasible = false;
  if (feasible && o_.skip_solve_when_feasible) {
    if (!all_finite(s.tau0.data(), n)) return kNonFiniteCommand;
    tau = s.tau0;
    ddq = s.ddq0;
    status = "unconstrained";
    return kUnconstrained;
  }
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    small_product(s.G.middleCols(r0, d), Eigen::Map<const RowMat>(P_.data() + (size_t)i * n * n, n, n),
                  J_.middleRows(r0, d).transpose());
  }
  // M~^-1 without forming it (M~ = L L^T): Z = L^-1 G, K = M~^-1 G = L^-T Z, the blocks
  // G_i^T M~^-1 G_i = Z_i^T Z_i and the scales trace(J_i M~^-1 J_i^T) = ||L^-1 J_i^T||_F^2
  s.Z = s.G;
  small_lower_solve(s.llt.factor(), s.Z, false);
  s.K = s.Z;
  small_lower_solve(s.llt.factor(), s.K, true);
  s.YJ = J_.transpose();
  small_lower_solve(s.llt.factor(), s.YJ, false);
  s.a_free = s.ddq0;
  s.a_free.noalias() -= s.K * W;
  H_.setZero();
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    Mat& T = s.Tblk[i];
    small_product(T, s.Z.middleCols(r0, d).transpose(), s.Z.middleCols(r0, d));
    for (int a = 0; a < d; ++a)  // exactly symmetric
      for (int b = a + 1; b < d; ++b) T(a, b) = T(b, a) = 0.5 * (T(a, b) + T(b, a));
    const double ref = s.YJ.middleCols(r0, d).squaredNorm();
    const double scale = std::max(ref / d, 1e-12);
    T.diagonal().array() += o_.wrench_regularisation * scale;
    H_.block(r0, r0, d, d) = (s.factors[i] * s.tasks.specs()[i].weight) * T;
  }
  if (ns_ + nu_) {
    const double wmax = H_.diagonal().head(m).maxCoeff();
    H_.diagonal().tail(ns_ + nu_).setConstant(o_.slack_weight * wmax);
  }
  gq_.head(m).noalias() = H_.topLeftCorner(m, m) * W;
  gq_.head(m) = -gq_.head(m);
  gq_.tail(ns_ + nu_).setZero();
  C_.setZero();
  int r = 0;
  if (o_.torque_limits) {
    C_.block(0, 0, n, m) = s.G;
    l_.head(n) = -o_.tau_limit - s.g;
    u_.head(n) = o_.tau_limit - s.g;
    r = n;
  }
  if (ns_) {
    C_.block(r, 0, n, m) = s.K;
    C_.block(r, m, n, n).setIdentity();
    l_.segment(r, n) = s.lo - s.a_free;
    u_.segment(r, n) = s.hi - s.a_free;
    r += n;
  }
  if (nu_) user_rows(r, m, s.g, s.G, s.a_free, s.K);
  W0 = W;  // the unconstrained commands w*, for the diagnostics
  const int code = solve_qp();
  if (code != kSolved) return code;
  W = x.head(m);
  tau = s.g;
  tau.noalias() += s.G * W;
  if (o_.torque_limits) tau = tau.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
  ddq = s.a_free;
  ddq.noalias() += s.K * W;
  if (!all_finite(tau.data(), n)) return kNonFiniteCommand;
  return solved_status();
}

// gproj_qp/controllers/qp_controller.py: _task_hessians and _command_dynamics
// N_i = I - Pi(span of block i's rows), the rank decided at rtol on the unit rows
// (ProjectorKernel::block_nullspace), from the block's SVD already made (block_svd: S in
// task units, V its unit right singular vectors) when that SVD decides every direction the
// same way: with top and low the block's longest and shortest rows, the unit rows Jn = D J /
// top (D = diag(top / |row|), I <= D <= top / low) have sigma_k(Jn) >= sigma_k(J / top) and
// sigma_k(Jn) <= (top / low) sigma_k(J / top), so a direction with S / top > rtol is kept by
// both and one with (S / low) < rtol dropped by both. False (N not written) when a direction
// lies between, or a row is at or below the kernel's zero tolerance: block_nullspace decides.
bool Controller::nullspace_from_svd(const double* Ji, int d, int r0, double* N) {
  Impl& s = *impl_;
  const int n = nv_;
  double top = 0.0, low = std::numeric_limits<double>::infinity();
  for (int k = 0; k < d; ++k) {
    double nr = 0.0;
    for (int j = 0; j < n; ++j) nr += Ji[(size_t)k * n + j] * Ji[(size_t)k * n + j];
    nr = std::sqrt(nr);
    top = std::max(top, nr);
    low = std::min(low, nr);
  }
  const double rtol = s.kernel.rtol();
  if (!(top > 0.0) || !(low > s.kernel.zero_tol() * top)) return false;
  Eigen::Map<RowMat> Nm(N, n, n);
  Nm.setIdentity();
  for (int k = 0; k < d; ++k) {
    const double sk = s.Ssv[r0 + k];
    s.kept[r0 + k] = sk > rtol * top;
    if (sk > rtol * top) {
      const auto vk = s.Vsv.row(r0 + k);
      Nm.noalias() -= vk.transpose() * vk;
    } else if (!(sk < rtol * low)) {
      return false;
    }
  }
  return true;
}

// Task i's block of the dynamics formulation's Hessian, H_i = w_i J_i^T J_i + c N_i (c =
// nullspace_regularisation trace(w_i J_i^T J_i) / d) + sum_k lam2_k v_k v_k^T over its
// singular values s_k within the band (0 < s_k < eps = singularity_band max s, lam2_k = (eps^2
// - s_k^2) w_i), at weight w_i, and with llt its Cholesky factor: each kept from the last
// cycle that made it with the same rows and weight. False: H_i is not positive definite.
bool Controller::dynamics_block(int i, double wi, bool llt) {
  Impl& s = *impl_;
  const int n = nv_, r0 = row0_[i], d = row0_[i + 1] - r0;
  Mat& Hi = s.Hblk[i];
  if (wi != s.h_seen[i]) {
    const auto Ji = J_.middleRows(r0, d);
    Mat& JW = s.JWblk[i];
    JW.noalias() = Ji.transpose() * wi;
    small_product(Hi, JW, Ji);
    const double scale = std::max(Hi.trace() / d, 1e-12);
    Hi += (o_.nullspace_regularisation * scale) * Eigen::Map<const RowMat>(s.N.data() + (size_t)i * n * n, n, n);
    if (o_.singularity_band > 0.0) {
      double smax = 0.0;
      for (int k = 0; k < d; ++k) smax = std::max(smax, s.Ssv[r0 + k]);
      const double eps = o_.singularity_band * smax;
      for (int k = 0; k < d; ++k) {
        const double sk = s.Ssv[r0 + k];
        if (!(sk > 0.0 && sk < eps)) continue;
        const double lam2 = (eps * eps - sk * sk) * wi;
        const auto vk = s.Vsv.row(r0 + k);
        Hi.noalias() += lam2 * vk.transpose() * vk;
      }
    }
    s.h_seen[i] = wi;
    s.w_seen[i] = std::numeric_limits<double>::quiet_NaN();
  }
  if (llt && wi != s.w_seen[i]) {
    if (!s.lltblk[i].compute(Hi)) return false;
    s.w_seen[i] = wi;
  }
  return true;
}

int Controller::command_dynamics() {
  Impl& s = *impl_;
  const int n = nv_, nt = nt_;
  const Data& data = s.data;
  if (s.Jseen.empty()) {
    s.Jseen.resize(nt);
    s.seen_valid.assign(nt, 0);
    s.spectral.assign(nt, 0);
    s.w_seen.assign(nt, std::numeric_limits<double>::quiet_NaN());
    s.h_seen.assign(nt, std::numeric_limits<double>::quiet_NaN());
  }
  for (int i = 0; i < nt; ++i) {  // each task's own null space and singular directions
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    const double* Ji = J_.data() + (size_t)r0 * n;
    Vec& seen = s.Jseen[i];
    if (s.seen_valid[i] && std::memcmp(seen.data(), Ji, sizeof(double) * (size_t)d * n) == 0) continue;
    double* Ni = s.N.data() + (size_t)i * n * n;
    bool have_n = false;
    if (o_.singularity_band > 0.0) {
      s.kernel.block_svd(J_.data(), i, s.Ssv.data(), s.Vsv.data());
      have_n = nullspace_from_svd(Ji, d, r0, Ni);
    }
    if (!have_n) s.kernel.block_nullspace(J_.data(), i, Ni);
    s.spectral[i] = have_n;
    seen = Eigen::Map<const Vec>(Ji, (Eigen::Index)d * n);
    s.seen_valid[i] = 1;
    s.w_seen[i] = s.h_seen[i] = std::numeric_limits<double>::quiet_NaN();  // H_i, its LLT: to be recomputed
  }
  ddq.setZero();
  for (int i = 0; i < nt; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    const auto Ji = J_.middleRows(r0, d);
    const double wi = s.factors[i] * s.tasks.specs()[i].weight;
    s.fblk[i].noalias() = (-wi) * (Ji.transpose() * s.B.segment(r0, d));  // f_i = -w_i J_i^T b_i
    auto yi = Y.segment((Eigen::Index)i * n, n);
    if (s.spectral[i]) {
      // y_i = H_i^-1 (-f_i) from the block's SVD (J_i = sum_k s_k u_k v_k^T, the v_k
      // orthonormal): H_i = w_i J_i^T J_i + c N_i + sum lam2_k v_k v_k^T (below) has the
      // eigenvalue w_i s_k^2 (+ c where the direction was dropped from N_i's span, + lam2_k
      // within the singular band) on each v_k and c on the rest: no H_i, no LLT
      double smax = 0.0, fro = 0.0;
      for (int k = 0; k < d; ++k) {
        smax = std::max(smax, s.Ssv[r0 + k]);
        fro += s.Ssv[r0 + k] * s.Ssv[r0 + k];
      }
      const double c = o_.nullspace_regularisation * std::max(wi * fro / d, 1e-12);
      const double eps = o_.singularity_band * smax;
      Vec& rest = s.tmp_n;
      rest = -s.fblk[i];
      yi.setZero();
      for (int k = 0; k < d; ++k) {
        const double sk = s.Ssv[r0 + k];
        if (!(sk > 0.0)) continue;  // an exactly dependent row: no direction
        const auto vk = s.Vsv.row(r0 + k);
        double e = wi * sk * sk;
        if (!s.kept[r0 + k]) e += c;  // dropped from the span: in N_i
        if (sk < eps) e += (eps * eps - sk * sk) * wi;
        const double a = vk.dot(rest);
        rest.noalias() -= a * vk.transpose();
        yi.noalias() += (a / e) * vk.transpose();
      }
      yi += rest / c;
    } else {
      if (!dynamics_block(i, wi, true)) return kNotPositiveDefinite;
      yi = -s.fblk[i];
      s.lltblk[i].solve_in_place(yi);
    }
    const Eigen::Map<const RowMat> Pi(P_.data() + (size_t)i * n * n, n, n);
    ddq.noalias() += Pi * yi;
  }
  s.Mt = data.M;
  if (o_.implicit_damping) s.Mt.diagonal() += o_.control_dt * o_.damping;
  s.bias = data.nle + o_.damping.cwiseProduct(s.v);
  s.ddq0 = ddq;
  s.tau0.noalias() = s.Mt * s.ddq0;
  s.tau0 += s.bias;
  if (o_.bounds) joint_bounds(s.lo, s.hi);
  bool feasible = true;
  if (o_.torque_limits && ((s.tau0.cwiseAbs() - o_.tau_limit).maxCoeff() > 0.0)) feasible = false;
  if (o_.bounds && ((s.lo - s.ddq0).maxCoeff() > 0.0 || (s.ddq0 - s.hi).maxCoeff() > 0.0)) feasible = false;
  if (feasible && nu_ && !user_feasible(s.tau0, s.ddq0)) feasible = false;
  if (feasible && o_.skip_solve_when_feasible) {
    if (!all_finite(s.tau0.data(), n)) return kNonFiniteCommand;
    tau = s.tau0;
    status = "unconstrained";
    return kUnconstrained;
  }
  const int ny = nt * n;
  H_.setZero();
  for (int i = 0; i < nt; ++i) {
    if (!dynamics_block(i, s.factors[i] * s.tasks.specs()[i].weight, false)) return kNotPositiveDefinite;
    H_.block((Eigen::Index)i * n, (Eigen::Index)i * n, n, n) = s.Hblk[i];
    gq_.segment((Eigen::Index)i * n, n) = s.fblk[i];
    s.Sdyn.middleCols((Eigen::Index)i * n, n) = Eigen::Map<const RowMat>(P_.data() + (size_t)i * n * n, n, n);
  }
  if (ns_ + nu_) {
    const double hmax = H_.diagonal().head(ny).maxCoeff();
    H_.diagonal().tail(ns_ + nu_).setConstant(o_.slack_weight * hmax);
    gq_.tail(ns_ + nu_).setZero();
  }
  C_.setZero();
  int r = 0;
  if (o_.torque_limits) {
    small_product(C_.block(0, 0, n, ny), s.Mt, s.Sdyn);
    l_.head(n) = -o_.tau_limit - s.bias;
    u_.head(n) = o_.tau_limit - s.bias;
    r = n;
  }
  if (ns_) {
    C_.block(r, 0, n, ny) = s.Sdyn;
    C_.block(r, ny, n, n).setIdentity();
    l_.segment(r, n) = s.lo;
    u_.segment(r, n) = s.hi;
    r += n;
  }
  if (nu_) {
    s.tmp_n2.setZero();
    small_product(s.Cu_map, s.Mt, s.Sdyn);  // tau = bias + Mt S y, ddq = S y
    user_rows(r, ny, s.bias, s.Cu_map, s.tmp_n2, s.Sdyn);
  }
  Y0 = Y;  // the unconstrained per-task accelerations, for the diagnostics
  const int code = solve_qp();
  if (code != kSolved) return code;
  Y = x.head(ny);
  ddq.noalias() = s.Sdyn * Y;
  tau = s.bias;
  tau.noalias() += s.Mt * ddq;
  if (o_.torque_limits) tau = tau.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
  if (!all_finite(tau.data(), n)) return kNonFiniteCommand;
  return solved_status();
}

// gproj_qp/controllers/qp_controller.py: _solved_status. A QP solved with its rows held
// exactly is kSolved, or kLimited when gravity alone exceeds a torque limit; one that needed
// the slacks (solve_qp: the rows certified infeasible) met every hard limit and relaxed the
// joint bounds and user rows no torque within the limits could meet: kLimited, the message
// names the certificate and each row missed by more than 1e-6 (1 + |bound|).
int Controller::solved_status() {
  Impl& s = *impl_;
  status.clear();
  message.clear();
  if (!relaxed_) {
    // held exactly; the robot's own weight beyond a torque limit still makes it limited
    if (!gravity_diagnosis(message)) {
      put(status, "ok");
      return kSolved;
    }
    put(status, "limited");
    put(message, "; the closest feasible torque was sent");
    return kLimited;
  }
  put(status, "limited");
  put(message, "the joint bounds and constraints cannot all hold with the torque available (");
  for (size_t k = 0; k < s.hard_conflict.size(); ++k) {
    if (k) put(message, ", ");
    put_row_label(message, s.hard_conflict[k]);
  }
  put(message, "): ");
  bool any = false;
  const int s0 = nx_ - ns_ - nu_;
  for (int j = 0; j < ns_; ++j) {
    const double sj = x[s0 + j];
    const double b = sj > 0.0 ? s.lo[j] : s.hi[j];
    if (!(std::fabs(sj) > 1e-6 * (1.0 + std::fabs(b)))) continue;
    if (any) put(message, ", ");
    putf(message, "ddq[%s] %s %.4g rad/s^2 missed by %.3g", s.joint_names[j].c_str(), sj > 0.0 ? ">=" : "<=", b,
         std::fabs(sj));
    any = true;
  }
  int k0 = s0 + ns_;
  for (const UserConstraint& c : o_.constraints) {
    for (int i = 0; i < c.E.rows(); ++i) {
      const double si = x[k0 + i];
      const double b = si > 0.0 ? c.lower[i] : c.upper[i];
      if (!(std::fabs(si) > 1e-6 * (1.0 + std::fabs(b)))) continue;
      if (any) put(message, ", ");
      putf(message, "%s[%d] %s %.4g %s missed by %.3g", c.name.c_str(), i, si > 0.0 ? ">=" : "<=", b,
           c.on == 0 ? "rad/s^2" : "N m", std::fabs(si));
      any = true;
    }
    k0 += (int)c.E.rows();
  }
  if (!any) put(message, "each missed by less than 1e-6 of its bound");
  put(message, "; the closest feasible torque was sent");
  if (gravity_diagnosis_needed()) {
    put(message, "; ");
    gravity_diagnosis(message);
  }
  return kLimited;
}

// the user constraints' rows of the QP from row r: tau = tau0 + tau_map x[0..nvar), ddq =
// ddq0 + ddq_map x[0..nvar); each row's slack in its column after the joint bounds'
void Controller::user_rows(int r, int nvar, const Vec& tau0, const Mat& tau_map, const Vec& ddq0, const Mat& ddq_map) {
  int sc = nvar + ns_, u0 = 0;
  Vec& base = impl_->ubase;
  for (const UserConstraint& c : o_.constraints) {
    const int k = (int)c.E.rows();
    const bool on_tau = c.on == 1;
    C_.block(r, 0, k, nvar).noalias() = c.E * (on_tau ? tau_map : ddq_map);
    C_.block(r, sc, k, k).setIdentity();
    base.segment(u0, k).noalias() = c.E * (on_tau ? tau0 : ddq0);
    l_.segment(r, k) = c.lower - base.segment(u0, k);
    u_.segment(r, k) = c.upper - base.segment(u0, k);
    r += k;
    sc += k;
    u0 += k;
  }
}

// whether the unconstrained tau and ddq meet every user constraint
bool Controller::user_feasible(const Vec& tau0, const Vec& ddq0) const {
  Vec& v = impl_->ubase;
  int u0 = 0;
  for (const UserConstraint& c : o_.constraints) {
    const int k = (int)c.E.rows();
    v.segment(u0, k).noalias() = c.E * (c.on == 1 ? tau0 : ddq0);
    if ((c.lower - v.segment(u0, k)).maxCoeff() > 0.0 || (v.segment(u0, k) - c.upper).maxCoeff() > 0.0) return false;
    u0 += k;
  }
  return true;
}

// ------------------------------------------------------------------------------ solver
// BudgetedQP (qp_solve.cpp) within what is left of the cycle's budget (it runs from the
// cycle's start); a failure says why: out of time, or the rows that cannot hold together.
int Controller::solve_qp() {
  Impl& s = *impl_;
  const Clock::time_point t0 = Clock::now();
  ++solves;
  relaxed_ = false;
  s.hard_conflict.clear();
  BudgetedQP* used = s.qp.get();
  int out;
  iterations = 0;
  if (s.qp_hard) {
    // every row held exactly first (the slacks' columns left out): the usual case; only when
    // the rows cannot all hold (certified) the slacks take the least they must
    const int nvar = nx_ - ns_ - nu_;
    s.Hh = H_.topLeftCorner(nvar, nvar);
    s.gh = gq_.head(nvar);
    s.Ch = C_.leftCols(nvar);
    out = s.qp_hard->solve(s.Hh, s.gh, s.Ah, s.b0, s.Ch, l_, u_, s.solver, s.t_start, o_.budget);
    iterations = s.qp_hard->iterations;
    used = s.qp_hard.get();
    if (out == kQPSolved) {
      x.head(nvar) = s.qp_hard->x;
      x.tail(ns_ + nu_).setZero();
    } else if (out == kQPInfeasible) {
      s.hard_conflict = s.qp_hard->conflict;
      relaxed_ = true;
      out = s.qp->solve(H_, gq_, s.A0, s.b0, C_, l_, u_, s.solver, s.t_start, o_.budget);
      iterations += s.qp->iterations;
      used = s.qp.get();
      if (out == kQPSolved) x = s.qp->x;
    }
  } else {
    out = s.qp->solve(H_, gq_, s.A0, s.b0, C_, l_, u_, s.solver, s.t_start, o_.budget);
    iterations = s.qp->iterations;
    if (out == kQPSolved) x = s.qp->x;
  }
  BudgetedQP& qp = *used;
  polished = qp.polished;
  solved_by_active_set = qp.solved_by_active_set;
  solve_time = seconds_since(t0);
  if (out == kQPSolved) {
    active = qp.active;
    n_active = qp.n_active;
    row_val = qp.row_val;
    row_lo = l_;
    row_hi = u_;
    return kSolved;
  }
  status.clear();
  message.clear();
  put(message, "qp: ");
  switch (out) {
    case kQPOutOfTime:
      putf(message, "out of the cycle's time budget (%.3g us) after %d steps", o_.budget * 1e6, iterations);
      put(status, "qp failed (budget exceeded)");
      break;
    case kQPInfeasible: {
      put(message, "the constraints cannot all hold: ");
      for (size_t k = 0; k < qp.conflict.size(); ++k) {
        if (k) put(message, ", ");
        put_row_label(message, qp.conflict[k]);
      }
      put(status, "qp failed (infeasible)");
      break;
    }
    case kQPNotConvex:
      put(message, "the QP's Hessian is not positive definite (or not finite)");
      put(status, "qp failed (error)");
      break;
    default:
      putf(message, "no convergence within %d steps", iterations);
      put(status, "qp failed (max iterations)");
      break;
  }
  if (gravity_diagnosis_needed()) {
    put(message, "; ");
    gravity_diagnosis(message);
  }
  return kSolverFailed;
}

void Controller::put_row_label(std::string& out, int k) const {
  const Impl& s = *impl_;
  int r = k;
  if (o_.torque_limits) {
    if (r < nv_) return putf(out, "tau[%s]", s.joint_names[r].c_str());
    r -= nv_;
  }
  if (ns_) {
    if (r < nv_) return putf(out, "ddq[%s]", s.joint_names[r].c_str());
    r -= nv_;
  }
  for (const UserConstraint& c : o_.constraints) {
    if (r < c.E.rows()) return putf(out, "%s[%d]", c.name.c_str(), r);
    r -= (int)c.E.rows();
  }
  putf(out, "row%d", k);
}

std::string Controller::row_label(int k) const {
  std::string out;
  out.reserve(kStatusCapacity);
  put_row_label(out, k);
  return out;
}

bool Controller::gravity_diagnosis_needed() const {
  return o_.torque_limits && (gravity.cwiseAbs() - o_.tau_limit).maxCoeff() > 0.0;
}

// Why the limits cannot hold the robot, when the reason is knowable: gravity alone asks
// more than a joint's torque limit (appended to out; false when it does not)
bool Controller::gravity_diagnosis(std::string& out) const {
  if (!gravity_diagnosis_needed()) return false;
  const Impl& s = *impl_;
  bool any = false;
  for (int j = 0; j < nv_; ++j) {
    const double need = std::fabs(gravity[j]);
    if (need > o_.tau_limit[j]) {
      putf(out, "%s%.3g N m at %s (limit %.3g N m)", any ? ", " : "gravity alone needs ", need,
           s.joint_names[j].c_str(), o_.tau_limit[j]);
      any = true;
    }
  }
  put(out, ": the torque limits cannot hold the robot here");
  return true;
}

void Controller::compute_safe_torque() {
  Impl& s = *impl_;
  pinocchio::computeGeneralizedGravity(*s.model, s.data_safe, pin_arg(s.q_safe));
  safe_tau = s.data_safe.g.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
}

int Controller::fail(int code, const char* st, const char* msg) {
  if (*st) {
    status.clear();
    put(status, st);
  }
  if (*msg) {
    message.clear();
    put(message, msg);
  }
  compute_safe_torque();
  tau = safe_tau;
  cycle_time = seconds_since(impl_->t_start);
  return code;
}

int Controller::cycle(const double* q, const double* v, const double* alpha) {
  Impl& s = *impl_;
  s.t_start = Clock::now();
  status.clear();
  message.clear();
  iterations = 0;
  n_active = 0;
  solve_time = 0.0;
  if (n_in_) active.setZero();
  stage_times.fill(0.0);
  if (!all_finite(q, impl_->model->nq) || !all_finite(v, nv_))
    return fail(kNonFiniteState, "non-finite state", "the measured q or dq contains NaN or inf");
  if (bad_time_) {
    bad_time_ = false;
    return fail(kNonFiniteState, "non-finite time", "the cycle's time t is NaN or inf");
  }
  // (before the model terms: an implausible state is never computed with, nor kept as valid)
  if (!plausible(q, v, nv_, false, o_.plausible_q_lo, o_.plausible_q_hi, o_.plausible_v_abs, 0.0, 0.0, 0.0))
    return fail(kImplausibleState, "implausible state", "the measured q or dq lies beyond its plausible bounds");
  update_model(q, v);
  const Clock::time_point t1 = Clock::now();
  stage_times[0] = std::chrono::duration<double>(t1 - s.t_start).count();
  if (!task_terms()) return fail(kNonFiniteCommand, "non-finite task", "a task gave a non-finite term");
  const Clock::time_point t2 = Clock::now();
  stage_times[1] = std::chrono::duration<double>(t2 - t1).count();
  s.kernel.stack_projectors(J_.data(), alpha, P_.data());
  if (o_.mode != kAnalytical) priority_factors(alpha);
  const Clock::time_point t3 = Clock::now();
  stage_times[2] = std::chrono::duration<double>(t3 - t2).count();
  int code;
  switch (o_.mode) {
    case kAnalytical:
      code = command_analytical();
      break;
    case kWrench:
      code = command_wrench();
      break;
    default:
      code = command_dynamics();
      break;
  }
  if (code < 0) {
    if (code == kNotPositiveDefinite) return fail(code, "numerical error", "a mass or task matrix is not positive definite");
    if (code == kNonFiniteCommand) return fail(code, "non-finite command", "the command is not finite");
    return fail(code, "", "");
  }
  s.q_safe = s.q;
  cycle_time = seconds_since(s.t_start);
  stage_times[4] = solve_time;
  stage_times[3] = std::max(0.0, seconds_since(t3) - solve_time);
  return code;
}

}  // namespace gproj
