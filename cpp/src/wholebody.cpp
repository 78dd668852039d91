// The compiled floating-base cycle: see wholebody.hpp. Every formula mirrors
// gproj_qp/controllers/wholebody.py (WholeBodyController: _state_terms, _blend_ends,
// _solve, _drift_compensation, _friction_rows) and gproj_qp/contacts.py (Contact.terms).
#include "gproj/model_terms.hpp"
#include "gproj/util.hpp"
#include "gproj/wholebody.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>

namespace gproj {

namespace {

constexpr double kInf = 1e20;  // a bound ProxQP treats as none (wholebody.py: _INF)

// gproj_qp/controllers/mass_estimate.py: MassEstimate
struct MassEstimate {
  int mode = 0;  // 0 off, 1 joints, 2 loads
  double beta = 0.0, alpha = 1.0, num = 0.0, den = 0.0, weight = 0.0, loads = -1.0;
  double t = std::numeric_limits<double>::quiet_NaN();       // this cycle's time [s] (NaN: none)
  double t_prev = std::numeric_limits<double>::quiet_NaN();  // the remembered cycle's
  std::vector<std::vector<char>> holds;  // per velocity index: the contacts whose frame it supports
  bool has_prev = false;
  int nrows = 0;
  std::vector<int> rows;
  Mat Mp;
  Vec hp, vp, rhs, y;
  void reset() {
    alpha = 1.0;
    num = den = mode == 2 ? weight : 0.0;  // loads: from alpha = 1 (mass_estimate.py)
    loads = -1.0;
    has_prev = false;
    t_prev = std::numeric_limits<double>::quiet_NaN();
  }
};

struct EndSolver {
  std::unique_ptr<BudgetedQP> qp;
  std::unique_ptr<BudgetedQP> soft;  // the same QP with the joint bounds' slacks (made when first needed)
  long used = -2;  // the cycle it was last used at
};

}  // namespace

struct WholeBody::Impl {
  std::shared_ptr<Model> model;
  Data data, data_com;
  BiasTerms bias_terms;  // h from the CRBA's joint placements (nonLinearEffects' passes)
  TaskSet tasks;
  std::vector<ContactSpec> contacts;
  ProjectorKernel kernel;  // blocks: the tasks, then the contacts
  JointBoundSpec bounds;
  SolverSettings solver;
  std::vector<std::pair<int, int>> hblocks;
  std::map<std::vector<char>, EndSolver> ends;  // one solver per set of loaded contacts
  long cycle = 0;
  std::vector<int> cdim, cnp, crow0, cf0;  // per contact: rows, points, first row in Jall, first force
  std::vector<int> frames;                  // every frame read (tasks and contacts)
  // cycle terms
  Vec q, v, drift, Dv, h, factors, gmax, lo, hi, a0, k0, wend;
  Mat M, F, B, MB, Hy;
  Vec gy;
  RowMat Jall;
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> J6;
  std::vector<Mat> Gc;
  std::vector<Vec> dc;
  std::vector<RowMat> gJ;  // each task's Jacobian when its gmax was computed (gmax is cached on it)
  std::vector<double> Pall, alpha_all;
  std::vector<char> part_key;  // the engaged contacts the task part (a0, B, MB, Hy, gy) was computed for
  bool part_valid = false;
  // the QP of one end
  Mat H, A, C;
  Vec g, b, l, u;
  // the same with a slack on each joint bound (when its rows cannot all hold): [x; s]
  Mat Hs, As, Cs;
  Vec gs;
  std::vector<std::pair<int, int>> hblocks_soft;
  MassEstimate mass;
  // per task, preallocated: J P J^T (symmetrised), its damping R, b, the eigensolver
  std::vector<Mat> Gm, Rt, GG;
  std::vector<Vec> bt, ft;
  std::vector<Eigen::SelfAdjointEigenSolver<Mat>> est;
  std::vector<Vec> td, ts, wt;  // its tridiagonal form's diagonals, a workspace for Q
  std::vector<Mat> Vt;          // the eigenvectors
  std::vector<Eigen::Tridiagonalization<Mat>> tri;
  Clock::time_point t_start;
  double hscale = 1.0;
  // preallocated per cycle (the cycle allocates nothing): the running switches, the ends'
  // weights, activations and loads, the keys of the engaged and the loaded contacts, the
  // relaxed bounds' message; the drift compensation's terms per count of engaged rows
  std::vector<int> switching;
  std::vector<double> weight, s_end, load;
  std::vector<char> key, lkey;
  std::string limited;
  std::vector<Mat> dJF, dA, dU, dV;
  std::vector<Vec> ddF, dy;
  std::vector<Eigen::LLT<Mat>> dllt;
  std::vector<Eigen::JacobiSVD<Mat>> dsvd;
  Vec te, de;

