// The compiled control cycle: see controller.hpp. Every formula mirrors the Python
// reference named in the comments; the order of operations follows it where that matters.
#include "gproj/controller.hpp"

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
#include <proxsuite/proxqp/dense/dense.hpp>

namespace gproj {

namespace px = proxsuite::proxqp;
using Clock = std::chrono::steady_clock;

namespace {

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

bool all_finite(const double* a, int n) {
  for (int k = 0; k < n; ++k)
    if (!std::isfinite(a[k])) return false;
  return true;
}

std::string fmt(const char* f, double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, x);
  return buf;
}

}  // namespace

struct Controller::Impl {
  std::shared_ptr<Model> model;
  Data data, data_safe;
  ProjectorKernel kernel;
  std::unique_ptr<px::dense::QP<double>> qp;
  bool qp_warm = false;
  double outer_time = -1.0;  // [s] per outer iteration: the largest measured, decaying 10 % a call
  // per task
  std::vector<Mat> kp, kd, kpa, kda;
  std::vector<Vec> ff, tp, tv, ta;
  std::vector<Eigen::Matrix3d> Rd;
  std::vector<bool> has_accel;
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> J6, dJ6;
  // cycle state
  Vec q, v, q_safe, drift, B, factors, lo, hi;
  Mat M, Minv, G, K, Mt, Sdyn;
  std::vector<double> N;  // nt x nv x nv, row-major
  RowMat Vsv;
  Vec bias, g, tau0, ddq0, a_free, Ssv;
  std::vector<Mat> Hblk, JWblk, Tblk;
  std::vector<Vec> fblk, adblk;
  std::vector<Eigen::LLT<Mat>> lltblk;
  Vec rank_r, rank_ex, tmp_n, tmp_n2;
  // active-set solves (exact optimum of a guessed active set), preallocated
  Vec asD, asY0, asY, asX, asCp, asLam, asR;
  Mat asHi, asCs, asHiCt, asS;
  std::map<int, Mat> asHb;
  std::map<int, Eigen::LLT<Mat>> asLLT;
  Eigen::LDLT<Mat> asLDLT;
  std::vector<int> asSide, asPrev, asIdx;
  bool asWarm = false, as_ok = false;
  std::vector<double> alpha_last;
  Eigen::LLT<Mat> llt;
  Clock::time_point t_start;
  std::vector<std::string> joint_names;

  Impl(std::shared_ptr<Model> m, const std::vector<int>& sizes, const Options& o)
      : model(std::move(m)), data(*model), data_safe(*model), kernel(sizes, model->nv, o.rtol, o.zero_tol, o.band) {}
};

