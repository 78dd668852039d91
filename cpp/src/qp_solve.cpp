// The budgeted, warm-started, polished ProxQP solve of every compiled cycle: see qp_solve.hpp.
#include "gproj/qp_solve.hpp"
#include "gproj/small.hpp"
#include "gproj/util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>

#include <Eigen/Cholesky>
#include <proxsuite/proxqp/dense/dense.hpp>

namespace gproj {

namespace px = proxsuite::proxqp;
using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct BudgetedQP::Impl {
  std::vector<std::pair<int, int>> hblocks;
  std::unique_ptr<px::dense::QP<double>> qp;
  bool qp_warm = false;
  // the active-set solves (exact optimum of a guessed active set) over the rows [A; C]
  // (the equalities first, always held), preallocated; A and C are the solve's own (read,
  // not copied: a whole-body QP's C is 106 x 65)
  const Mat* A = nullptr;
  const Mat* C = nullptr;
  int n_eq = 0;
  Vec lall, uall;
  Vec D, Y0, Y, X, Cp, Lam, R, R2, Dpiv;
  Mat S, Sb;
  RowMat Ca;  // the held rows of [A; C], scaled (na x nx)
  // per block b of H: its scaled block Hb, its factor L_b (a diagonal block: the square
  // roots of its diagonal, Ld, no factorisation), and W_b = L_b^-1 Ca_b^T over the held rows
  // with an entry in the block (wcols): S = sum_b W_b^T W_b, H^-1 Ca^T lam = L^-T W lam. A
  // whole-body QP's held rows are mostly point forces' rows (a few entries, in a diagonal
  // block): the blocks of the tasks see only the equalities.
  std::vector<Mat> Hb, Wb;
  std::vector<Vec> Ld;
  std::vector<char> hdiag;
  std::vector<std::vector<int>> wcols;
  std::vector<SmallLLT> LLT;
  Eigen::LDLT<Mat> LDLT;
  std::vector<int> side, prev, idx;
  bool warm = false, ok = false;
};

BudgetedQP::BudgetedQP(int nx, int n_eq, int n_in, std::vector<std::pair<int, int>> hblocks)
    : impl_(std::make_unique<Impl>()), nx_(nx), n_eq_(n_eq), n_in_(n_in) {
  Impl& s = *impl_;
  s.hblocks = std::move(hblocks);
  const int nr = n_eq + n_in;
  s.n_eq = n_eq;
  s.lall = s.uall = s.Cp = s.Lam = s.R = s.Dpiv = Vec::Zero(nr);
  s.D = s.Y0 = s.Y = s.X = s.R2 = Vec::Zero(nx);
  s.Ca = RowMat::Zero(nr, nx);
  s.S = Mat::Zero(nr, nr);
  s.Sb = Mat::Zero(nr, nr);
  s.LDLT = Eigen::LDLT<Mat>(nr);
  for (const auto& blk : s.hblocks) {
    s.Hb.push_back(Mat::Zero(blk.second, blk.second));
    s.Wb.push_back(Mat::Zero(blk.second, nr));
    s.Ld.push_back(Vec::Zero(blk.second));
    s.LLT.emplace_back();
  }
  s.hdiag.assign(s.hblocks.size(), 0);
  s.wcols.resize(s.hblocks.size());
  for (auto& w : s.wcols) w.reserve(nr);
  s.side.assign(nr, 0);
  s.prev.assign(nr, 0);
  x = Vec::Zero(nx);
  active = Eigen::VectorXi::Zero(n_in);
  row_val = Vec::Zero(n_in);
}

BudgetedQP::~BudgetedQP() = default;
BudgetedQP::BudgetedQP(BudgetedQP&&) noexcept = default;
BudgetedQP& BudgetedQP::operator=(BudgetedQP&&) noexcept = default;

void BudgetedQP::reset() {
  impl_->qp.reset();
  impl_->qp_warm = false;
  impl_->warm = false;
}

namespace {

// gproj_qp/controllers/qp_problem.py: active_set_solve. Given a guess of the rows at a
// bound (side: -1 lower, 1 upper, 2 both, 0 free), the exact optimum with those rows held
// as equalities solves an equality-constrained QP, computed in variables scaled to a unit
// Hessian diagonal through the Schur complement of the block-diagonal Hessian's inverse.
// Rows the exact point violates (by more than 1e-9 (1 + |bound|)) join the set, rows whose
// multiplier has the wrong sign leave it, for at most max_passes passes. True (x and side set) when
// that settles: the KKT conditions then hold and x is the QP's unique optimum.
void prepare(BudgetedQP::Impl& s, const Mat& H, const Vec& g) {
  s.D = H.diagonal().cwiseMax(1e-300).cwiseSqrt().cwiseInverse();
  s.ok = true;
  for (size_t b = 0; b < s.hblocks.size(); ++b) {  // H's factor and y0 = -H^-1 g block by block
    const int b0 = s.hblocks[b].first, bn = s.hblocks[b].second;
    const auto Hblk = H.block(b0, b0, bn, bn);
    bool diag = true;  // (a block of point forces: their regularisation alone)
    for (int j = 0; j < bn && diag; ++j)
      for (int i = 0; i < bn; ++i)
        if (i != j && Hblk(i, j) != 0.0) {
          diag = false;
          break;
        }
    s.hdiag[b] = diag;
    auto y0 = s.Y0.segment(b0, bn);
    y0 = -(s.D.segment(b0, bn).cwiseProduct(g.segment(b0, bn)));
    if (diag) {
      Vec& Ld = s.Ld[b];
      for (int i = 0; i < bn; ++i) {
        const double d = s.D[b0 + i];
        const double hb = d * Hblk(i, i) * d;
        if (!(hb > 0.0) || !std::isfinite(hb)) {
          s.ok = false;
          return;
        }
        Ld[i] = std::sqrt(hb);
        y0[i] /= hb;
      }
      continue;
    }
    Mat& Hb = s.Hb[b];
    Hb.noalias() = s.D.segment(b0, bn).asDiagonal() * Hblk * s.D.segment(b0, bn).asDiagonal();
    SmallLLT& llt = s.LLT[b];
    if (!llt.compute(Hb)) {
      s.ok = false;
      return;
    }
    llt.solve_in_place(y0);
  }
}

// the rows [A; C] take at x: Cp
void row_values(BudgetedQP::Impl& s, const Vec& x) {
  if (s.n_eq) s.Cp.head(s.n_eq).noalias() = *s.A * x;
  s.Cp.tail(s.C->rows()).noalias() = *s.C * x;
}

// the held rows idx of [A; C], scaled (times D), into Ca; per block b of H, W_b = L_b^-1
// Ca_b^T over the rows with an entry in it (wcols[b]); S = Ca H^-1 Ca^T = sum_b W_b^T W_b
// (the rows of no common block: 0)
void held_rows(BudgetedQP::Impl& s, const std::vector<int>& idx) {
  const int na = (int)idx.size();
  auto Ca = s.Ca.topRows(na);
  for (int a = 0; a < na; ++a) {
    const int k = idx[a];
    Ca.row(a) = (k < s.n_eq ? s.A->row(k) : s.C->row(k - s.n_eq)).cwiseProduct(s.D.transpose());
  }
  auto S = s.S.topLeftCorner(na, na);
  S.setZero();
  for (size_t b = 0; b < s.hblocks.size(); ++b) {
    const int b0 = s.hblocks[b].first, bn = s.hblocks[b].second;
    std::vector<int>& cols = s.wcols[b];
    cols.clear();
    for (int a = 0; a < na; ++a) {
      const double* row = Ca.row(a).data() + b0;
      for (int i = 0; i < bn; ++i)
        if (row[i] != 0.0) {
          cols.push_back(a);
          break;
        }
    }
    const int kb = (int)cols.size();
    if (kb == 0) continue;
    auto W = s.Wb[b].leftCols(kb);
    for (int c = 0; c < kb; ++c) W.col(c) = Ca.row(cols[c]).segment(b0, bn).transpose();
    if (s.hdiag[b]) {
      W = s.Ld[b].cwiseInverse().asDiagonal() * W;
    } else {
      small_lower_solve(s.LLT[b].factor(), W, false);
    }
    auto G = s.Sb.topLeftCorner(kb, kb);
    small_product(G, W.transpose(), W);
    for (int c = 0; c < kb; ++c)
      for (int r = 0; r < kb; ++r) S(cols[r], cols[c]) += G(r, c);
  }
}

// y -= H^-1 Ca^T lam = L^-T W lam, block by block (held_rows' W)
void subtract_held(BudgetedQP::Impl& s, const Eigen::Ref<const Vec>& lam, Vec& y) {
  for (size_t b = 0; b < s.hblocks.size(); ++b) {
    const std::vector<int>& cols = s.wcols[b];
    const int kb = (int)cols.size();
    if (kb == 0) continue;
    const int b0 = s.hblocks[b].first, bn = s.hblocks[b].second;
    auto t = s.R2.head(bn);
    t.setZero();
    for (int c = 0; c < kb; ++c) t += lam[cols[c]] * s.Wb[b].col(c);
    if (s.hdiag[b]) {
      t = t.cwiseQuotient(s.Ld[b]);
    } else {
      Eigen::Map<Mat> T(t.data(), bn, 1);
      small_lower_solve(s.LLT[b].factor(), T, true);
    }
    y.segment(b0, bn) -= t;
  }
}

bool active_set(BudgetedQP::Impl& s, int n_eq, int max_passes, std::vector<int>& side, int& passes, Vec& x) {
  const int nx = (int)s.D.size(), nr = (int)s.lall.size();
  passes = 0;
  if (nr == n_eq || nx == 0 || !s.ok) return false;
  for (int k = 0; k < n_eq; ++k) side[k] = 2;
  const Vec& l = s.lall;
  const Vec& u = s.uall;
  std::vector<int>& idx = s.idx;
  for (int pass = 0; pass < max_passes; ++pass) {
    ++passes;
    idx.clear();
    for (int k = 0; k < nr; ++k)
      if (side[k] != 0) idx.push_back(k);
    int na = (int)idx.size();
    Vec& y = s.Y;
    y = s.Y0;
    if (na > 0) {
      // rows at a bound that depend on others (an unloaded contact point: f_z >= 0 and its
      // four pyramid rows on three forces) leave the optimum unique and its multipliers not:
      // the pivoted LDLT's (near-)zero pivots name them, and they are set free (they hold
      // with the others; a violated one rejoins below)
      for (int attempt = 0; attempt < 2; ++attempt) {
        held_rows(s, idx);
        auto S = s.S.topLeftCorner(na, na);
        s.LDLT.compute(S);
        if (s.LDLT.info() != Eigen::Success) return false;
        if (attempt == 1 || na < 2) break;
        Vec& D = s.Dpiv;
        D.head(na) = s.LDLT.vectorD();
        const double d0 = std::fabs(D[0]);  // the largest: the pivots are by the largest diagonal
        const Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, int> P(s.LDLT.transpositionsP());
        bool dropped = false;
        for (int a = 0; a < na; ++a) {
          const int k = P.indices()[a];  // row a's pivot
          if (idx[a] >= n_eq && k > 0 && std::fabs(D[k]) <= 1e-10 * d0) {
            side[idx[a]] = 0;
            dropped = true;
          }
        }
        if (!dropped) break;
        idx.clear();
        for (int k = 0; k < nr; ++k)
          if (side[k] != 0) idx.push_back(k);
        na = (int)idx.size();
        if (na == 0) break;
      }
    }
    auto lam = s.Lam.head(na);
    if (na > 0) {
      auto S = s.S.topLeftCorner(na, na);
      auto r = s.R.head(na);
      r.noalias() = s.Ca.topRows(na) * s.Y0;
      for (int a = 0; a < na; ++a) r[a] -= side[idx[a]] == -1 ? l[idx[a]] : u[idx[a]];
      lam = s.LDLT.solve(r);
      if (!((S * lam - r).norm() <= 1e-9 * (1.0 + r.norm())) || !all_finite(lam.data(), na)) return false;
      subtract_held(s, lam, y);
    }
    Vec& xp = s.X;
    xp = s.D.cwiseProduct(y);
    row_values(s, xp);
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
    for (int k = n_eq; k < nr; ++k) {
      if (side[k] != 0) continue;
      if (std::isfinite(l[k]) && s.Cp[k] < l[k] - 1e-9 * (1.0 + std::fabs(l[k]))) {
        side[k] = -1;
        changed = true;
      } else if (std::isfinite(u[k]) && s.Cp[k] > u[k] + 1e-9 * (1.0 + std::fabs(u[k]))) {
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
void sides_from_x(BudgetedQP::Impl& s, int n_eq, const Vec& x, std::vector<int>& side) {
  row_values(s, x);
  const Vec& cx = s.Cp;
  const int nr = (int)s.lall.size();
  for (int k = 0; k < nr; ++k) {
    const double l = s.lall[k], u = s.uall[k];
    side[k] = 0;
    const bool fl = std::isfinite(l), fu = std::isfinite(u);
    if (fu && u - cx[k] <= 1e-6 * (1.0 + std::fabs(u))) side[k] = 1;
    if (fl && cx[k] - l <= 1e-6 * (1.0 + std::fabs(l))) side[k] = -1;
    if ((fl && fu && l == u) || k < n_eq) side[k] = 2;
  }
}

}  // namespace

// gproj_qp/controllers/solvers.py: ProxQPSolver.solve (warm start, cold retry), each solve
// run in as few calls as the budget allows, the budget checked between them; then the
// polish (qp_problem.py: polish).
int BudgetedQP::solve(const Mat& H, const Vec& g, const Mat& A, const Vec& b, const Mat& C, const Vec& l,
                      const Vec& u, const SolverSettings& set, Clock::time_point t0, double budget) {
  Impl& s = *impl_;
  const Clock::time_point ts = Clock::now();
  iterations = 0;
  polished = false;
  solved_by_active_set = false;
  s.A = &A;
  s.C = &C;
  if (n_eq_) {
    s.lall.head(n_eq_) = b;
    s.uall.head(n_eq_) = b;
  }
  s.lall.tail(n_in_) = l;
  s.uall.tail(n_in_) = u;
  prepare(s, H, g);
  auto finish = [&]() {
    solve_time = seconds_since(ts);
    n_active = 0;
    if (polished) {
      row_val = s.Cp.tail(n_in_);  // the active-set step's last rows, at x
    } else {
      row_val.noalias() = C * x;
    }
    const double tol = 1e-7;
    for (int k = 0; k < n_in_; ++k) {
      active[k] = 0;
      if (row_val[k] - l[k] <= tol * (1.0 + std::fabs(l[k]))) active[k] = -1;
      if (u[k] - row_val[k] <= tol * (1.0 + std::fabs(u[k]))) active[k] = active[k] == -1 ? 2 : 1;
      n_active += active[k] == 0 ? 0 : (active[k] == 2 ? 2 : 1);
    }
    return kQPSolved;
  };
  // the previous solve's active set, kept if it is still optimal (exactly: the KKT
  // conditions are checked): consecutive cycles rarely change it, and then no solver runs
  if (s.warm && set.warm_active_set) {
    std::vector<int> side = s.prev;
    int passes = 0;
    if (active_set(s, n_eq_, set.active_set_passes, side, passes, x)) {
      s.prev = side;
      iterations = passes;
      polished = solved_by_active_set = true;
      return finish();
    }
  }
  // the solver gets 3/4 of the budget; the rest tells an infeasible problem from a slow one
  auto out_of_time = [&]() { return budget > 0.0 && seconds_since(t0) > 0.75 * budget; };
  // the outer iterations of the next call: all that are left without a budget; with one, as
  // many as the solver's share of it still fits at the measured time per outer iteration (80 %),
  // at least min_outer in all, chunk_iter while that time is unknown. Each call into ProxQP
  // restarts its inner tolerance schedule (calls of one iteration each made a warm solve of a
  // whole-body QP take 91 outer iterations where one call takes 3 to 6).
  auto batch = [&](int left, int outer) -> int {
    if (budget <= 0.0) return left;
    const int floor_ = std::max(set.min_outer - outer, 1);
    if (outer_time <= 0.0) return std::min(left, std::max(set.chunk_iter, floor_));
    const double fits = 0.8 * (0.75 * budget - seconds_since(t0)) / outer_time;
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
      if (done > 0) outer_time = std::max(dt / done, 0.9 * outer_time);
      const px::QPSolverOutput st = s.qp->results.info.status;
      if (st != px::QPSolverOutput::PROXQP_MAX_ITER_REACHED) return st;
      if (outer >= max_outer) return st;
      // the budget stops a solve only after its first min_outer iterations, so that a pause
      // of the machine does not fail a solve that would converge in a few
      if (outer >= set.min_outer && out_of_time()) return px::QPSolverOutput::PROXQP_NOT_RUN;  // marks the budget
      if (done == 0) return st;  // no progress possible
    }
  };
  auto solved = [&]() {
    x = s.qp->results.x;
    sides_from_x(s, n_eq_, x, s.side);
    int passes = 0;
    polished = active_set(s, n_eq_, set.active_set_passes, s.side, passes, x);
    s.warm = polished;
    if (polished) s.prev = s.side;
    return finish();
  };
  // the equalities (none: ProxQP's nullopt)
  proxsuite::optional<px::dense::MatRef<double>> Ao;
  proxsuite::optional<px::dense::VecRef<double>> bo;
  if (n_eq_) {
    Ao.emplace(A);
    bo.emplace(b);
  }
  px::QPSolverOutput st = px::QPSolverOutput::PROXQP_NOT_RUN;
  const bool warm = s.qp != nullptr && s.qp_warm;
  if (warm) {
    s.qp->update(H, g, Ao, bo, C, l, u, false);
    st = run(set.warm_max_iter);
    if (st == px::QPSolverOutput::PROXQP_SOLVED) return solved();
    if (iterations > 0 && out_of_time()) st = px::QPSolverOutput::PROXQP_NOT_RUN;
  }
  // a cold start (equilibration and a first factorization: a few hundred microseconds on a
  // hard problem) only if most of the budget is left
  const bool time_for_cold = !warm || budget <= 0.0 || seconds_since(t0) < 0.25 * budget;
  if (!(warm && st == px::QPSolverOutput::PROXQP_NOT_RUN) && time_for_cold) {
    s.qp = std::make_unique<px::dense::QP<double>>(nx_, n_eq_, n_in_);
    px::Settings<double>& ps = s.qp->settings;
    ps.eps_abs = set.eps;
    ps.eps_rel = 0.0;
    ps.eps_primal_inf = 1e-8;  // solvers.py INFEASIBILITY_EPS (ProxQP's 1e-4 declared feasible QPs infeasible)
    ps.eps_dual_inf = 1e-8;
    ps.verbose = false;
    ps.max_iter_in = set.max_iter_in;
    ps.initial_guess = px::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    s.qp->init(H, g, Ao, bo, C, l, u);
    st = run(set.max_iter);
  }
  if (st == px::QPSolverOutput::PROXQP_SOLVED) {
    s.qp_warm = true;
    return solved();
  }
  s.warm = false;
  solve_time = seconds_since(ts);
  s.qp.reset();  // a failed solve must not poison the next warm start
  s.qp_warm = false;
  if (!time_for_cold && st == px::QPSolverOutput::PROXQP_MAX_ITER_REACHED) st = px::QPSolverOutput::PROXQP_NOT_RUN;
  switch (st) {
    case px::QPSolverOutput::PROXQP_NOT_RUN:
      return kQPOutOfTime;
    case px::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE:
      return kQPPrimalInfeasible;
    case px::QPSolverOutput::PROXQP_DUAL_INFEASIBLE:
      return kQPDualInfeasible;
    default:
      return kQPMaxIter;
  }
}

// gproj_qp/controllers/qp_problem.py: elastic_check.
int elastic_check(const Mat& C, const Vec& l, const Vec& u, Clock::time_point t0, double budget,
                  const std::function<std::string(int)>& label, std::string& rows) {
  const int nx = (int)C.cols(), ni = (int)C.rows();
  if (ni == 0) return 0;
  Vec scale(ni);
  for (int k = 0; k < ni; ++k) {
    const double nr = C.row(k).norm();
    scale[k] = nr > 0.0 ? nr : 1.0;
  }
  Mat He = Mat::Zero(nx + ni, nx + ni);
  He.diagonal().head(nx).setConstant(1e-12);
  He.diagonal().tail(ni).setOnes();
  Mat Ce(ni, nx + ni);
  Ce.leftCols(nx) = scale.cwiseInverse().asDiagonal() * C;
  Ce.rightCols(ni).setIdentity();
  const Vec ln = l.cwiseQuotient(scale), un = u.cwiseQuotient(scale);
  px::dense::QP<double> qp(nx + ni, 0, ni);
  qp.settings.eps_abs = 1e-8;
  qp.settings.eps_rel = 0.0;
  qp.settings.verbose = false;
  qp.settings.max_iter_in = 20;
  qp.settings.initial_guess = px::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
  qp.init(He, Vec::Zero(nx + ni), proxsuite::nullopt, proxsuite::nullopt, Ce, ln, un);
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
  bool any = false;
  std::ostringstream os;
  for (int k = 0; k < ni; ++k) {
    const double sv = qp.results.x[nx + k];
    const double bd =
        std::max(std::isfinite(ln[k]) ? std::fabs(ln[k]) : 0.0, std::isfinite(un[k]) ? std::fabs(un[k]) : 0.0);
    if (std::fabs(sv) > 1e-6 * (1.0 + bd)) {
      os << (any ? ", " : "") << label(k) << " (off by " << fmt("%+.3g", sv * scale[k]) << ")";
      any = true;
    }
  }
  rows = os.str();
  return any ? 1 : 0;
}

}  // namespace gproj