  Impl(std::shared_ptr<Model> m, std::vector<TaskSpec> specs, std::vector<ContactSpec> cs, const Options& o,
       const std::vector<int>& block_sizes)
      : model(std::move(m)),
        data(*model),
        data_com(*model),
        bias_terms(*model),
        tasks(*model, std::move(specs)),
        contacts(std::move(cs)),
        kernel(block_sizes, model->nv, o.rtol, o.zero_tol, o.band) {}
};

namespace {

std::vector<int> all_blocks(const Model& model, const std::vector<TaskSpec>& specs,
                            const std::vector<ContactSpec>& contacts) {
  std::vector<int> sizes = TaskSet(model, specs).sizes();
  for (const ContactSpec& c : contacts) sizes.push_back(c.kind == 0 ? 6 : 3);
  return sizes;
}

}  // namespace

WholeBody::WholeBody(std::shared_ptr<Model> model, std::vector<TaskSpec> tasks, std::vector<ContactSpec> contacts,
                     Options options)
    : nv_(model->nv), nq_(model->nq), na_(model->nv - 6), m_(0), nt_((int)tasks.size()), nc_((int)contacts.size()),
      nf_(0), nx_(0), n_in_(0), o_(std::move(options)) {
  const Model& mo = *model;
  if (mo.njoints < 2 || mo.joints[1].shortname() != "JointModelFreeFlyer" || mo.nq != mo.nv + 1)
    throw std::invalid_argument("the floating-base cycle needs a free-flyer root joint and 1-DoF joints after it");
  for (int j = 2; j < (int)mo.njoints; ++j)
    if (mo.joints[(size_t)j].nq() != 1 || mo.joints[(size_t)j].nv() != 1)
      throw std::invalid_argument("the floating-base cycle needs 1-DoF joints after the root");
  if (o_.mode != kDynamics) throw std::invalid_argument("the floating-base cycle runs the dynamics formulation");
  const int n = na_;
  check_joint_options(o_, n, "actuated joint");
  for (const ContactSpec& c : contacts) {
    if (c.frame < 0 || c.frame >= (int)mo.nframes) throw std::invalid_argument("contact: frame id out of range");
    if (c.kind != 0 && c.kind != 1) throw std::invalid_argument("contact: kind must be 0 (surface) or 1 (point)");
    const size_t np = c.points.size() / 3;
    if (c.points.size() % 3 != 0 || (c.kind == 0 && np < 3) || (c.kind == 1 && np != 1))
      throw std::invalid_argument("contact: points must be k x 3 (k >= 3 for a surface, 1 for a point)");
    if (!(c.mu > 0.0) || !(c.f_max > 0.0)) throw std::invalid_argument("contact: mu and f_max must be > 0");
  }
  if (nc_ > 16) throw std::invalid_argument("at most 16 contacts");
  const std::vector<int> sizes = all_blocks(mo, tasks, contacts);
  impl_ = std::make_unique<Impl>(std::move(model), std::move(tasks), std::move(contacts), o_, sizes);
  Impl& s = *impl_;
  m_ = s.tasks.m();
  s.bounds = joint_bound_spec(o_);
  s.solver = solver_settings(o_);
  // contact rows make degenerate vertices (an unloaded point's five rows on three forces):
  // the step takes more passes to settle there (wholebody.py polishes with as many)
  s.solver.active_set_passes = 8;
  s.frames = s.tasks.frames();
  int row = m_;
  for (const ContactSpec& c : s.contacts) {
    const int dim = c.kind == 0 ? 6 : 3, np = (int)c.points.size() / 3;
    s.cdim.push_back(dim);
    s.cnp.push_back(np);
    s.crow0.push_back(row);
    s.cf0.push_back(nf_);
    row += dim;
    nf_ += 3 * np;
    if (std::find(s.frames.begin(), s.frames.end(), c.frame) == s.frames.end()) s.frames.push_back(c.frame);
    s.J6.push_back(Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, nv_));
    s.Gc.push_back(Mat::Zero(dim, 3 * np));
    s.dc.push_back(Vec::Zero(dim));
  }
  const int ny = m_;
  nx_ = ny + nf_;
  int nfric = 0;
  for (int k = 0; k < nc_; ++k) nfric += 5 * s.cnp[k] + 1;
  n_in_ = (o_.torque_limits ? n : 0) + (o_.bounds ? n : 0) + nfric;
  // the Hessian's blocks: one per task, one per contact's forces
  for (int i = 0; i < nt_; ++i) s.hblocks.emplace_back(s.tasks.row0()[i], s.tasks.sizes()[i]);
  for (int k = 0; k < nc_; ++k) s.hblocks.emplace_back(ny + s.cf0[k], 3 * s.cnp[k]);
  J_ = RowMat::Zero(m_, nv_);
  s.Jall = RowMat::Zero(row, nv_);
  P_.assign((size_t)nt_ * nv_ * nv_, 0.0);
  s.Pall.assign((size_t)(nt_ + nc_) * nv_ * nv_, 0.0);
  s.alpha_all.assign((size_t)(nt_ + nc_) * (nt_ + nc_), 0.0);
  tau = Vec::Zero(n);
  ddq = Vec::Zero(nv_);
  forces = Vec::Zero(nf_);
  E = dE = W = Vec::Zero(m_);
  active = Eigen::VectorXi::Zero(n_in_);
  s.q = Vec::Zero(nq_);
  s.v = s.Dv = s.h = s.a0 = s.k0 = Vec::Zero(nv_);
  s.Dv.tail(n) = o_.damping;
  s.drift = Vec::Zero(m_);
  s.factors = s.gmax = Vec::Ones(nt_);
  for (int i = 0; i < nt_; ++i) {
    const int d = s.tasks.sizes()[i];
    s.Gm.push_back(Mat::Zero(d, d));
    s.Rt.push_back(Mat::Zero(d, d));
    s.GG.push_back(Mat::Zero(d, d));
    s.bt.push_back(Vec::Zero(d));
    s.ft.push_back(Vec::Zero(d));
    s.est.emplace_back(d);
    s.tri.emplace_back(d);
    s.td.push_back(Vec::Zero(d));
    s.ts.push_back(Vec::Zero(std::max(d - 1, 0)));
    s.wt.push_back(Vec::Zero(d));
    s.Vt.push_back(Mat::Zero(d, d));
  }
  s.gJ.assign(nt_, RowMat());
  s.lo = s.hi = Vec::Zero(n);
  s.M = Mat::Zero(nv_, nv_);
  s.F = Mat::Zero(nv_, nf_);
  s.B = s.MB = Mat::Zero(nv_, ny);
  s.Hy = Mat::Zero(ny, ny);
  s.gy = Vec::Zero(ny);
  s.H = Mat::Zero(nx_, nx_);
  s.g = Vec::Zero(nx_);
  s.A = Mat::Zero(6, nx_);
  s.b = Vec::Zero(6);
  s.C = Mat::Zero(n_in_, nx_);
  s.l = Vec::Constant(n_in_, -kInf);
  s.u = Vec::Constant(n_in_, kInf);
  // the cycle's own buffers: nothing is allocated in a cycle. The drift compensation's terms
  // for every count of engaged rows a set of contacts makes; one solver (and its soft twin)
  // per set of loaded contacts, made here for up to kPreallocatedContacts contacts (beyond,
  // each set's is made the first time it occurs)
  s.switching.reserve((size_t)nc_);
  s.s_end.assign((size_t)nc_, 0.0);
  s.load.assign((size_t)nc_, 0.0);
  s.key.assign((size_t)nc_, 0);
  s.lkey.assign((size_t)nc_, 0);
  s.weight.reserve((size_t)1 << std::min(nc_, 20));
  s.limited.reserve(kMessageCapacity);
  status.reserve(kStatusCapacity);
  message.reserve(kMessageCapacity);
  s.te = Vec::Zero(n);
  s.de = Vec::Zero(nv_);
  {
    const int rows_max = row - m_;
    std::vector<char> can((size_t)rows_max + 1, 0);
    can[0] = 1;
    for (int k = 0; k < nc_; ++k)  // the sums of subsets of the contacts' row counts
      for (int r = rows_max; r >= s.cdim[(size_t)k]; --r) can[(size_t)r] |= can[(size_t)(r - s.cdim[(size_t)k])];
    for (int r = 0; r <= rows_max; ++r) {
      const int rr = can[(size_t)r] ? r : 0;
      s.dJF.push_back(Mat::Zero(rr, nv_));
      s.ddF.push_back(Vec::Zero(rr));
      s.dy.push_back(Vec::Zero(std::max(rr, 1)));
      s.dA.push_back(Mat::Zero(rr, rr));
      s.dllt.emplace_back(rr);
      s.dsvd.emplace_back(rr, nv_, Eigen::ComputeThinU | Eigen::ComputeThinV);
    }
  }
  // the mass estimate (mass_estimate.py): which contacts each joint holds up
  {
    MassEstimate& me = s.mass;
    me.mode = o_.mass_estimate;
    if (me.mode < 0 || me.mode > 2) throw std::invalid_argument("mass_estimate must be 0 (off), 1 (joints) or 2 (loads)");
    if (!(o_.mass_estimate_time_constant > 0.0)) throw std::invalid_argument("mass_estimate_time_constant must be > 0");
    me.beta = o_.control_dt / (o_.mass_estimate_time_constant + o_.control_dt);
    me.weight = o_.mass * mo.gravity.linear().norm();
    me.holds.assign((size_t)nv_, std::vector<char>((size_t)nc_, 0));
    for (int k = 0; k < nc_; ++k)
      for (const auto j : mo.supports[mo.frames[(size_t)s.contacts[(size_t)k].frame].parentJoint])
        if (j >= 2)
          for (int i = mo.joints[j].idx_v(); i < mo.joints[j].idx_v() + mo.joints[j].nv(); ++i)
            me.holds[(size_t)i][(size_t)k] = 1;
    me.rows.assign((size_t)n, 0);
    me.Mp = Mat::Zero(n, nv_);
    me.hp = me.rhs = me.y = Vec::Zero(n);
    me.vp = Vec::Zero(nv_);
    me.reset();
  }
  if (o_.bounds) {
    const int nxs = nx_ + n, rb = o_.torque_limits ? n : 0;
    s.Hs = Mat::Zero(nxs, nxs);
    s.gs = Vec::Zero(nxs);
    s.As = Mat::Zero(6, nxs);
    s.Cs = Mat::Zero(n_in_, nxs);
    s.Cs.block(rb, nx_, n, n).setIdentity();  // the slacks' columns: on the joint bounds' rows
    s.hblocks_soft = s.hblocks;
    for (int j = 0; j < n; ++j) s.hblocks_soft.emplace_back(nx_ + j, 1);
  }
  // the force rows (wholebody.py: _friction_rows): per point f_z >= 0 and the pyramid
  // inscribed in the friction cone, then the contact's load; fixed
  int r = (o_.torque_limits ? n : 0) + (o_.bounds ? n : 0);
  for (int k = 0; k < nc_; ++k) {
    const double mu = s.contacts[k].mu / std::sqrt(2.0);
    const int f0 = ny + s.cf0[k], np = s.cnp[k];
    for (int p = 0; p < np; ++p) {
      const int ix = f0 + 3 * p, iy = ix + 1, iz = ix + 2, r0 = r + 5 * p;
      s.C(r0, iz) = 1.0;
      s.l[r0] = 0.0;
      s.u[r0] = kInf;
      s.C(r0 + 1, ix) = 1.0;
      s.C(r0 + 1, iz) = -mu;
      s.C(r0 + 2, ix) = -1.0;
      s.C(r0 + 2, iz) = -mu;
      s.C(r0 + 3, iy) = 1.0;
      s.C(r0 + 3, iz) = -mu;
      s.C(r0 + 4, iy) = -1.0;
      s.C(r0 + 4, iz) = -mu;
      for (int e = 1; e < 5; ++e) {
        s.l[r0 + e] = -kInf;
        s.u[r0 + e] = 0.0;
      }
      s.C(r + 5 * np, iz) = 1.0;
    }
    s.l[r + 5 * np] = -kInf;
    s.u[r + 5 * np] = 0.0;
    r += 5 * np + 1;
  }
  if (nc_ <= kPreallocatedContacts) {
    for (int mask = 0; mask < (1 << nc_); ++mask) {
      std::vector<char> k((size_t)nc_);
      for (int c = 0; c < nc_; ++c) k[(size_t)c] = (mask >> c) & 1;
      EndSolver& end = s.ends[k];
      end.qp = std::make_unique<BudgetedQP>(nx_, 6, n_in_, s.hblocks);
      if (o_.bounds) end.soft = std::make_unique<BudgetedQP>(nx_ + n, 6, n_in_, s.hblocks_soft);
    }
  }
  timeline = Timeline(nt_, s.tasks.target_sizes(), nc_);
  auto slot = [&](const char* name, int size) { add_slot(layout_, name, size); };
  slot("tau", n);
  slot("E", m_);
  slot("W", m_);
  slot("alpha", nt_ * nt_);
  slot("info", 3);  // the solves' time [s], iterations and active rows
  slot("ddq", nv_);
  slot("forces", nf_);
  slot("s", nc_);
  slot("loads", nc_);
  slot("active", n_in_);
  slot("moved", 1);  // 1: an activation differs from the last solved cycle's (or none was solved)
  out = Vec::Zero(layout_size(layout_));
  s_prev_.assign(nc_, std::numeric_limits<double>::quiet_NaN());
}