Controller::Controller(std::shared_ptr<Model> model, std::vector<TaskSpec> tasks, Options options)
    : nv_(model->nv), m_(0), nt_((int)tasks.size()), nx_(0), n_in_(0), ns_(0), tasks_(std::move(tasks)),
      o_(std::move(options)) {
  if (nt_ == 0) throw std::invalid_argument("a controller needs at least one task");
  if (model->nq != model->nv) throw std::invalid_argument("the compiled cycle needs nq == nv (no free-flyer yet)");
  std::vector<int> sizes;
  row0_.push_back(0);
  for (const TaskSpec& t : tasks_) {
    int d = 0;
    switch (t.type) {
      case kPosture:
        d = (int)t.rows.size();
        if ((int)t.q_rows.size() != d) throw std::invalid_argument("posture task: rows and q_rows differ in size");
        for (int r : t.rows)
          if (r < 0 || r >= model->nv) throw std::invalid_argument("posture task: joint index out of range");
        for (int r : t.q_rows)
          if (r < 0 || r >= model->nq) throw std::invalid_argument("posture task: configuration index out of range");
        break;
      case kPosition:
        d = (int)t.rows.size();
        for (int r : t.rows)
          if (r < 0 || r > 2) throw std::invalid_argument("position task: axes must be among 0, 1, 2");
        break;
      case kOrientation:
        d = 3;
        break;
      case kPose:
        d = 6;
        break;
      default:
        throw std::invalid_argument("unknown task type");
    }
    if (t.type != kPosture && (t.frame < 0 || t.frame >= (int)model->nframes))
      throw std::invalid_argument("frame task: frame id out of range");
    if (t.type != kPosture && std::find(frames_.begin(), frames_.end(), t.frame) == frames_.end())
      frames_.push_back(t.frame);
    if (d <= 0) throw std::invalid_argument("a task needs at least one row");
    sizes.push_back(d);
    m_ += d;
    row0_.push_back(m_);
  }
  const int n = nv_;
  auto check = [n](const Vec& x, const char* name) {
    if (x.size() != n) throw std::invalid_argument(std::string(name) + " must have one entry per joint");
  };
  if (o_.mode != kAnalytical) {
    check(o_.damping, "damping");
    if (o_.torque_limits) check(o_.tau_limit, "tau_limit");
    if (o_.bounds) {
      check(o_.q_min, "q_min");
      check(o_.q_max, "q_max");
      check(o_.v_max, "v_max");
      check(o_.a_max, "a_max");
    }
  }
  if (o_.tau_limit.size() != n) o_.tau_limit = Vec::Constant(n, std::numeric_limits<double>::infinity());
  impl_ = std::make_unique<Impl>(std::move(model), sizes, o_);
  Impl& s = *impl_;
  for (int j = 0; j < n; ++j) s.joint_names.push_back("j" + std::to_string(j + 1));
  if ((int)s.model->names.size() == n + 1)
    for (int j = 0; j < n; ++j) s.joint_names[j] = s.model->names[j + 1];
  for (int i = 0; i < nt_; ++i) {
    const int d = sizes[i];
    s.kp.push_back(Mat::Identity(d, d));
    s.kd.push_back(Mat::Zero(d, d));
    s.kpa.push_back(Mat::Zero(d, d));
    s.kda.push_back(Mat::Zero(d, d));
    s.has_accel.push_back(false);
    s.ff.push_back(Vec::Zero(d));
    const int td = tasks_[i].type == kPosture ? d : 3;
    s.tp.push_back(Vec::Zero(td));
    s.tv.push_back(Vec::Zero(td));
    s.ta.push_back(Vec::Zero(td));
    s.Rd.push_back(Eigen::Matrix3d::Identity());
    s.J6.push_back(Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, n));
    s.dJ6.push_back(Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, n));
    s.Hblk.push_back(Mat::Zero(n, n));
    s.JWblk.push_back(Mat::Zero(n, d));
    s.Tblk.push_back(Mat::Zero(d, d));
    s.fblk.push_back(Vec::Zero(n));
    s.adblk.push_back(Vec::Zero(d));
    s.lltblk.emplace_back(n);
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
  s.rank_r = s.rank_ex = Vec::Zero(nt_);
  s.tmp_n = s.tmp_n2 = Vec::Zero(n);
  s.lo = s.hi = Vec::Zero(n);
  s.M = s.Minv = s.Mt = Mat::Zero(n, n);
  s.G = s.K = Mat::Zero(n, m_);
  s.bias = s.g = s.tau0 = s.ddq0 = s.a_free = Vec::Zero(n);
  s.N.assign((size_t)nt_ * n * n, 0.0);
  s.Ssv = Vec::Zero(m_);
  s.Vsv = RowMat::Zero(m_, n);
  ns_ = o_.bounds ? n : 0;
  if (o_.mode == kWrench) nx_ = m_ + ns_;
  if (o_.mode == kDynamics) nx_ = nt_ * n + ns_;
  n_in_ = o_.mode == kAnalytical ? 0 : (o_.torque_limits ? n : 0) + ns_;
  H_ = Mat::Zero(nx_, nx_);
  C_ = Mat::Zero(n_in_, nx_);
  gq_ = Vec::Zero(nx_);
  l_ = u_ = Vec::Zero(n_in_);
  x = Vec::Zero(nx_);
  active = Eigen::VectorXi::Zero(n_in_);
  row_lo = row_hi = row_val = Vec::Zero(n_in_);
  if (o_.mode == kDynamics) s.Sdyn = Mat::Zero(n, (Eigen::Index)nt_ * n);
  // the QP Hessian's diagonal blocks: one per task (wrench: its rows; dynamics: its nv
  // joint accelerations), then one per slack
  if (o_.mode == kWrench)
    for (int i = 0; i < nt_; ++i) hblocks_.emplace_back(row0_[i], row0_[i + 1] - row0_[i]);
  if (o_.mode == kDynamics)
    for (int i = 0; i < nt_; ++i) hblocks_.emplace_back(i * n, n);
  for (int k = 0; k < ns_; ++k) hblocks_.emplace_back(nx_ - ns_ + k, 1);
  for (const auto& blk : hblocks_) {
    s.asHb[blk.second] = Mat::Zero(blk.second, blk.second);
    s.asLLT.emplace(blk.second, Eigen::LLT<Mat>(blk.second));
  }
  s.asD = s.asY0 = s.asY = s.asX = Vec::Zero(nx_);
  s.asCp = s.asLam = s.asR = Vec::Zero(n_in_);
  s.asHi = Mat::Zero(nx_, nx_);
  s.asCs = Mat::Zero(n_in_, nx_);
  s.asHiCt = Mat::Zero(nx_, n_in_);
  s.asS = Mat::Zero(n_in_, n_in_);
  s.asLDLT = Eigen::LDLT<Mat>(n_in_);
  s.asSide.assign(n_in_, 0);
  s.asPrev.assign(n_in_, 0);
}

Controller::~Controller() = default;

void Controller::set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda,
                           const double* ff, bool has_accel) {
  Impl& s = *impl_;
  const int d = row0_[i + 1] - row0_[i];
  s.kp[i] = Eigen::Map<const RowMat>(kp, d, d);
  s.kd[i] = Eigen::Map<const RowMat>(kd, d, d);
  s.has_accel[i] = has_accel;
  if (has_accel) {
    s.kpa[i] = Eigen::Map<const RowMat>(kpa, d, d);
    s.kda[i] = Eigen::Map<const RowMat>(kda, d, d);
  }
  s.ff[i] = Eigen::Map<const Vec>(ff, d);
}

void Controller::set_target(int i, const double* p, const double* v, const double* a) {
  Impl& s = *impl_;
  const int k = (int)s.tp[i].size();
  s.tp[i] = Eigen::Map<const Vec>(p, k);
  s.tv[i] = Eigen::Map<const Vec>(v, k);
  s.ta[i] = Eigen::Map<const Vec>(a, k);
}

void Controller::set_rotation(int i, const double* R) {
  impl_->Rd[i] = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R);
}

void Controller::reset() {
  impl_->qp.reset();
  impl_->qp_warm = false;
  impl_->asWarm = false;
  solves = 0;
}

