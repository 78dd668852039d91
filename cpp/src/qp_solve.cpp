// The budgeted dual active-set solve of every compiled cycle: see qp_solve.hpp.
#include "gproj/qp_solve.hpp"
#include "gproj/small.hpp"
#include "gproj/util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <sstream>

#include <Eigen/Cholesky>

namespace gproj {

using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct BudgetedQP::Impl {
  std::vector<std::pair<int, int>> hblocks;
  // the dual method's factors (J = L^-T Q, R) and vectors, preallocated (nx; grn: per row)
  Mat GJ, GR;
  Vec gd, gz, gr, gu, gn, gy, grn;
  std::vector<int> gact, gside;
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
  std::vector<int> side, prev, idx, side_try, perm, tr;
  Mat F;    // the pivoted LDL^T factor of S's held block (in place: L below the diagonal, D on it)
  Vec chk;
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
  s.F = Mat::Zero(nr, nr);
  s.tr.assign(nr, 0);
  for (const auto& blk : s.hblocks) {
    s.Hb.push_back(Mat::Zero(blk.second, blk.second));
    s.Wb.push_back(Mat::Zero(blk.second, nr));
    s.Ld.push_back(Vec::Zero(blk.second));
    s.LLT.emplace_back(blk.second);
  }
  s.hdiag.assign(s.hblocks.size(), 0);
  s.wcols.resize(s.hblocks.size());
  for (auto& w : s.wcols) w.reserve(nr);
  s.side.assign(nr, 0);
  s.prev.assign(nr, 0);
  s.side_try.assign(nr, 0);
  s.perm.assign(nr, 0);
  s.idx.reserve(nr);
  s.chk = Vec::Zero(nr);
  conflict.reserve((size_t)nr + 1);  // (a certificate names at most every row, plus one)
  s.GJ = s.GR = Mat::Zero(nx, nx);
  s.gd = s.gz = s.gr = s.gu = s.gn = s.gy = Vec::Zero(nx);
  s.grn = Vec::Zero(nr);
  s.gact.assign(nx, 0);
  s.gside.assign(nx, 0);
  x = Vec::Zero(nx);
  active = Eigen::VectorXi::Zero(n_in);
  row_val = Vec::Zero(n_in);
}

BudgetedQP::~BudgetedQP() = default;
BudgetedQP::BudgetedQP(BudgetedQP&&) noexcept = default;
BudgetedQP& BudgetedQP::operator=(BudgetedQP&&) noexcept = default;

void BudgetedQP::reset() { impl_->warm = false; }

namespace {

// LDL^T with symmetric diagonal pivoting (the largest remaining diagonal first) of the
// positive semi-definite n x n top-left block of W, in place: W's lower triangle becomes the
// unit L, its diagonal D; tr[k] is the row swapped with row k at step k. Eigen's LDLT does
// the same but reallocates its storage when n changes (the held rows' count changes from
// one pass to the next); this one works inside W. False when a pivot is not finite, or zero
// over a column that is not (then S is not semi-definite).
bool ldlt_pivoted(Mat& W, int n, std::vector<int>& tr) {
  for (int k = 0; k < n; ++k) {
    int j = k;
    double best = std::fabs(W(k, k));
    for (int i = k + 1; i < n; ++i)
      if (std::fabs(W(i, i)) > best) {
        best = std::fabs(W(i, i));
        j = i;
      }
    tr[k] = j;
    if (j != k) {
      for (int c = 0; c < n; ++c) std::swap(W(k, c), W(j, c));
      for (int r = 0; r < n; ++r) std::swap(W(r, k), W(r, j));
    }
    const double d = W(k, k);
    if (!std::isfinite(d)) return false;
    if (d == 0.0) {
      for (int i = k + 1; i < n; ++i)
        if (W(i, k) != 0.0) return false;
      continue;
    }
    for (int i = k + 1; i < n; ++i) W(i, k) /= d;
    for (int c = k + 1; c < n; ++c) {  // the trailing block, both triangles (swapped above)
      const double f = d * W(c, k);
      if (f == 0.0) continue;
      for (int i = k + 1; i < n; ++i) W(i, c) -= W(i, k) * f;
    }
  }
  return true;
}

// x <- S^+ x with S = P^T L D L^T P factored by ldlt_pivoted (a zero pivot's entry is zero,
// as Eigen's LDLT solves)
template <typename V>
void ldlt_pivoted_solve(const Mat& W, int n, const std::vector<int>& tr, V&& x) {
  for (int k = 0; k < n; ++k) std::swap(x[k], x[tr[k]]);
  for (int k = 0; k < n; ++k) {
    const double xk = x[k];
    if (xk != 0.0)
      for (int i = k + 1; i < n; ++i) x[i] -= W(i, k) * xk;
  }
  for (int k = 0; k < n; ++k) x[k] = std::fabs(W(k, k)) > std::numeric_limits<double>::min() ? x[k] / W(k, k) : 0.0;
  for (int k = n - 1; k >= 0; --k) {
    double acc = x[k];
    for (int i = k + 1; i < n; ++i) acc -= W(i, k) * x[i];
    x[k] = acc;
  }
  for (int k = n - 1; k >= 0; --k) std::swap(x[k], x[tr[k]]);
}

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
    Hb = Hblk;  // D Hblk D, entry by entry (the product form made a temporary: an allocation)
    for (int j = 0; j < bn; ++j)
      for (int i = 0; i < bn; ++i) Hb(i, j) *= s.D[b0 + i] * s.D[b0 + j];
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
        s.F.topLeftCorner(na, na) = S;
        if (!ldlt_pivoted(s.F, na, s.tr)) return false;
        if (attempt == 1 || na < 2) break;
        Vec& D = s.Dpiv;
        D.head(na) = s.F.diagonal().head(na);
        const double d0 = std::fabs(D[0]);  // the largest: the pivots are by the largest diagonal
        // the permutation of the pivoting, from its transpositions (as Eigen's PermutationMatrix
        // builds it, without allocating one)
        std::vector<int>& perm = s.perm;
        for (int a = 0; a < na; ++a) perm[a] = a;
        for (int k = na - 1; k >= 0; --k) std::swap(perm[k], perm[s.tr[k]]);
        bool dropped = false;
        for (int a = 0; a < na; ++a) {
          const int k = perm[a];  // row a's pivot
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
      lam = r;
      ldlt_pivoted_solve(s.F, na, s.tr, lam);
      auto res = s.chk.head(na);
      res.noalias() = S * lam;
      res -= r;
      if (!(res.norm() <= 1e-9 * (1.0 + r.norm())) || !all_finite(lam.data(), na)) return false;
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

// ------------------------------------------------------------------ the dual active-set solver
// Goldfarb and Idnani's dual method (Math. Programming 27, 1983) in the variables scaled by
// prepare() (x = D y: H's diagonal 1). Every iterate is the exact optimum of the rows held
// (the active set: the equalities, then inequality rows at the bound they were violated at),
// with their multipliers of the right sign; a row violated at the iterate is added, after
// the partial steps that drop a held row whose multiplier would change sign. Each step costs
// O(nx^2): J = L^-T Q (H = L L^T, Q orthogonal), R upper triangular with L^-1 N = Q [R; 0]
// over the held rows' normals N, both updated by Givens rotations. It ends in a finite
// number of steps: at the optimum, or with a row that cannot be added (no step makes it hold
// and no held row can be released: the rows are infeasible, and the row with the held rows
// it depends on is the certificate). The clock is read at every step.

// add the normal whose J^T n is d to the held set at position q: rotations zero d[q+1..],
// applied to J's columns; R's column q = d[0..q]
void gi_add(BudgetedQP::Impl& s, int q) {
  const int nx = (int)s.gd.size();
  double* d = s.gd.data();
  for (int j = nx - 1; j > q; --j) {
    double c = d[j - 1], sn = d[j];
    const double h = std::hypot(c, sn);
    if (h == 0.0) continue;
    c /= h;
    sn /= h;
    d[j] = 0.0;
    d[j - 1] = h;
    double* a = s.GJ.col(j - 1).data();
    double* b = s.GJ.col(j).data();
    for (int k = 0; k < nx; ++k) {
      const double t1 = a[k], t2 = b[k];
      a[k] = c * t1 + sn * t2;
      b[k] = -sn * t1 + c * t2;
    }
  }
  for (int i = 0; i <= q; ++i) s.GR(i, q) = d[i];
  for (int i = q + 1; i < nx; ++i) s.GR(i, q) = 0.0;
}

// release the held row at position l of q: R's columns after it shift left, the rotations
// that make R upper triangular again applied to J's columns
void gi_drop(BudgetedQP::Impl& s, int l, int q) {
  const int nx = (int)s.gd.size();
  for (int j = l; j < q - 1; ++j) {
    s.gact[j] = s.gact[j + 1];
    s.gside[j] = s.gside[j + 1];
    s.gu[j] = s.gu[j + 1];
    for (int i = 0; i <= j + 1; ++i) s.GR(i, j) = s.GR(i, j + 1);
  }
  for (int j = l; j < q - 1; ++j) {  // R(j + 1, j) below the diagonal
    double c = s.GR(j, j), sn = s.GR(j + 1, j);
    const double h = std::hypot(c, sn);
    if (h == 0.0) continue;
    c /= h;
    sn /= h;
    s.GR(j, j) = h;
    s.GR(j + 1, j) = 0.0;
    for (int k = j + 1; k < q - 1; ++k) {
      const double t1 = s.GR(j, k), t2 = s.GR(j + 1, k);
      s.GR(j, k) = c * t1 + sn * t2;
      s.GR(j + 1, k) = -sn * t1 + c * t2;
    }
    double* a = s.GJ.col(j).data();
    double* b = s.GJ.col(j + 1).data();
    for (int k = 0; k < nx; ++k) {
      const double t1 = a[k], t2 = b[k];
      a[k] = c * t1 + sn * t2;
      b[k] = -sn * t1 + c * t2;
    }
  }
}

// row k of [A; C] scaled (times D) into n
void scaled_row(const BudgetedQP::Impl& s, int k, Vec& n) {
  if (k < s.n_eq)
    n = s.A->row(k).transpose().cwiseProduct(s.D);
  else
    n = s.C->row(k - s.n_eq).transpose().cwiseProduct(s.D);
}

// d = J^T n, z = J2 d2 (the step in y that keeps the held rows), r = R^-1 d1 (how the held
// multipliers change): the step of adding n at q held rows
void gi_directions(BudgetedQP::Impl& s, const Vec& n, int q) {
  const int nx = (int)n.size();
  s.gd.noalias() = s.GJ.transpose() * n;
  if (q < nx)
    s.gz.noalias() = s.GJ.rightCols(nx - q) * s.gd.tail(nx - q);
  else
    s.gz.setZero();
  for (int i = q - 1; i >= 0; --i) {
    double v = s.gd[i];
    for (int k = i + 1; k < q; ++k) v -= s.GR(i, k) * s.gr[k];
    s.gr[i] = v / s.GR(i, i);
  }
}

enum GIOutcome { kGISolved = 0, kGIOutOfTime = 1, kGIMaxIter = 2, kGIInfeasible = 3, kGINotConvex = 4 };

// The dual method from the unconstrained optimum (prepare's Y0). y: the solution (scaled);
// side: per row of [A; C] where it is held (2 equality, -1 lower, +1 upper, 0 free); conflict:
// on infeasibility, the row that could not be added first, then the held rows it depends on.
int gi_solve(BudgetedQP::Impl& s, Clock::time_point t0, double budget, int max_steps, int& steps,
             std::vector<int>& conflict) {
  const int nx = (int)s.D.size(), n_eq = s.n_eq, nr = (int)s.lall.size();
  steps = 0;
  conflict.clear();
  if (!s.ok) return kGINotConvex;
  // a row whose bounds cross (beyond the rows' tolerance) cannot hold whatever x is
  for (int k = n_eq; k < nr; ++k)
    if (s.lall[k] > s.uall[k] + 1e-9 * (1.0 + std::fabs(s.uall[k]))) {
      conflict.push_back(k);
      return kGIInfeasible;
    }
  // J = L^-T block by block (the scaled blocks' factors from prepare)
  s.GJ.setZero();
  for (size_t b = 0; b < s.hblocks.size(); ++b) {
    const int b0 = s.hblocks[b].first, bn = s.hblocks[b].second;
    if (s.hdiag[b]) {
      for (int i = 0; i < bn; ++i) s.GJ(b0 + i, b0 + i) = 1.0 / s.Ld[b][i];
    } else {
      auto Jb = s.GJ.block(b0, b0, bn, bn);
      Jb.setIdentity();
      small_lower_solve(s.LLT[b].factor(), Jb, true);
    }
  }
  Vec& y = s.gy;
  y = s.Y0;
  int q = 0;
  std::fill(s.side.begin(), s.side.end(), 0);
  for (int k = 0; k < nr; ++k) {  // the scaled rows' norms
    s.grn[k] = (k < n_eq ? s.A->row(k) : s.C->row(k - n_eq)).cwiseProduct(s.D.transpose()).norm();
  }
  auto over = [&]() { return budget > 0.0 && seconds_since(t0) > budget; };
  auto dependent = [&](int p) {  // the certificate: p and the held rows it combines
    conflict.push_back(p);
    const double rmax = q ? s.gr.head(q).cwiseAbs().maxCoeff() : 0.0;
    for (int j = 0; j < q; ++j)
      if (std::fabs(s.gr[j]) > 1e-9 * rmax) conflict.push_back(s.gact[j]);
  };
  // the equalities, each held from the start (a row that depends on those before it and
  // holds with them is left out; one that does not hold makes the rows infeasible)
  for (int k = 0; k < n_eq; ++k) {
    ++steps;
    scaled_row(s, k, s.gn);
    const double tol = 1e-9 * (1.0 + std::fabs(s.lall[k]));
    const double res = s.gn.dot(y) - s.lall[k];  // A_k x - b_k (x = D y)
    gi_directions(s, s.gn, q);
    const double dd = s.gd.squaredNorm(), zz = q < nx ? s.gd.tail(nx - q).squaredNorm() : 0.0;
    if (!(zz > 1e-14 * dd)) {
      if (std::fabs(res) <= tol) continue;
      dependent(k);
      return kGIInfeasible;
    }
    const double t = -res / zz;
    y.noalias() += t * s.gz;
    for (int j = 0; j < q; ++j) s.gu[j] -= t * s.gr[j];
    gi_add(s, q);
    s.gact[q] = k;
    s.gside[q] = 2;
    s.gu[q] = t;
    ++q;
    s.side[k] = 2;
  }
  for (;;) {
    if (over()) return kGIOutOfTime;
    // the most violated row (by its distance in y) not held
    s.X = s.D.cwiseProduct(y);
    row_values(s, s.X);
    int p = -1, sg = 0;
    double worst = 0.0;
    for (int k = n_eq; k < nr; ++k) {
      if (s.side[k] != 0 || !(s.grn[k] > 0.0)) continue;
      const double l = s.lall[k], u = s.uall[k], v = s.Cp[k];
      double viol = 0.0;
      int side = 0;
      if (std::isfinite(l) && v < l - 1e-9 * (1.0 + std::fabs(l))) {
        viol = l - v;
        side = -1;
      } else if (std::isfinite(u) && v > u + 1e-9 * (1.0 + std::fabs(u))) {
        viol = v - u;
        side = 1;
      }
      if (side != 0 && viol / s.grn[k] > worst) {
        worst = viol / s.grn[k];
        p = k;
        sg = side;
      }
    }
    if (p < 0) return kGISolved;
    // n . y >= bnd with n pointing to the feasible side
    scaled_row(s, p, s.gn);
    double bnd = s.lall[p];
    if (sg == 1) {
      s.gn = -s.gn;
      bnd = -s.uall[p];
    }
    double up = 0.0;
    for (;;) {
      if (++steps > max_steps) return kGIMaxIter;
      if (over()) return kGIOutOfTime;
      const double sp = s.gn.dot(y) - bnd;
      gi_directions(s, s.gn, q);
      double t1 = std::numeric_limits<double>::infinity();
      int l = -1;
      const double rmax = q ? s.gr.head(q).cwiseAbs().maxCoeff() : 0.0;
      for (int j = 0; j < q; ++j) {
        if (s.gside[j] == 2 || !(s.gr[j] > 1e-12 * rmax)) continue;
        const double ratio = s.gu[j] / s.gr[j];
        if (ratio < t1) {
          t1 = ratio;
          l = j;
        }
      }
      const double dd = s.gd.squaredNorm(), zz = q < nx ? s.gd.tail(nx - q).squaredNorm() : 0.0;
      const bool full = zz > 1e-14 * dd;
      const double t2 = full ? -sp / zz : std::numeric_limits<double>::infinity();
      if (!full && l < 0) {
        dependent(p);
        return kGIInfeasible;
      }
      const double t = std::min(t1, t2);
      if (full) y.noalias() += t * s.gz;
      for (int j = 0; j < q; ++j) s.gu[j] -= t * s.gr[j];
      up += t;
      if (full && t2 <= t1) {  // p holds: held from now
        gi_add(s, q);
        s.gact[q] = p;
        s.gside[q] = sg;
        s.gu[q] = up;
        ++q;
        s.side[p] = sg;
        break;
      }
      s.side[s.gact[l]] = 0;  // a held row's multiplier reached 0: released
      gi_drop(s, l, q);
      --q;
    }
  }
}

}  // namespace

// gproj_qp/controllers/solvers.py: the dual active-set solver; the previous solve's active
// set first (exact, its KKT conditions checked), then the dual method within the budget.
int BudgetedQP::solve(const Mat& H, const Vec& g, const Mat& A, const Vec& b, const Mat& C, const Vec& l,
                      const Vec& u, const SolverSettings& set, Clock::time_point t0, double budget) {
  Impl& s = *impl_;
  const Clock::time_point ts = Clock::now();
  iterations = 0;
  polished = false;
  solved_by_active_set = false;
  conflict.clear();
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
    row_val = s.Cp.tail(n_in_);  // the last rows' values, at x
    const double tol = 1e-7;
    for (int k = 0; k < n_in_; ++k) {
      active[k] = 0;
      if (row_val[k] - l[k] <= tol * (1.0 + std::fabs(l[k]))) active[k] = -1;
      if (u[k] - row_val[k] <= tol * (1.0 + std::fabs(u[k]))) active[k] = active[k] == -1 ? 2 : 1;
      n_active += active[k] == 0 ? 0 : (active[k] == 2 ? 2 : 1);
    }
    polished = true;
    return kQPSolved;
  };
  // the previous solve's active set, kept if it is still optimal (exactly: the KKT
  // conditions are checked): consecutive cycles rarely change it, and then no step of the
  // dual method runs
  if (s.warm && set.warm_active_set) {
    std::vector<int>& side = s.side_try;
    side = s.prev;  // (the same size: no allocation)
    int passes = 0;
    if (active_set(s, n_eq_, set.active_set_passes, side, passes, x)) {
      s.prev = side;
      iterations = passes;
      solved_by_active_set = true;
      return finish();
    }
  }
  const int cap = set.max_iter > 0 ? set.max_iter : 10 * (nx_ + n_eq_ + n_in_) + 50;
  int steps = 0;
  const int out = gi_solve(s, t0, budget, cap, steps, conflict);
  iterations += steps;
  if (out == kGISolved) {
    x = s.X;  // D y at the last check (row values s.Cp at it)
    if (!all_finite(x.data(), nx_)) {
      s.warm = false;
      solve_time = seconds_since(ts);
      return kQPMaxIter;
    }
    s.prev = s.side;
    s.warm = true;
    return finish();
  }
  s.warm = false;
  solve_time = seconds_since(ts);
  switch (out) {
    case kGIOutOfTime:
      return kQPOutOfTime;
    case kGIInfeasible:
      return kQPInfeasible;
    case kGINotConvex:
      return kQPNotConvex;
    default:
      return kQPMaxIter;
  }
}

}  // namespace gproj