WholeBody::~WholeBody() = default;

void WholeBody::pack(const double* alpha, const double* s_act) {
  const Impl& s = *impl_;
  double* o = out.data();
  auto put = [&](const double* src, int size) {
    std::copy(src, src + size, o);
    o += size;
  };
  put(tau.data(), na_);
  put(E.data(), m_);
  put(W.data(), m_);
  put(alpha, nt_ * nt_);
  *o++ = solve_time;
  *o++ = iterations;
  *o++ = n_active;
  put(ddq.data(), nv_);
  put(forces.data(), nf_);
  put(s_act, nc_);
  for (int k = 0; k < nc_; ++k) {
    double load = 0.0;
    for (int p = 0; p < s.cnp[k]; ++p) load += forces[s.cf0[k] + 3 * p + 2];
    *o++ = load;
  }
  for (int k = 0; k < n_in_; ++k) *o++ = active[k];
}

void WholeBody::mark_moved(int code, const double* s_act) {
  bool moved = false;
  for (int k = 0; k < nc_; ++k) moved = moved || !(s_act[k] == s_prev_[k]);  // NaN: never equal
  out[out.size() - 1] = moved ? 1.0 : 0.0;
  if (code == kSolved || code == kLimited) std::copy(s_act, s_act + nc_, s_prev_.begin());
}