// ------------------------------------------------------------------------------ model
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
    pinocchio::computeJointJacobians(model, data, s.q);
    for (int f : frames_) pinocchio::updateFramePlacement(model, data, (pinocchio::FrameIndex)f);
    pinocchio::computeGeneralizedGravity(model, data, s.q);
  } else {
    // what computeAllTerms gives the reference (M, h, g, joint Jacobians, frames), without
    // the terms it adds that no formulation uses (centre of mass, energies): 3.2 -> 2.6 us
    pinocchio::computeJointJacobians(model, data, s.q);
    for (int f : frames_) pinocchio::updateFramePlacement(model, data, (pinocchio::FrameIndex)f);  // the tasks' only
    pinocchio::crba(model, data, s.q);
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    pinocchio::nonLinearEffects(model, data, s.q, s.v);
    if (o_.mode == kWrench) pinocchio::computeGeneralizedGravity(model, data, s.q);
    if (o_.mode == kDynamics) pinocchio::computeJointJacobiansTimeVariation(model, data, s.q, s.v);
  }
  gravity = data.g;
  return true;
}

// gproj_qp/tasks/*.py: e = desired - actual, de its rate, J (LOCAL_WORLD_ALIGNED), drift.
bool Controller::task_terms() {
  Impl& s = *impl_;
  const Model& model = *s.model;
  Data& data = s.data;
  const int n = nv_;
  const bool accel = o_.mode == kDynamics;
  for (int i = 0; i < nt_; ++i) {
    const TaskSpec& t = tasks_[i];
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    auto e = E.segment(r0, d);
    auto de = dE.segment(r0, d);
    auto dr = s.drift.segment(r0, d);
    auto ad = s.adblk[i].head(d);
    if (t.type == kPosture) {
      for (int k = 0; k < d; ++k) {
        e[k] = s.tp[i][k] - s.q[t.q_rows[k]];
        de[k] = s.tv[i][k] - s.v[t.rows[k]];
        J_.row(r0 + k).setZero();
        J_(r0 + k, t.rows[k]) = 1.0;
      }
      dr.setZero();
      ad = s.ta[i];
    } else {
      auto& J6 = s.J6[i];
      J6.setZero();
      pinocchio::getFrameJacobian(model, data, (pinocchio::FrameIndex)t.frame, pinocchio::LOCAL_WORLD_ALIGNED, J6);
      Eigen::Matrix<double, 6, 1> a6 = Eigen::Matrix<double, 6, 1>::Zero();
      if (accel) {
        auto& dJ6 = s.dJ6[i];
        dJ6.setZero();
        pinocchio::getFrameJacobianTimeVariation(model, data, (pinocchio::FrameIndex)t.frame,
                                                 pinocchio::LOCAL_WORLD_ALIGNED, dJ6);
        a6.noalias() = dJ6 * s.v;
      }
      const pinocchio::SE3& oMf = data.oMf[(size_t)t.frame];
      if (t.type == kPosition) {
        const Eigen::Vector3d p = oMf.translation();
        Eigen::Vector3d vel;
        vel.noalias() = J6.topRows(3) * s.v;
        for (int k = 0; k < d; ++k) {
          const int a = t.rows[k];
          e[k] = s.tp[i][a] - p[a];
          de[k] = s.tv[i][a] - vel[a];
          J_.row(r0 + k) = J6.row(a);
          dr[k] = a6[a];
          ad[k] = s.ta[i][a];
        }
      } else {
        Eigen::Vector3d w;
        w.noalias() = J6.bottomRows(3) * s.v;
        const Eigen::Vector3d eo = pinocchio::log3(Eigen::Matrix3d(s.Rd[i] * oMf.rotation().transpose()));
        if (t.type == kOrientation) {
          e = eo;
          de = -w;
          J_.block(r0, 0, 3, n) = J6.bottomRows(3);
          dr = a6.tail<3>();
          ad.setZero();
        } else {
          const Eigen::Vector3d p = oMf.translation();
          Eigen::Vector3d vel;
          vel.noalias() = J6.topRows(3) * s.v;
          e.head<3>() = s.tp[i] - p;
          e.tail<3>() = eo;
          de.head<3>() = s.tv[i] - vel;
          de.tail<3>() = -w;
          J_.block(r0, 0, 6, n) = J6;
          dr = a6;
          ad.head<3>() = s.ta[i];
          ad.tail<3>().setZero();
        }
      }
    }
    // PD laws (gproj_qp/tasks/base.py): w = Kp e + Kd de + w_ff; a* = xdd_d + Kp^a e + Kd^a de
    auto w = W.segment(r0, d);
    if (accel) {
      if (!s.has_accel[i]) return false;
      w = ad;
      w.noalias() += s.kpa[i] * e;
      w.noalias() += s.kda[i] * de;
      s.B.segment(r0, d) = w - dr;
    } else {
      w.noalias() = s.kp[i] * e;
      w.noalias() += s.kd[i] * de;
      w += s.ff[i];
    }
  }
  return all_finite(E.data(), m_) && all_finite(dE.data(), m_) && all_finite(W.data(), m_) &&
         all_finite(J_.data(), m_ * n);
}

// gproj_qp/controllers/qp_controller.py: priority_factors (hierarchy rank, clipped)
void Controller::priority_factors(const double* alpha) {
  Impl& s = *impl_;
  const int nt = nt_;
  Vec& r = s.rank_r;
  r.setZero();
  for (int i = 0; i < nt; ++i)
    for (int j = 0; j < nt; ++j) {
      if (i == j) continue;
      r[j] += alpha[i * nt + j];
      r[i] -= alpha[i * nt + j];
    }
  const double rmax = r.maxCoeff();
  Vec& ex = s.rank_ex;
  for (int i = 0; i < nt; ++i) ex[i] = std::clamp((r[i] - rmax) / 2.0, -4.0, 0.0);
  const double emin = ex.minCoeff();
  for (int i = 0; i < nt; ++i) s.factors[i] = std::pow(o_.priority_weight_ratio, ex[i] - emin);
}

// gproj_qp/controllers/joint_limits.py: JointLimitBounds.acceleration_bounds (signed form)
void Controller::joint_bounds(Vec& lo, Vec& hi) const {
  const Impl& s = *impl_;
  const Options& o = o_;
  for (int j = 0; j < nv_; ++j) {
    const double a = o.a_max[j], adt = a * o.bound_dt, adt2 = adt * adt, two_a = 2.0 * a;
    for (int side = 0; side < 2; ++side) {
      const double sg = side ? 1.0 : -1.0;
      const double sdq = sg * s.v[j];
      double b = std::numeric_limits<double>::infinity();
      const double L = side ? o.q_max[j] : o.q_min[j];
      if (o.bound_position && std::isfinite(L)) {
        const double D = sg * (L - s.q[j]);
        b = (std::sqrt(adt2 + two_a * (D > 0.0 ? D : 0.0)) - adt - sdq) / o.bound_dt;
        if (o.bound_damped) {
          double bd = o.bound_w * o.bound_w * D - 2.0 * o.bound_w * sdq;
          if (bd < -a) bd = -a;
          if (bd < b) b = bd;
        }
      }
      if (o.bound_velocity) {
        const double bv = (o.v_max[j] - sdq) / o.bound_tau_v;
        if (bv < b) b = bv;
      }
      if (side)
        hi[j] = b;
      else
        lo[j] = -b;
    }
  }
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
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    s.G.middleCols(r0, d).noalias() =
        Eigen::Map<const RowMat>(P_.data() + (size_t)i * n * n, n, n) * J_.middleRows(r0, d).transpose();
  }
  s.g = data.g;
  s.tau0.noalias() = s.G * W;
  s.tau0 += s.g;
  s.Mt = data.M;
  if (o_.implicit_damping) s.Mt.diagonal() += o_.control_dt * o_.damping;
  s.llt.compute(s.Mt);
  if (s.llt.info() != Eigen::Success) return kNotPositiveDefinite;
  s.bias = data.nle + o_.damping.cwiseProduct(s.v);
  s.ddq0 = s.tau0 - s.bias;
  s.llt.solveInPlace(s.ddq0);
  if (o_.bounds) joint_bounds(s.lo, s.hi);
  bool feasible = true;
  if (o_.torque_limits && ((s.tau0.cwiseAbs() - o_.tau_limit).maxCoeff() > 0.0)) feasible = false;
  if (o_.bounds && ((s.lo - s.ddq0).maxCoeff() > 0.0 || (s.ddq0 - s.hi).maxCoeff() > 0.0)) feasible = false;
  if (feasible && o_.skip_solve_when_feasible) {
    if (!all_finite(s.tau0.data(), n)) return kNonFiniteCommand;
    tau = s.tau0;
    ddq = s.ddq0;
    status = "unconstrained";
    return kUnconstrained;
  }
  s.Minv.setIdentity();
  s.llt.solveInPlace(s.Minv);
  s.K.noalias() = s.Minv * s.G;
  s.a_free = s.ddq0;
  s.a_free.noalias() -= s.K * W;
  H_.setZero();
  for (int i = 0; i < nt_; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    Mat& T = s.Tblk[i];
    T.noalias() = s.G.middleCols(r0, d).transpose() * s.K.middleCols(r0, d);
    T = (0.5 * (T + T.transpose())).eval();
    const auto Ji = J_.middleRows(r0, d);
    const double ref = (Ji * s.Minv * Ji.transpose()).trace();
    const double scale = std::max(ref / d, 1e-12);
    T.diagonal().array() += o_.wrench_regularisation * scale;
    const double wu = tasks_[i].weight;
    H_.block(r0, r0, d, d) = s.factors[i] * (wu != 1.0 ? (wu * T).eval() : T);
  }
  if (ns_) {
    const double wmax = H_.diagonal().head(m).maxCoeff();
    H_.diagonal().tail(ns_).setConstant(o_.slack_weight * wmax);
  }
  gq_.head(m) = -(H_.topLeftCorner(m, m) * W);
  gq_.tail(ns_).setZero();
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
  }
  Vec guess = Vec::Zero(nx_);
  guess.head(m) = W;
  W0 = W;  // the unconstrained commands w*, for the diagnostics
  const int code = solve_qp(guess);
  if (code != kSolved) return code;
  const Vec w = x.head(m);
  tau = s.g + s.G * w;
  if (o_.torque_limits) tau = tau.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
  ddq = s.a_free + s.K * w;
  W = w;
  if (!all_finite(tau.data(), n)) return kNonFiniteCommand;
  status = "ok";
  return kSolved;
}