int WholeBody::step(const double* q, const double* v, const double* alpha, const double* s_act,
                    const double* engaging) {
  impl_->mass.t = std::numeric_limits<double>::quiet_NaN();  // no clock: the mass estimate does not update
  const int code = cycle(q, v, alpha, s_act, engaging);
  pack(alpha, s_act);
  mark_moved(code, s_act);
  return code;
}

int WholeBody::step_at(const double* q, const double* v, double t, double lag) {
  const auto t0 = std::chrono::steady_clock::now();
  Timeline& tl = timeline;
  bad_time_ = !std::isfinite(t) || !std::isfinite(lag);  // (the schedules keep their last values; the cycle fails)
  if (!bad_time_) tl.evaluate(t, lag);
  if (!bad_time_ && tl.has_paths())
    for (int i = 0; i < nt_; ++i)
      if (tl.path_kind(i)) impl_->tasks.set_target(i, tl.p[i].data(), tl.v[i].data(), tl.a[i].data());
  const double sampled = seconds_since(t0);
  if (!bad_time_) impl_->mass.t = t;
  const int code = cycle(q, v, tl.alpha.data(), tl.s.data(), tl.engaging.data());
  pack(tl.alpha.data(), tl.s.data());
  mark_moved(code, tl.s.data());
  stage_times[5] = sampled;
  cycle_time += sampled;
  return code;
}

const Vec& WholeBody::q_in() const { return impl_->q; }
const Vec& WholeBody::v_in() const { return impl_->v; }
const Vec& WholeBody::nonlinear_effects() const { return impl_->data.nle; }

void WholeBody::set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda,
                          const double* ff, bool has_accel) {
  impl_->tasks.set_gains(i, kp, kd, kpa, kda, ff, has_accel);
}

void WholeBody::set_target(int i, const double* p, const double* v, const double* a) {
  impl_->tasks.set_target(i, p, v, a);
}
void WholeBody::set_weight(int i, double w) { impl_->tasks.set_weight(i, w); }

void WholeBody::set_rotation(int i, const double* R) { impl_->tasks.set_rotation(i, R); }

void WholeBody::observe_loads(double total) { impl_->mass.loads = std::max(total, 0.0); }
double WholeBody::mass_scale() const { return impl_->mass.alpha; }
void WholeBody::set_mass_scale(double alpha) {
  if (impl_->mass.mode != 0) throw std::invalid_argument("the mass scale is set only with mass_estimate off");
  if (!(alpha >= 0.5 && alpha <= 2.0)) throw std::invalid_argument("the mass scale must lie in [0.5, 2]");
  impl_->mass.alpha = alpha;
}

void WholeBody::reset() {
  if (impl_->mass.mode != 0) impl_->mass.reset();  // (off: a set scale stays)
  impl_->ends.clear();
  impl_->part_valid = false;
  solves = 0;
  std::fill(s_prev_.begin(), s_prev_.end(), std::numeric_limits<double>::quiet_NaN());
}

const Mat& WholeBody::qp_H() const { return impl_->H; }
const Vec& WholeBody::qp_g() const { return impl_->g; }
const Mat& WholeBody::qp_A() const { return impl_->A; }
const Vec& WholeBody::qp_b() const { return impl_->b; }
const Mat& WholeBody::qp_C() const { return impl_->C; }
const Vec& WholeBody::qp_l() const { return impl_->l; }
const Vec& WholeBody::qp_u() const { return impl_->u; }