// gproj_qp/controllers/qp_controller.py: _task_hessians and _command_dynamics
int Controller::command_dynamics() {
  Impl& s = *impl_;
  const int n = nv_, nt = nt_;
  const Data& data = s.data;
  s.kernel.block_nullspaces(J_.data(), s.N.data());
  if (o_.singularity_band > 0.0) s.kernel.block_svd(J_.data(), s.Ssv.data(), s.Vsv.data());
  ddq.setZero();
  for (int i = 0; i < nt; ++i) {
    const int r0 = row0_[i], d = row0_[i + 1] - r0;
    const auto Ji = J_.middleRows(r0, d);
    const double wi = s.factors[i] * tasks_[i].weight;
    Mat& JW = s.JWblk[i];
    JW.noalias() = Ji.transpose() * wi;
    Mat& Hi = s.Hblk[i];
    Hi.noalias() = JW * Ji;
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
    s.fblk[i].noalias() = -(JW * s.B.segment(r0, d));
    Eigen::LLT<Mat>& lltH = s.lltblk[i];
    lltH.compute(Hi);
    if (lltH.info() != Eigen::Success) return kNotPositiveDefinite;
    auto yi = Y.segment((Eigen::Index)i * n, n);
    yi = -s.fblk[i];
    lltH.solveInPlace(yi);
    const Eigen::Map<const RowMat> Pi(P_.data() + (size_t)i * n * n, n, n);
    ddq.noalias() += Pi * Y.segment((Eigen::Index)i * n, n);
    s.Sdyn.middleCols((Eigen::Index)i * n, n) = Pi;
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
  if (feasible && o_.skip_solve_when_feasible) {
    if (!all_finite(s.tau0.data(), n)) return kNonFiniteCommand;
    tau = s.tau0;
    status = "unconstrained";
    return kUnconstrained;
  }
  const int ny = nt * n;
  H_.setZero();
  for (int i = 0; i < nt; ++i) {
    H_.block((Eigen::Index)i * n, (Eigen::Index)i * n, n, n) = s.Hblk[i];
    gq_.segment((Eigen::Index)i * n, n) = s.fblk[i];
  }
  if (ns_) {
    const double hmax = H_.diagonal().head(ny).maxCoeff();
    H_.diagonal().tail(ns_).setConstant(o_.slack_weight * hmax);
    gq_.tail(ns_).setZero();
  }
  C_.setZero();
  int r = 0;
  if (o_.torque_limits) {
    C_.block(0, 0, n, ny).noalias() = s.Mt * s.Sdyn;
    l_.head(n) = -o_.tau_limit - s.bias;
    u_.head(n) = o_.tau_limit - s.bias;
    r = n;
  }
  if (ns_) {
    C_.block(r, 0, n, ny) = s.Sdyn;
    C_.block(r, ny, n, n).setIdentity();
    l_.segment(r, n) = s.lo;
    u_.segment(r, n) = s.hi;
  }
  Vec guess = Vec::Zero(nx_);
  guess.head(ny) = Y;
  Y0 = Y;  // the unconstrained per-task accelerations, for the diagnostics
  const int code = solve_qp(guess);
  if (code != kSolved) return code;
  Y = x.head(ny);
  ddq.noalias() = s.Sdyn * Y;
  tau = s.Mt * ddq + s.bias;
  if (o_.torque_limits) tau = tau.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
  if (!all_finite(tau.data(), n)) return kNonFiniteCommand;
  status = "ok";
  return kSolved;
}

// ------------------------------------------------------------------------------ solver
// gproj_qp/controllers/solvers.py: ProxQPSolver.solve (warm start, cold retry), each solve
// run in as few calls as the cycle's budget allows, the budget checked between them.
int Controller::solve_qp(const Vec& /*x_guess*/) {
  Impl& s = *impl_;
  const Clock::time_point t0 = Clock::now();
  ++solves;
  iterations = 0;
  polished = false;
  solved_by_active_set = false;
  prepare_active_set();
  // the previous cycle's active set, kept if it is still optimal (exactly: the KKT
  // conditions are checked): consecutive cycles rarely change it, and then no solver runs
  if (s.asWarm && o_.warm_active_set) {
    std::vector<int> side = s.asPrev;
    int passes = 0;
    if (active_set(side, passes)) {
      s.asPrev = side;
      iterations = passes;
      polished = solved_by_active_set = true;
      solve_time = seconds_since(t0);
      mark_active();
      return kSolved;
    }
  }
  const double budget = o_.budget;
  // the solver gets 3/4 of the budget; the rest tells an infeasible problem from a slow one
  auto out_of_time = [&]() { return budget > 0.0 && seconds_since(t0) > 0.75 * budget; };
  // the outer iterations of the next call: all that are left without a budget; with one, as
  // many as the solver's share of it still fits at the measured time per outer iteration (80 %),
  // at least min_outer in all, chunk_iter while that time is unknown. Each call into ProxQP
  // restarts its inner tolerance schedule (calls of one iteration each made a warm solve of a
  // whole-body QP take 91 outer iterations where one call takes 3 to 6).
  auto batch = [&](int left, int outer) -> int {
    if (budget <= 0.0) return left;
    const int floor_ = std::max(o_.min_outer - outer, 1);
    if (s.outer_time <= 0.0) return std::min(left, std::max(o_.chunk_iter, floor_));
    const double fits = 0.8 * (0.75 * budget - seconds_since(t0)) / s.outer_time;
    const int n = fits > (double)left ? left : (int)std::max(fits, 0.0);
    return std::min(left, std::max(n, floor_));
  };
  auto run = [&](int max_outer) -> px::QPSolverOutput {
    int outer = 0;
    for (;;) {
      s.qp->settings.max_iter = batch(max_outer - outer, outer);
      const Clock::time_point c0 = Clock::now();
      s.qp->solve();
      const double dt = seconds_since(c0);
      const int done = (int)s.qp->results.info.iter_ext;
      iterations += (int)s.qp->results.info.iter;
      outer += done;
      if (done > 0) s.outer_time = std::max(dt / done, 0.9 * s.outer_time);
      const px::QPSolverOutput st = s.qp->results.info.status;
      if (st != px::QPSolverOutput::PROXQP_MAX_ITER_REACHED) return st;
      if (outer >= max_outer) return st;
      // the budget stops a solve only after its first min_outer iterations, so that a pause
      // of the machine does not fail a solve that would converge in a few
      if (outer >= o_.min_outer && out_of_time()) return px::QPSolverOutput::PROXQP_NOT_RUN;  // marks the budget
      if (done == 0) return st;  // no progress possible
    }
  };
  px::QPSolverOutput st = px::QPSolverOutput::PROXQP_NOT_RUN;
  const bool warm = s.qp != nullptr && s.qp_warm;
  if (warm) {
    s.qp->update(H_, gq_, proxsuite::nullopt, proxsuite::nullopt, C_, l_, u_, false);
    st = run(o_.warm_max_iter);
    if (st == px::QPSolverOutput::PROXQP_SOLVED) {
      x = s.qp->results.x;
      polished = polish();
      s.asWarm = polished;
      if (polished) s.asPrev = s.asSide;
      solve_time = seconds_since(t0);
      mark_active();
      return kSolved;
    }
    if (iterations > 0 && out_of_time()) st = px::QPSolverOutput::PROXQP_NOT_RUN;
  }
  // a cold start (equilibration and a first factorization: a few hundred microseconds on a
  // hard problem) only if most of the budget is left
  const bool time_for_cold = !warm || budget <= 0.0 || seconds_since(t0) < 0.25 * budget;
  if (!(warm && st == px::QPSolverOutput::PROXQP_NOT_RUN) && time_for_cold) {
    s.qp = std::make_unique<px::dense::QP<double>>(nx_, 0, n_in_);
    px::Settings<double>& set = s.qp->settings;
    set.eps_abs = o_.eps;
    set.eps_rel = 0.0;
    set.eps_primal_inf = 1e-8;  // solvers.py INFEASIBILITY_EPS (ProxQP's 1e-4 declared feasible QPs infeasible)
    set.eps_dual_inf = 1e-8;
    set.verbose = false;
    set.max_iter_in = o_.max_iter_in;
    set.initial_guess = px::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    s.qp->init(H_, gq_, proxsuite::nullopt, proxsuite::nullopt, C_, l_, u_);
    st = run(o_.max_iter);
  }
  if (st == px::QPSolverOutput::PROXQP_SOLVED) {
    s.qp_warm = true;
    x = s.qp->results.x;
    polished = polish();
    s.asWarm = polished;
    if (polished) s.asPrev = s.asSide;
    solve_time = seconds_since(t0);
    mark_active();
    return kSolved;
  }
  s.asWarm = false;
  solve_time = seconds_since(t0);
  s.qp.reset();  // a failed solve must not poison the next warm start
  s.qp_warm = false;
  if (!time_for_cold && st == px::QPSolverOutput::PROXQP_MAX_ITER_REACHED) st = px::QPSolverOutput::PROXQP_NOT_RUN;
  // the elastic check only with half the budget left: it tells an infeasible problem from a
  // slow one, and is stopped at the budget
  const bool time_for_check = budget <= 0.0 || seconds_since(t0) < 0.5 * budget;
  if (time_for_check && st != px::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE &&
      st != px::QPSolverOutput::PROXQP_DUAL_INFEASIBLE) {
    std::string rows;
    const int inf = elastic_check(t0, rows);
    if (inf == 1) {
      solve_time = seconds_since(t0);
      status = "qp failed (infeasible)";
      message = "proxqp: the constraints cannot all hold: " + rows;
      const std::string diag = gravity_diagnosis();
      if (!diag.empty()) message += "; " + diag;
      return kSolverFailed;
    }
  }
  solve_time = seconds_since(t0);
  std::string why;
  switch (st) {
    case px::QPSolverOutput::PROXQP_NOT_RUN:
      why = "out of the cycle's time budget (" + fmt("%.0f", budget * 1e6) + " us) after " +
            std::to_string(iterations) + " iterations";
      status = "qp failed (budget exceeded)";
      break;
    case px::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE:
      why = "the problem is infeasible (primal infeasibility detected)";
      status = "qp failed (infeasible)";
      break;
    case px::QPSolverOutput::PROXQP_DUAL_INFEASIBLE:
      why = "the problem is dual infeasible";
      status = "qp failed (infeasible)";
      break;
    default:
      why = "no convergence within " + std::to_string(iterations) + " iterations";
      status = "qp failed (max iterations)";
      break;
  }
  message = "proxqp: " + why;
  const std::string diag = gravity_diagnosis();
  if (!diag.empty()) message += "; " + diag;
  return kSolverFailed;
}

// gproj_qp/controllers/qp_problem.py: active_set_solve. Given a guess of the rows at a
// bound (side: -1 lower, 1 upper, 2 both, 0 free), the exact optimum with those rows held
// as equalities solves an equality-constrained QP; it is computed in variables scaled to a
// unit Hessian diagonal, through the Schur complement of the block-diagonal Hessian's
// inverse. Rows the exact point violates (by more than 1e-9 (1 + |bound|)) join the set,
// rows whose multiplier has the wrong sign leave it, for at most 4 passes. True (x and side
// set) when that settles: the KKT conditions then hold and x is the QP's unique optimum.
void Controller::prepare_active_set() {
  Impl& s = *impl_;
  s.asD = H_.diagonal().cwiseMax(1e-300).cwiseSqrt().cwiseInverse();
  s.asCs.noalias() = C_ * s.asD.asDiagonal();
  s.as_ok = true;
  // the Hessian is block diagonal: its inverse, y0 = -H^-1 g and H^-1 C^T block by block
  for (const auto& blk : hblocks_) {
    const int b0 = blk.first, bn = blk.second;
    Mat& Hb = s.asHb[bn];
    Hb.noalias() = s.asD.segment(b0, bn).asDiagonal() * H_.block(b0, b0, bn, bn) * s.asD.segment(b0, bn).asDiagonal();
    Eigen::LLT<Mat>& llt = s.asLLT[bn];
    llt.compute(Hb);
    if (llt.info() != Eigen::Success) {
      s.as_ok = false;
      return;
    }
    auto y0 = s.asY0.segment(b0, bn);
    y0 = -(s.asD.segment(b0, bn).cwiseProduct(gq_.segment(b0, bn)));
    llt.solveInPlace(y0);
    auto hict = s.asHiCt.middleRows(b0, bn);
    hict = s.asCs.middleCols(b0, bn).transpose();
    llt.solveInPlace(hict);
  }
}

bool Controller::active_set(std::vector<int>& side, int& passes) {
  Impl& s = *impl_;
  const int nx = nx_, ni = n_in_;
  passes = 0;
  if (ni == 0 || nx == 0 || !s.as_ok) return false;
  std::vector<int>& idx = s.asIdx;
  for (int pass = 0; pass < 4; ++pass) {
    ++passes;
    idx.clear();
    for (int k = 0; k < ni; ++k)
      if (side[k] != 0) idx.push_back(k);
    const int na = (int)idx.size();
    Vec& y = s.asY;
    y = s.asY0;
    auto lam = s.asLam.head(na);
    if (na > 0) {
      auto S = s.asS.topLeftCorner(na, na);
      auto r = s.asR.head(na);
      for (int a = 0; a < na; ++a) {
        const double b = side[idx[a]] == -1 ? l_[idx[a]] : u_[idx[a]];
        r[a] = s.asCs.row(idx[a]).dot(s.asY0) - b;
        for (int c = 0; c < na; ++c) S(a, c) = s.asCs.row(idx[a]).dot(s.asHiCt.col(idx[c]));
      }
      s.asLDLT.compute(S);
      if (s.asLDLT.info() != Eigen::Success) return false;
      lam = s.asLDLT.solve(r);
      if (!((S * lam - r).norm() <= 1e-9 * (1.0 + r.norm())) || !all_finite(lam.data(), na)) return false;
      for (int a = 0; a < na; ++a) y.noalias() -= s.asHiCt.col(idx[a]) * lam[a];
    }
    Vec& xp = s.asX;
    xp = s.asD.cwiseProduct(y);
    s.asCp.noalias() = C_ * xp;
    bool changed = false;
    const double lmax = na ? lam.cwiseAbs().maxCoeff() : 0.0;
    const double tol_lam = 1e-9 * (1.0 + lmax);
    for (int a = 0; a < na; ++a) {
      const int k = idx[a];
      if ((side[k] == -1 && lam[a] > tol_lam) || (side[k] == 1 && lam[a] < -tol_lam)) {
        side[k] = 0;
        changed = true;
      }
    }
    for (int k = 0; k < ni; ++k) {
      if (side[k] != 0) continue;
      if (std::isfinite(l_[k]) && s.asCp[k] < l_[k] - 1e-9 * (1.0 + std::fabs(l_[k]))) {
        side[k] = -1;
        changed = true;
      } else if (std::isfinite(u_[k]) && s.asCp[k] > u_[k] + 1e-9 * (1.0 + std::fabs(u_[k]))) {
        side[k] = 1;
        changed = true;
      }
    }
    if (!changed) {
      if (!all_finite(xp.data(), nx)) return false;
      x = xp;
      return true;
    }
  }
  return false;
}

// the rows a solver's answer x leaves at a finite bound (within 1e-6 (1 + |bound|))
void Controller::sides_from_x(std::vector<int>& side) const {
  const Vec cx = C_ * x;
  for (int k = 0; k < n_in_; ++k) {
    side[k] = 0;
    const bool fl = std::isfinite(l_[k]), fu = std::isfinite(u_[k]);
    if (fu && u_[k] - cx[k] <= 1e-6 * (1.0 + std::fabs(u_[k]))) side[k] = 1;
    if (fl && cx[k] - l_[k] <= 1e-6 * (1.0 + std::fabs(l_[k]))) side[k] = -1;
    if (fl && fu && l_[k] == u_[k]) side[k] = 2;
  }
}

// polish: the exact optimum on the active set of the solver's answer
bool Controller::polish() {
  Impl& s = *impl_;
  sides_from_x(s.asSide);
  int passes = 0;
  return active_set(s.asSide, passes);
}

// gproj_qp/controllers/qp_problem.py: elastic_check. min 1/2 ||s||^2 + mu/2 ||x||^2
// subject to l <= C x + s <= u (rows of C scaled to unit norm): 1 if the least-squares
// violation is not zero (the rows that conflict are listed), 0 if it is, -1 if undecided.
int Controller::elastic_check(Clock::time_point t0, std::string& rows) {
  Impl& s = *impl_;
  const int nx = nx_, ni = n_in_;
  if (ni == 0) return 0;
  Vec scale(ni);
  for (int k = 0; k < ni; ++k) {
    const double nr = C_.row(k).norm();
    scale[k] = nr > 0.0 ? nr : 1.0;
  }
  Mat He = Mat::Zero(nx + ni, nx + ni);
  He.diagonal().head(nx).setConstant(1e-12);
  He.diagonal().tail(ni).setOnes();
  Mat Ce(ni, nx + ni);
  Ce.leftCols(nx) = scale.cwiseInverse().asDiagonal() * C_;
  Ce.rightCols(ni).setIdentity();
  const Vec ln = l_.cwiseQuotient(scale), un = u_.cwiseQuotient(scale);
  px::dense::QP<double> qp(nx + ni, 0, ni);
  qp.settings.eps_abs = 1e-8;
  qp.settings.eps_rel = 0.0;
  qp.settings.verbose = false;
  qp.settings.max_iter_in = 20;
  qp.settings.initial_guess = px::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
  qp.init(He, Vec::Zero(nx + ni), proxsuite::nullopt, proxsuite::nullopt, Ce, ln, un);
  const double budget = o_.budget;
  int outer = 0;
  for (;;) {
    qp.settings.max_iter = 1;
    qp.solve();
    outer += (int)qp.results.info.iter_ext;
    const px::QPSolverOutput st = qp.results.info.status;
    if (st == px::QPSolverOutput::PROXQP_SOLVED) break;
    if (st != px::QPSolverOutput::PROXQP_MAX_ITER_REACHED || outer >= 200 || qp.results.info.iter_ext == 0) return -1;
    if (budget > 0.0 && seconds_since(t0) > budget) return -1;
  }
  (void)s;
  bool any = false;
  std::ostringstream os;
  for (int k = 0; k < ni; ++k) {
    const double sv = qp.results.x[nx + k];
    const double b = std::max(std::isfinite(ln[k]) ? std::fabs(ln[k]) : 0.0, std::isfinite(un[k]) ? std::fabs(un[k]) : 0.0);
    if (std::fabs(sv) > 1e-6 * (1.0 + b)) {
      os << (any ? ", " : "") << row_label(k) << " (off by " << fmt("%+.3g", sv * scale[k]) << ")";
      any = true;
    }
  }
  rows = os.str();
  return any ? 1 : 0;
}

std::string Controller::row_label(int k) const {
  const Impl& s = *impl_;
  int r = k;
  if (o_.torque_limits) {
    if (r < nv_) return "tau[" + s.joint_names[r] + "]";
    r -= nv_;
  }
  if (ns_ && r < nv_) return "ddq[" + s.joint_names[r] + "]";
  return "row" + std::to_string(k);
}

void Controller::mark_active() {
  n_active = 0;
  if (n_in_ == 0) return;
  row_val.noalias() = C_ * x;
  row_lo = l_;
  row_hi = u_;
  const double tol = 1e-7;
  for (int k = 0; k < n_in_; ++k) {
    active[k] = 0;
    if (row_val[k] - l_[k] <= tol * (1.0 + std::fabs(l_[k]))) active[k] = -1;
    if (u_[k] - row_val[k] <= tol * (1.0 + std::fabs(u_[k]))) active[k] = active[k] == -1 ? 2 : 1;
    n_active += active[k] == 0 ? 0 : (active[k] == 2 ? 2 : 1);
  }
}

// Why the limits cannot hold the robot, when the reason is knowable: gravity alone asks
// more than a joint's torque limit.
std::string Controller::gravity_diagnosis() {
  Impl& s = *impl_;
  if (!o_.torque_limits) return "";
  if (o_.mode == kDynamics) {  // its cycle does not compute g on its own
    pinocchio::computeGeneralizedGravity(*s.model, s.data_safe, s.q);
    gravity = s.data_safe.g;
  }
  std::ostringstream os;
  bool any = false;
  for (int j = 0; j < nv_; ++j) {
    const double need = std::fabs(gravity[j]);
    if (need > o_.tau_limit[j]) {
      os << (any ? ", " : "gravity alone needs ") << fmt("%.3g", need) << " N m at " << s.joint_names[j]
         << " (limit " << fmt("%.3g", o_.tau_limit[j]) << " N m)";
      any = true;
    }
  }
  if (any) os << ": the torque limits cannot hold the robot here";
  return os.str();
}

void Controller::compute_safe_torque() {
  Impl& s = *impl_;
  pinocchio::computeGeneralizedGravity(*s.model, s.data_safe, s.q_safe);
  safe_tau = s.data_safe.g.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
}

int Controller::fail(int code, const std::string& st, const std::string& msg) {
  if (!st.empty()) status = st;
  if (!msg.empty()) message = msg;
  compute_safe_torque();
  tau = safe_tau;
  cycle_time = seconds_since(impl_->t_start);
  return code;
}

int Controller::step(const double* q, const double* v, const double* alpha) {
  Impl& s = *impl_;
  s.t_start = Clock::now();
  status.clear();
  message.clear();
  iterations = 0;
  n_active = 0;
  solve_time = 0.0;
  if (n_in_) active.setZero();
  if (!update_model(q, v))
    return fail(kNonFiniteState, "non-finite state", "the measured q or dq contains NaN or inf");
  if (!task_terms()) return fail(kNonFiniteCommand, "non-finite task", "a task gave a non-finite term");
  s.kernel.stack_projectors(J_.data(), alpha, P_.data());
  if (o_.mode != kAnalytical) priority_factors(alpha);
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
  return code;
}

}  // namespace gproj