namespace {

// wholebody.py: _drift_compensation, every engaged contact fully engaged: the least-norm a
// with J_F a = -dJ_F v; by the normal equations when J_F has full row rank and is well
// conditioned, else by the SVD.
void drift_compensation(WholeBody::Impl& s, int rows, Vec& a0) {
  const Mat& JF = s.dJF[(size_t)rows];
  const Vec& dF = s.ddF[(size_t)rows];
  Vec& y = s.dy[(size_t)rows];
  Mat& A = s.dA[(size_t)rows];
  A.noalias() = JF * JF.transpose();
  Eigen::LLT<Mat>& llt = s.dllt[(size_t)rows];
  llt.compute(A);
  if (llt.info() == Eigen::Success) {
    const auto d = llt.matrixLLT().diagonal();
    if (d.minCoeff() > 1e-5 * d.maxCoeff()) {
      y = -dF;  // (negated first: a product's negation would be a temporary)
      llt.solveInPlace(y);
      a0.noalias() = JF.transpose() * y;
      return;
    }
  }
  Eigen::JacobiSVD<Mat>& svd = s.dsvd[(size_t)rows];
  svd.compute(JF, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Vec& sv = svd.singularValues();
  const double top = sv.size() ? std::max(sv[0], 1e-300) : 1e-300;
  int rank = 0;
  for (int k = 0; k < sv.size(); ++k) rank += sv[k] > 1e-10 * top;
  auto c = y.head(rank);
  c.noalias() = svd.matrixU().leftCols(rank).transpose() * dF;
  c.array() /= -sv.head(rank).array();
  a0.noalias() = svd.matrixV().leftCols(rank) * c;
}

// How many eigenvalues of the symmetric tridiagonal matrix (diagonal a, off-diagonal b) lie
// below x: the negative terms of its Sturm sequence (LAPACK dstebz's count, a zero pivot
// replaced by a tiny one).
template <typename DA, typename DB>  // (the tridiagonal form's own diagonals: no copies)
int sturm_count(const DA& a, const DB& b, double x) {
  const Eigen::Index n = a.size();
  double scale = 0.0;
  for (Eigen::Index k = 0; k < n; ++k) scale = std::max(scale, std::fabs(a[k]));
  for (Eigen::Index k = 0; k + 1 < n; ++k) scale = std::max(scale, std::fabs(b[k]));
  const double pivmin = std::max(1e-300, 1e-300 * scale * scale);
  int neg = 0;
  double qk = 1.0;
  for (Eigen::Index k = 0; k < n; ++k) {
    qk = a[k] - x - (k > 0 ? b[k - 1] * b[k - 1] / qk : 0.0);
    if (std::fabs(qk) < pivmin) qk = -pivmin;
    if (qk < 0.0) ++neg;
  }
  return neg;
}

}  // namespace

int WholeBody::cycle(const double* q, const double* v, const double* alpha, const double* s_act,
                     const double* engaging) {
  Impl& s = *impl_;
  s.t_start = Clock::now();
  status.clear();
  message.clear();
  iterations = 0;
  ends = 0;
  n_active = 0;
  solve_time = 0.0;
  polished = solved_by_active_set = false;
  active.setZero();
  stage_times.fill(0.0);
  ++s.cycle;
  auto fail = [&](int code, const char* st, const char* msg) {  // (null: status and message written)
    if (st) {
      status.clear();
      put(status, st);
      message.clear();
      put(message, msg);
    }
    s.mass.has_prev = false;  // no torque of this cycle's to compare
    cycle_time = seconds_since(s.t_start);
    return code;
  };
  if (!all_finite(q, nq_) || !all_finite(v, nv_))
    return fail(kNonFiniteState, "non-finite state", "the measured q or dq contains NaN or inf");
  if (bad_time_) {
    bad_time_ = false;
    return fail(kNonFiniteState, "non-finite time", "the cycle's time t or the activations' lag is NaN or inf");
  }
  if (!plausible(q, v, na_, true, o_.plausible_q_lo, o_.plausible_q_hi, o_.plausible_v_abs,
                 o_.plausible_quaternion_tol, o_.plausible_base_p, o_.plausible_base_v))
    return fail(kImplausibleState, "implausible state", "the measured q or dq lies beyond its plausible bounds");
  if (!all_finite(alpha, (Eigen::Index)nt_ * nt_) || !all_finite(s_act, nc_))
    return fail(kNonFiniteCommand, "non-finite task", "a priority or an activation is not finite");
  const Model& model = *s.model;
  Data& data = s.data;
  s.q = Eigen::Map<const Vec>(q, nq_);
  s.v = Eigen::Map<const Vec>(v, nv_);
  // gproj_qp/state.py: computeAllTerms' model terms (M, h), the joint Jacobians (the
  // world-convention CRBA leaves them and the placements the frames read on its way to M),
  // the frames; the drifts (dJ v) come from nonLinearEffects' accelerations at ddq = 0
  // (frame_drift): no pass of computeJointJacobiansTimeVariation
  pinocchio::crba(model, data, pin_arg(s.q), pinocchio::Convention::WORLD);
  data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
  s.bias_terms.compute(model, data, s.q, s.v);  // nonLinearEffects on the CRBA's placements
  for (int f : s.frames) pinocchio::updateFramePlacement(model, data, (pinocchio::FrameIndex)f);
  const Clock::time_point t_model = Clock::now();
  stage_times[0] = std::chrono::duration<double>(t_model - s.t_start).count();
  if (s.tasks.compute(model, data, s.data_com, s.q, s.v, true, E, dE, J_, s.drift, W) != 0)
    return fail(kNonFiniteCommand, "non-finite task", "a task gave a non-finite term");
  // contacts.py: Contact.terms: J_c (LOCAL_WORLD_ALIGNED), dJ_c v, G (point forces to the
  // wrench at the frame origin)
  s.Jall.topRows(m_) = J_;
  s.F.setZero();
  for (int k = 0; k < nc_; ++k) {
    const ContactSpec& c = s.contacts[k];
    auto& J6 = s.J6[k];
    J6.setZero();
    pinocchio::getFrameJacobian(model, data, (pinocchio::FrameIndex)c.frame, pinocchio::LOCAL_WORLD_ALIGNED, J6);
    const int dim = s.cdim[k], np = s.cnp[k];
    s.Jall.middleRows(s.crow0[k], dim) = J6.topRows(dim);
    s.dc[k] = frame_drift(model, data, c.frame).head(dim);
    Mat& G = s.Gc[k];
    if (c.kind == 1) {
      G.setIdentity();
    } else {
      const Eigen::Matrix3d R = data.oMf[(size_t)c.frame].rotation();
      for (int p = 0; p < np; ++p) {
        const Eigen::Vector3d r = R * Eigen::Map<const Eigen::Vector3d>(c.points.data() + 3 * p);
        G.block(0, 3 * p, 3, 3).setIdentity();
        G.block(3, 3 * p, 3, 3) << 0.0, -r[2], r[1], r[2], 0.0, -r[0], -r[1], r[0], 0.0;
      }
    }
    s.F.middleCols(s.cf0[k], 3 * np).noalias() = J6.topRows(dim).transpose() * G;
  }
  // wholebody.py: _state_terms: M~ = M + T D, h = nle + D v, the priority factors, each
  // task's unprojected largest J J^T eigenvalue and the QP's scale
  // the plant's mass over the model's (mass_estimate.py: MassEstimate.update), data.M and
  // data.nle left unscaled (what the next update compares)
  MassEstimate& me = s.mass;
  // (only from the cycle one control period before: a gap leaves the torques between unknown)
  const bool next = std::fabs(me.t - me.t_prev - o_.control_dt) <= 1e-6 * o_.control_dt;
  if (me.mode == 1 && me.has_prev && next) {
    auto y = me.y.head(me.nrows);
    me.vp = (s.v - me.vp) / o_.control_dt;  // (the measured acceleration, in place)
    y.noalias() = me.Mp.topRows(me.nrows) * me.vp;
    y += me.hp.head(me.nrows);
    me.num += me.beta * (me.rhs.head(me.nrows).dot(y) - me.num);
    me.den += me.beta * (y.squaredNorm() - me.den);
  } else if (me.mode == 2 && me.loads >= 0.0) {
    me.num += me.beta * (me.loads - me.num);
    me.den += me.beta * (me.weight - me.den);
    me.loads = -1.0;
  }
  if (me.den > 1e-12) me.alpha = std::clamp(me.num / me.den, 0.5, 2.0);
  s.M = me.alpha * data.M;
  if (o_.implicit_damping) s.M.diagonal() += o_.control_dt * s.Dv;
  s.h = me.alpha * data.nle + s.Dv.cwiseProduct(s.v);
  priority_factors(alpha, nt_, o_.priority_weight_ratio, s.factors);
  s.hscale = -1.0;
  for (int i = 0; i < nt_; ++i) {
    const int r0 = s.tasks.row0()[i], d = s.tasks.sizes()[i];
    const auto Ji = J_.middleRows(r0, d);
    if (s.gJ[i].rows() != d || s.gJ[i] != Ji) {  // J J^T's eigenvalues only when J changed (a posture's never)
      s.gJ[i] = Ji;
      double top;
      if (d == 3) {  // a point's or a rotation's rows: the closed form of a 3 x 3 (its largest is exact to rounding)
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es3;
        es3.computeDirect(Eigen::Matrix3d(Ji * Ji.transpose()), Eigen::EigenvaluesOnly);
        top = es3.eigenvalues()[2];
      } else if (d <= 6) {  // a pose's: on the stack, no allocation
        using Small = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 6, 6>;
        Eigen::SelfAdjointEigenSolver<Small> es6(d);
        es6.compute(Small(Ji * Ji.transpose()), Eigen::EigenvaluesOnly);
        top = es6.eigenvalues()[d - 1];
      } else {
        Mat& JJ = s.GG[i];  // (the task's scratch, preallocated d x d)
        JJ.noalias() = Ji * Ji.transpose();
        s.est[i].compute(JJ, Eigen::EigenvaluesOnly);
        top = s.est[i].eigenvalues()[d - 1];
      }
      s.gmax[i] = std::max(top, 1e-12);
    }
    const double w = s.factors[i] * s.tasks.specs()[i].weight;
    s.hscale = std::max(s.hscale, w * s.gmax[i] * s.gmax[i]);
  }
  if (nt_ == 0) s.hscale = 1.0;
  s.part_valid = false;
  // the ends: each running switch's contact engaged (1) or released / held without a load
  // (0); none running: the cycle's own activations (each 0 or 1)
  std::vector<int>& switching = s.switching;
  switching.clear();
  for (int k = 0; k < nc_; ++k)
    if (s_act[k] > 0.0 && s_act[k] < 1.0) switching.push_back(k);
  const int n_ends = 1 << (int)switching.size();
  std::vector<double>& weight = s.weight;
  weight.assign((size_t)n_ends, 1.0);
  int main = 0;
  for (int e = 0; e < n_ends; ++e) {
    for (size_t j = 0; j < switching.size(); ++j) {
      const bool on = (e >> (switching.size() - 1 - j)) & 1;  // itertools.product's order
      weight[e] *= on ? s_act[switching[j]] : 1.0 - s_act[switching[j]];
    }
    if (weight[e] > weight[main]) main = e;
  }
  const Clock::time_point t0 = Clock::now();  // the cycle's solves share its budget
  stage_times[1] = std::chrono::duration<double>(t0 - t_model).count();
  tau.setZero();
  ddq.setZero();
  forces.setZero();
  std::vector<double>& s_end = s.s_end;
  std::vector<double>& load = s.load;
  std::string& limited = s.limited;  // an end whose joint bounds were relaxed: what it missed
  limited.clear();
  const int n = na_, ny = m_;
  for (int e = 0; e < n_ends; ++e) {
    for (int k = 0; k < nc_; ++k) s_end[k] = load[k] = s_act[k];
    for (size_t j = 0; j < switching.size(); ++j) {
      const int k = switching[j];
      const bool on = (e >> (switching.size() - 1 - j)) & 1;
      s_end[k] = (on || engaging[k] != 0.0) ? 1.0 : 0.0;
      load[k] = on ? 1.0 : 0.0;
    }
    // the task part, shared by the ends of equal engaged contacts (wholebody.py: _solve)
    std::vector<char>& key = s.key;
    for (int k = 0; k < nc_; ++k) key[k] = s_end[k] > 0.0;
    if (!s.part_valid || key != s.part_key) {
      s.part_key = key;
      s.part_valid = true;
      s.a0.setZero();
      int rows = 0;
      for (int k = 0; k < nc_; ++k) rows += key[k] ? s.cdim[k] : 0;
      if (rows) {
        Mat& JF = s.dJF[(size_t)rows];
        Vec& dF = s.ddF[(size_t)rows];
        int r = 0;
        for (int k = 0; k < nc_; ++k) {
          if (!key[k]) continue;
          JF.middleRows(r, s.cdim[k]) = s.Jall.middleRows(s.crow0[k], s.cdim[k]);
          dF.segment(r, s.cdim[k]) = s.dc[k];
          r += s.cdim[k];
        }
        drift_compensation(s, rows, s.a0);
      }
      // the projectors over the tasks and the contacts: every task yields to an engaged one
      const int na = nt_ + nc_;
      std::fill(s.alpha_all.begin(), s.alpha_all.end(), 0.0);
      for (int i = 0; i < nt_; ++i) {
        for (int j = 0; j < nt_; ++j) s.alpha_all[(size_t)i * na + j] = alpha[i * nt_ + j];
        for (int k = 0; k < nc_; ++k) s.alpha_all[(size_t)i * na + nt_ + k] = s_end[k];
      }
      const Clock::time_point tp = Clock::now();
      s.kernel.stack_projectors(s.Jall.data(), s.alpha_all.data(), s.Pall.data());
      stage_times[2] += seconds_since(tp);
      if (e == main) std::copy(s.Pall.begin(), s.Pall.begin() + (long)nt_ * nv_ * nv_, P_.begin());
      s.Hy.setZero();
      const double reg = o_.regularisation * s.hscale;
      const double band2 = o_.singularity_band * o_.singularity_band;
      for (int i = 0; i < nt_; ++i) {
        const int r0 = s.tasks.row0()[i], d = s.tasks.sizes()[i];
        const auto Ji = J_.middleRows(r0, d);
        const Eigen::Map<const RowMat> Pi(s.Pall.data() + (size_t)i * nv_ * nv_, nv_, nv_);
        auto PJt = s.B.middleCols(r0, d);
        Vec& bi = s.bt[i];
        bi = W.segment(r0, d) - s.drift.segment(r0, d);
        Mat& Gm = s.Gm[i];
        Mat& GG = s.GG[i];
        const TaskSpec& spec = s.tasks.specs()[i];
        if (spec.type == kPosture) {  // J selects joints: its products are gathers (the same numbers)
          for (int k = 0; k < d; ++k) PJt.col(k) = Pi.col(spec.rows[k]);
          for (int k = 0; k < d; ++k) bi[k] -= s.a0[spec.rows[k]];
          for (int k = 0; k < d; ++k) GG.row(k) = PJt.row(spec.rows[k]);
        } else {
          PJt.noalias() = Pi * Ji.transpose();
          bi.noalias() -= Ji * s.a0;
          GG.noalias() = Ji * PJt;
        }
        s.MB.middleCols(r0, d).noalias() = s.M * PJt;
        Gm = 0.5 * (GG + GG.transpose());
        // the damping of the weak directions (below the band, relative to the task's
        // unprojected J J^T) and the floor on the QP's own scale: R = U (ev lam2 + reg) U^T.
        // Its eigenvectors are needed only where ev (band^2 gmax - ev) > 0: the eigenvalues
        // first, the vectors only if one lies inside the band (a term below 1e-9 reg is
        // dropped: R = reg I to rounding)
        const double cb = band2 * s.gmax[i];
        Eigen::SelfAdjointEigenSolver<Mat>& es = s.est[i];
        // ev (cb - ev) > tau = 1e-9 reg for ev in (r1, r2): whether an eigenvalue lies there,
        // by Sturm counts on the tridiagonal form (no eigenvalue iteration)
        const double tau = 1e-9 * reg, disc = cb * cb - 4.0 * tau;
        bool inside = false;
        if (disc > 0.0) {
          const double r1 = 0.5 * (cb - std::sqrt(disc)), r2 = 0.5 * (cb + std::sqrt(disc));
          Eigen::Tridiagonalization<Mat>& tri = s.tri[i];
          tri.compute(Gm);
          inside = sturm_count(tri.diagonal(), tri.subDiagonal(), r2) > sturm_count(tri.diagonal(), tri.subDiagonal(), r1);
        }
        Mat& R = s.Rt[i];
        if (inside) {
          // the eigenvectors from the tridiagonal form computed above: T's, then Q's
          // reflections applied in a preallocated workspace (SelfAdjointEigenSolver::compute
          // allocates one when it forms Q)
          Eigen::Tridiagonalization<Mat>& tri = s.tri[i];  // (computed above: inside needs disc > 0)
          s.td[i] = tri.diagonal();
          s.ts[i] = tri.subDiagonal();
          es.computeFromTridiagonal(s.td[i], s.ts[i], Eigen::ComputeEigenvectors);
          Mat& V = s.Vt[i];
          V = es.eigenvectors();
          tri.matrixQ().applyThisOnTheLeft(V, s.wt[i]);
          Vec& f = s.ft[i];
          for (int k = 0; k < d; ++k) {
            const double ev = std::max(es.eigenvalues()[k], 0.0);
            f[k] = ev * std::max(0.0, cb - ev) + reg;
          }
          GG.noalias() = V * f.asDiagonal();
          R.noalias() = GG * V.transpose();
        } else {
          R.setZero();
          R.diagonal().setConstant(reg);
        }
        const double wi = s.factors[i] * s.tasks.specs()[i].weight;
        GG.noalias() = Gm * Gm;
        s.Hy.block(r0, r0, d, d) = wi * GG + R;
        s.gy.segment(r0, d).noalias() = -wi * (Gm * bi);
      }
    } else if (e == main) {
      std::copy(s.Pall.begin(), s.Pall.begin() + (long)nt_ * nv_ * nv_, P_.begin());
    }
    // the QP of this end: H, g; the base rows; the limits; the forces' rows
    s.H.setZero();
    s.H.topLeftCorner(ny, ny) = s.Hy;
    s.g.head(ny) = s.gy;
    s.g.tail(nf_).setZero();
    const double regf = o_.force_regularisation / (o_.mass * o_.mass);
    for (int k = 0; k < nc_; ++k)
      s.H.diagonal().segment(ny + s.cf0[k], 3 * s.cnp[k]).array() += regf * (1.0 + o_.release_weight * (1.0 - load[k]));
    // Gamma = K x + k0, K = [M B, -F]
    s.k0.noalias() = s.M * s.a0;
    s.k0 += s.h;
    s.A.leftCols(ny) = s.MB.topRows(6);
    s.A.rightCols(nf_) = -s.F.topRows(6);
    s.b = -s.k0.head(6);
    int r = 0;
    if (o_.torque_limits) {
      s.C.block(0, 0, n, ny) = s.MB.bottomRows(n);
      s.C.block(0, ny, n, nf_) = -s.F.bottomRows(n);
      s.l.head(n) = -o_.tau_limit - s.k0.tail(n);
      s.u.head(n) = o_.tau_limit - s.k0.tail(n);
      r = n;
    }
    if (o_.bounds) {
      joint_bounds(s.bounds, s.q.data() + 7, s.v.data() + 6, n, s.lo, s.hi);
      s.C.block(r, 0, n, ny) = s.B.bottomRows(n);
      s.l.segment(r, n) = (s.lo - s.a0.tail(n)).cwiseMax(-kInf);
      s.u.segment(r, n) = (s.hi - s.a0.tail(n)).cwiseMin(kInf);
      r += n;
    }
    for (int k = 0; k < nc_; ++k) {
      r += 5 * s.cnp[k];
      s.u[r] = load[k] * s.contacts[k].f_max;
      r += 1;
    }
    std::vector<char>& lkey = s.lkey;
    for (int k = 0; k < nc_; ++k) lkey[k] = load[k] > 0.0;
    EndSolver& end = s.ends[lkey];
    if (!end.qp) {
      end.qp = std::make_unique<BudgetedQP>(nx_, 6, n_in_, s.hblocks);
    }
    if (end.used < s.cycle - 1) end.qp->reset();  // its warm start is from another time
    end.used = s.cycle;
    BudgetedQP* used = end.qp.get();
    int out = used->solve(s.H, s.g, s.A, s.b, s.C, s.l, s.u, s.solver, s.t_start, o_.budget);
    ++solves;
    ++ends;
    iterations += used->iterations;
    solve_time += used->solve_time;
    if (out == kQPInfeasible && o_.bounds) {
      // the rows cannot all hold (certified): the joint bounds take a slack each, weighted
      // slack_weight times the QP's largest diagonal entry, the other rows held as before
      // (wholebody.py: _solve's soft problem)
      const int rb = o_.torque_limits ? n : 0;
      s.Hs.topLeftCorner(nx_, nx_) = s.H;
      s.Hs.diagonal().tail(n).setConstant(o_.slack_weight * s.H.diagonal().maxCoeff());
      s.gs.head(nx_) = s.g;
      s.As.leftCols(nx_) = s.A;
      s.Cs.leftCols(nx_) = s.C;
      if (!end.soft) end.soft = std::make_unique<BudgetedQP>(nx_ + n, 6, n_in_, s.hblocks_soft);
      used = end.soft.get();
      out = used->solve(s.Hs, s.gs, s.As, s.b, s.Cs, s.l, s.u, s.solver, s.t_start, o_.budget);
      ++solves;
      iterations += used->iterations;
      solve_time += used->solve_time;
      if (out == kQPSolved) {
        limited.clear();
        put(limited, "the joint bounds cannot all hold with the torque available (");
        const std::vector<int>& conflict = end.qp->conflict;  // (the hard QP's certificate)
        for (size_t k = 0; k < conflict.size(); ++k) {
          if (k) put(limited, ", ");
          put_row_label(limited, conflict[k]);
        }
        put(limited, "): ");
        bool any = false;
        for (int j = 0; j < n; ++j) {
          const double sj = used->x[nx_ + j];
          const double bnd = sj > 0.0 ? s.l[rb + j] + s.a0[6 + j] : s.u[rb + j] + s.a0[6 + j];
          if (!(std::fabs(sj) > 1e-6 * (1.0 + std::fabs(bnd)))) continue;
          if (any) put(limited, ", ");
          putf(limited, "ddq[%s] %s %.4g rad/s^2 missed by %.3g", s.model->names[(size_t)j + 2].c_str(),
               sj > 0.0 ? ">=" : "<=", bnd, std::fabs(sj));
          any = true;
        }
        if (!any) put(limited, "each missed by less than 1e-6 of its bound");
        put(limited, "; the closest feasible torque was sent");
      }
    }
    BudgetedQP& qp = *used;
    if (out != kQPSolved) {
      status.clear();
      message.clear();
      put(status, "QP ");
      put(message, "the whole-body QP failed: ");
      if (out == kQPOutOfTime) {
        put(status, "budget exceeded");
        putf(message, "out of the cycle's time budget after %d steps (not converged)", qp.iterations);
      } else if (out == kQPInfeasible) {
        put(status, "infeasible");
        put(message, "the constraints cannot all hold: ");
        for (size_t k = 0; k < qp.conflict.size(); ++k) {
          if (k) put(message, ", ");
          put_row_label(message, qp.conflict[k]);
        }
      } else if (out == kQPNotConvex) {
        put(status, "error");
        put(message, "the QP's Hessian is not positive definite (or not finite)");
      } else {
        put(status, "max iterations");
        putf(message, "no convergence within %d steps", qp.iterations);
      }
      if (!switching.empty()) {
        put(message, " (at the end s = [");
        for (int k = 0; k < nc_; ++k) {
          if (k) put(message, ", ");
          put(message, s_end[k] > 0.0 ? "1.0" : "0.0");
        }
        put(message, "] of a contact switch)");
      }
      return fail(kSolverFailed, nullptr, nullptr);
    }
    const Vec& x = qp.x;  // (the soft QP's: its first nx entries)
    const double w = weight[e];
    Vec& te = s.te;
    te.noalias() = s.MB.bottomRows(n) * x.head(ny);
    te.noalias() -= s.F.bottomRows(n) * x.segment(ny, nf_);
    te += s.k0.tail(n);
    tau += w * te;
    Vec& de = s.de;
    de = s.a0;
    de.noalias() += s.B * x.head(ny);
    ddq += w * de;
    forces += w * x.segment(ny, nf_);
    if (e == main) {
      active = qp.active;
      n_active = qp.n_active;
      polished = qp.polished;
      solved_by_active_set = qp.solved_by_active_set;
    }
  }
  if (!all_finite(tau.data(), n)) return fail(kNonFiniteCommand, "non-finite command", "the command is not finite");
  // the solver meets the limits to its tolerance: that residue removed exactly (wholebody.py)
  if (o_.torque_limits) tau = tau.cwiseMax(-o_.tau_limit).cwiseMin(o_.tau_limit);
  // what the mass estimate compares next cycle (MassEstimate.remember): the rows of the
  // joints that hold no contact up
  if (me.mode == 1) {
    me.nrows = 0;
    me.t_prev = me.t;
    for (int i = 6; i < nv_; ++i) {
      bool busy = false;
      for (int k = 0; k < nc_ && !busy; ++k) busy = me.holds[(size_t)i][(size_t)k];
      if (busy) continue;
      me.rows[(size_t)me.nrows] = i;
      me.Mp.row(me.nrows) = s.data.M.row(i);
      me.hp[me.nrows] = s.data.nle[i];
      me.rhs[me.nrows] = tau[i - 6] - s.Dv[i] * s.v[i];
      ++me.nrows;
    }
    me.vp = s.v;
    me.has_prev = me.nrows > 0;
  }
  status = limited.empty() ? "ok" : "limited";
  message = limited;
  cycle_time = seconds_since(s.t_start);
  stage_times[4] = solve_time;
  stage_times[3] = std::max(0.0, seconds_since(t0) - stage_times[2] - solve_time);
  return limited.empty() ? kSolved : kLimited;
}

int WholeBody::task_dim(int i) const { return impl_->tasks.sizes()[(size_t)i]; }

// Row k of the QP of an end ([A; C]: the base's six rows, torque limits, joint bounds, the
// contacts' force rows), as wholebody.py's labels name it (contacts by their index)
void WholeBody::put_row_label(std::string& out, int k) const {
  const Impl& s = *impl_;
  const Model& mo = *s.model;
  if (k < 6) return putf(out, "base[%d]", k);
  int r = k - 6;
  const int n = na_;
  if (o_.torque_limits) {
    if (r < n) return putf(out, "tau[%s]", mo.names[(size_t)r + 2].c_str());
    r -= n;
  }
  if (o_.bounds) {
    if (r < n) return putf(out, "ddq[%s]", mo.names[(size_t)r + 2].c_str());
    r -= n;
  }
  for (int c = 0; c < nc_; ++c) {
    const int rows = 5 * s.cnp[c] + 1;
    const char* name = s.contacts[(size_t)c].name.c_str();
    if (r < rows) {
      if (r == rows - 1) return putf(out, "load[%s]", name);
      static const char* edge[] = {"fz", "+x", "-x", "+y", "-y"};
      return putf(out, "force[%s][%d]%s", name, r / 5, edge[r % 5]);
    }
    r -= rows;
  }
  putf(out, "row%d", k);
}

std::string WholeBody::row_label(int k) const {
  std::string out;
  out.reserve(kStatusCapacity);
  put_row_label(out, k);
  return out;
}

}  // namespace gproj
