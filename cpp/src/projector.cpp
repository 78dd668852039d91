// The generalized projector kernel: see projector.hpp.
//
// The SVD of a row set is a one-sided Jacobi (Hestenes) orthogonalisation of the rows:
// rotating pairs of rows until they are orthogonal leaves vectors whose norms are the
// singular values and whose directions are the right singular vectors. It is accurate to
// high relative precision and fast at these sizes (tens of rows and columns). A set with
// more rows than columns is first reduced to its n x n triangular factor by Householder
// QR; when that factor is provably well conditioned (smallest singular value above the
// band, by the Frobenius bound of its inverse) the span is everything and no sweep runs.
#include "gproj/projector.hpp"

#include <algorithm>
#include <bitset>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include <Eigen/Core>

namespace gproj {

namespace {

double fade(double rho, double lo, double band);

inline double dot(const double* a, const double* b, int n) {
  double s = 0.0;
  for (int k = 0; k < n; ++k) s += a[k] * b[k];
  return s;
}

// The same for the factorisations' inner loops: plain for the short rows of an arm (a few
// entries: Eigen's dynamic-size reduction costs more than it saves), Eigen's vectorised
// reduction for long ones (a humanoid's 35 columns)
inline double row_dot(const double* a, const double* b, int n) {
  if (n < 16) return dot(a, b, n);
  return Eigen::Map<const Eigen::VectorXd>(a, n).dot(Eigen::Map<const Eigen::VectorXd>(b, n));
}

// Rows R (k x n) are overwritten by orthogonal rows spanning the same space. A row whose
// norm falls below 1e-14 is numerical noise left by an exactly dependent row: it counts as
// zero and is not rotated any more. nrm: k doubles of work.
void jacobi_rows(double* R, int k, int n, double* nrm) {
  const double eps2 = 1e-30, noise2 = 1e-28;  // (1e-15)^2: rows orthogonal to 1e-15 of their norms
  for (int sweep = 0; sweep < 60; ++sweep) {
    bool rotated = false;
    for (int p = 0; p < k; ++p) nrm[p] = dot(R + (size_t)p * n, R + (size_t)p * n, n);
    for (int p = 0; p < k - 1; ++p) {
      double* rp = R + (size_t)p * n;
      for (int q = p + 1; q < k; ++q) {
        double* rq = R + (size_t)q * n;
        const double a = nrm[p], b = nrm[q];
        if (a <= noise2 || b <= noise2) continue;
        const double c = dot(rp, rq, n);
        if (c * c <= eps2 * (a * b)) continue;  // |c| <= 1e-15 sqrt(a b), without the square root
        const double zeta = (b - a) / (2.0 * c);
        const double t = (zeta >= 0.0 ? 1.0 : -1.0) / (std::fabs(zeta) + std::sqrt(1.0 + zeta * zeta));
        const double cs = 1.0 / std::sqrt(1.0 + t * t), sn = cs * t;
        for (int j = 0; j < n; ++j) {
          const double x = rp[j], y = rq[j];
          rp[j] = cs * x - sn * y;
          rq[j] = sn * x + cs * y;
        }
        // the rotation that zeroes c moves t c of squared norm from row p to row q
        nrm[p] = a - t * c;
        nrm[q] = b + t * c;
        rotated = true;
      }
    }
    if (!rotated) break;
  }
}

// k > n rows: replace R by the n x n triangular factor of R = Q T (Householder QR). The rows
// of T span the rows of R and have the same singular values. Returns n.
int householder_rows(double* R, int k, int n) {
  for (int j = 0; j < n; ++j) {
    double nx = 0.0;
    for (int i = j; i < k; ++i) nx += R[(size_t)i * n + j] * R[(size_t)i * n + j];
    if (nx == 0.0) continue;
    nx = std::sqrt(nx);
    const double x0 = R[(size_t)j * n + j];
    const double alpha = x0 >= 0.0 ? -nx : nx;
    const double v0 = x0 - alpha;
    const double vtv = v0 * v0 + (nx * nx - x0 * x0);
    if (vtv <= 0.0) continue;
    const double beta = 2.0 / vtv;
    R[(size_t)j * n + j] = alpha;
    for (int c = j + 1; c < n; ++c) {
      double s = v0 * R[(size_t)j * n + c];
      for (int i = j + 1; i < k; ++i) s += R[(size_t)i * n + j] * R[(size_t)i * n + c];
      s *= beta;
      R[(size_t)j * n + c] -= s * v0;
      for (int i = j + 1; i < k; ++i) R[(size_t)i * n + c] -= s * R[(size_t)i * n + j];
    }
    for (int i = j + 1; i < k; ++i) R[(size_t)i * n + j] = 0.0;
  }
  for (int i = 1; i < n; ++i)
    for (int c = 0; c < i; ++c) R[(size_t)i * n + c] = 0.0;
  return n;
}

// Whether the smallest singular value of the n x n upper-triangular T exceeds thr, by
// s_min = 1 / ||T^-1||_2 >= 1 / ||T^-1||_F. A false answer only means "not proven".
bool well_conditioned(const double* T, int n, double thr, double* col) {
  if (!(thr > 0.0)) return false;
  const double limit = 1.0 / (thr * thr);
  double fro = 0.0;
  for (int j = 0; j < n; ++j) {
    for (int i = j; i >= 0; --i) {
      double s = (i == j) ? 1.0 : 0.0;
      for (int k = i + 1; k <= j; ++k) s -= T[(size_t)i * n + k] * col[k];
      const double d = T[(size_t)i * n + i];
      if (d == 0.0) return false;
      col[i] = s / d;
      fro += col[i] * col[i];
    }
    if (!(fro < limit)) return false;
  }
  return true;
}

// The r x r triangular M (lower or upper, row-major) with at most one singular value at or
// below thr, found without sweeps: true, with that direction's unit right singular vector v
// (r) and its singular value s1, when it is proven that every other singular value lies
// above thr. M^-1 (into Minv, r x r) has ||M^-1||_F^2 = sum_i 1 / s_i^2; power iteration on
// M^-1 M^-T gives the largest term, 1 / s1^2, and its vector v; the sum of the others (the
// Frobenius norm less that term) below 1 / (2 thr^2) proves them all above sqrt(2) thr. The
// vector is accepted when its residual bounds its angle to the true one by 1e-14 (the gap
// from 1 / s1^2 to the others' sum). False: not proven (two or more directions near or
// below thr, or too close to each other): the caller sweeps. x, z: r doubles of work each.
bool one_weak_direction(const double* M, int r, bool lower, double thr, double* Minv, double* x, double* z, double* v,
                        double& s1) {
  if (!(thr > 0.0) || r <= 0) return false;
  for (int c = 0; c < r; ++c) {  // column c of M^-1: M y = e_c by substitution
    double* y = x;
    if (lower) {
      for (int i = 0; i < r; ++i) {
        if (i < c) {
          y[i] = 0.0;
          continue;
        }
        double sm = (i == c) ? 1.0 : 0.0;
        for (int j = c; j < i; ++j) sm -= M[(size_t)i * r + j] * y[j];
        y[i] = sm / M[(size_t)i * r + i];
      }
    } else {
      for (int i = r - 1; i >= 0; --i) {
        if (i > c) {
          y[i] = 0.0;
          continue;
        }
        double sm = (i == c) ? 1.0 : 0.0;
        for (int j = i + 1; j <= c; ++j) sm -= M[(size_t)i * r + j] * y[j];
        y[i] = sm / M[(size_t)i * r + i];
      }
    }
    for (int i = 0; i < r; ++i) Minv[(size_t)i * r + c] = y[i];
  }
  double fro = 0.0, best = -1.0;
  int start = 0;
  for (int i = 0; i < r; ++i) {
    double rn = 0.0;
    for (int j = 0; j < r; ++j) rn += Minv[(size_t)i * r + j] * Minv[(size_t)i * r + j];
    fro += rn;
    if (rn > best) {
      best = rn;
      start = i;
    }
  }
  if (!std::isfinite(fro) || !(fro > 0.0)) return false;
  for (int i = 0; i < r; ++i) v[i] = i == start ? 1.0 : 0.0;
  const double limit = 0.5 / (thr * thr);
  for (int it = 0; it < 16; ++it) {
    for (int j = 0; j < r; ++j) {  // x = M^-T v
      double sm = 0.0;
      for (int i = 0; i < r; ++i) sm += Minv[(size_t)i * r + j] * v[i];
      x[j] = sm;
    }
    double lam = 0.0;  // the Rayleigh quotient v^T (M^-1 M^-T) v = ||x||^2 (v a unit vector)
    for (int j = 0; j < r; ++j) lam += x[j] * x[j];
    double nz = 0.0, res = 0.0;
    for (int i = 0; i < r; ++i) {  // z = M^-1 x = (M^-1 M^-T) v; its residual z - lam v
      double sm = 0.0;
      for (int j = 0; j < r; ++j) sm += Minv[(size_t)i * r + j] * x[j];
      z[i] = sm;
      nz += sm * sm;
      res += (sm - lam * v[i]) * (sm - lam * v[i]);
    }
    const double rest = fro - lam;  // >= the sum of the other terms, to rounding
    if (!(rest <= limit) || !(lam > rest) || !(nz > 0.0)) return false;  // another direction near or below thr
    const double inv = 1.0 / std::sqrt(nz);
    if (std::sqrt(res) <= 1e-14 * (lam - rest)) {  // the angle to the true vector <= ||res|| / gap
      s1 = 1.0 / std::sqrt(lam);
      return std::isfinite(s1);
    }
    for (int i = 0; i < r; ++i) v[i] = z[i] * inv;
  }
  return false;
}

// Nested row sets S_0 c S_1 c ... c S_(L-1) at once: R (k x n) holds the rows of S_0, then
// those S_1 adds, and so on (group l ends at row gend[l]). One pivoted LQ factorisation as in
// lq_projector, its pivots chosen within each group in turn, so that the first r_l rows of Q
// span S_l: Pi_l = Q_(0:r_l)^T Q_(0:r_l), each the previous plus its group's rows. A group's
// rows whose remaining norms are at or below drop lie in the span of the earlier ones and are
// dropped; T's leading r_l block is S_l's triangular factor and the Frobenius bound of its
// inverse (which only grows with l) proves S_l's singular values past thr. proven[l] = 1
// and Pis[l] (n x n) written for every set proven so; a set of n independent rows gets
// exactly I (and proven[l] = 2). With rtol > 0, every set not proven gets its spectral
// projector Pi_f from the same factorisation (proven[l] = 3): S_l's rows are [T_l; X_l] Q_l,
// T_l the leading r_l x r_l block of T and X_l the coordinates of the rows dropped so far
// (they lie in the span, but count in the singular values: each is a unit row), so their
// singular values and right singular vectors are those of [T_l; X_l], rotated by Q_l. That
// r_l-column matrix is reduced to its triangular factor and one-sided Jacobi sweeps on it
// (r_l columns, not n) give rows t_i, orthogonal, of norms s_i: Pi_f = sum_i f(s_i) / s_i^2
// (t_i Q_l)^T (t_i Q_l). Dropped rows are kept at the end of R (and rotated by every
// reflection, so that their first entries are their coordinates). work: 2 k n + 2 k^2 + 3 k
// + n doubles.
void nested_lq_projectors(double* R, int k, int n, const int* gend, int L, double thr, double drop, double* work,
                          double* Pis, char* proven, double rtol, double band) {
  using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  double* E = work;
  double* U = E + (size_t)k * n;
  double* v0 = U + (size_t)k * k;
  double* beta = v0 + k;
  double* col = beta + k;
  int rl[64], dz[64];  // per set: rows placed; where the rows dropped so far start in R
  int r = 0, kk = k, ge = 0;  // rows placed; end of the rows not dropped; end of the current group in R
  for (int l = 0; l < L; ++l) {
    ge += gend[l] - (l ? gend[l - 1] : 0);
    while (r < ge) {
      int best = r;
      double bn = -1.0;
      for (int j = r; j < ge && r < n; ++j) {
        const double* rj = R + (size_t)j * n + r;
        const double nj = row_dot(rj, rj, n - r);
        if (nj > bn) {
          bn = nj;
          best = j;
        }
      }
      if (r >= n || bn <= drop * drop) {  // the group's other rows lie in the span so far
        const int gone = ge - r;  // to the end of the rows kept: [kk, k) are the dropped rows
        if (kk > ge) std::rotate(R + (size_t)r * n, R + (size_t)ge * n, R + (size_t)kk * n);
        kk -= gone;
        ge = r;
        break;
      }
      if (best != r) std::swap_ranges(R + (size_t)r * n, R + (size_t)r * n + n, R + (size_t)best * n);
      double* ri = R + (size_t)r * n;
      const double x0 = ri[r];
      const double nx = std::sqrt(bn);
      const double alpha = x0 >= 0.0 ? -nx : nx;
      v0[r] = x0 - alpha;
      const double vtv = v0[r] * v0[r] + (bn - x0 * x0);
      beta[r] = vtv > 0.0 ? 2.0 / vtv : 0.0;
      ri[r] = alpha;
      if (beta[r] != 0.0) {
        const int len = n - r - 1;
        const double* vt = ri + r + 1;
        for (int j = r + 1; j < k; ++j) {  // the dropped rows too (their coordinates)
          double* rj = R + (size_t)j * n;
          double* rt = rj + r + 1;
          const double sd = beta[r] * (v0[r] * rj[r] + row_dot(vt, rt, len));
          rj[r] -= sd * v0[r];
          for (int c = 0; c < len; ++c) rt[c] -= sd * vt[c];
        }
      }
      ++r;
    }
    rl[l] = r;
    dz[l] = kk;
  }
  for (int l = 0; l < L; ++l) proven[l] = 0;
  if (r == 0) return;
  // U = T^T (upper triangular, r x r); the columns of U^-1 in turn: the bound of each prefix
  for (int i = 0; i < r; ++i)
    for (int j = 0; j < r; ++j) U[(size_t)i * r + j] = j >= i ? R[(size_t)j * n + i] : 0.0;
  const double limit = thr > 0.0 ? 1.0 / (thr * thr) : 0.0;
  double fro = 0.0;
  bool ok = thr > 0.0;
  int l = 0;
  while (l < L && rl[l] == 0) ++l;  // an empty set: not proven (the caller's sweeps decide)
  for (int j = 0; j < r && ok; ++j) {
    for (int i = j; i >= 0; --i) {
      double sm = (i == j) ? 1.0 : 0.0;
      for (int c = i + 1; c <= j; ++c) sm -= U[(size_t)i * r + c] * col[c];
      const double d = U[(size_t)i * r + i];
      if (d == 0.0) {
        ok = false;
        break;
      }
      col[i] = sm / d;
      fro += col[i] * col[i];
    }
    if (!ok || !(fro < limit)) {
      ok = false;
      break;
    }
    while (l < L && rl[l] == j + 1) proven[l++] = 1;
  }
  const bool spectral = rtol > 0.0;
  int last = 0;
  for (int x = 0; x < L; ++x)
    if (proven[x] || spectral) last = std::max(last, rl[x]);
  if (last == 0) {
    if (spectral)
      for (int x = 0; x < L; ++x) {  // no row counts: Pi_f = 0
        std::memset(Pis + (size_t)x * n * n, 0, sizeof(double) * (size_t)n * n);
        proven[x] = 3;
      }
    return;
  }
  // Q = [I 0] H_(r-1) ... H_0, its first `last` rows (the rows below are not needed)
  std::memset(E, 0, sizeof(double) * (size_t)last * n);
  for (int a = 0; a < last; ++a) E[(size_t)a * n + a] = 1.0;
  for (int i = r - 1; i >= 0; --i) {
    if (beta[i] == 0.0) continue;
    const int len = n - i - 1;
    const double* vt = R + (size_t)i * n + i + 1;
    for (int a = i; a < last; ++a) {  // e_a^T H_j = e_a^T for j > a: row a is untouched until H_a
      double* ea = E + (size_t)a * n;
      double* et = ea + i + 1;
      const double sd = ea[i] * v0[i] + row_dot(et, vt, len);
      if (sd == 0.0) continue;
      ea[i] -= beta[i] * sd * v0[i];
      const double bs = beta[i] * sd;
      for (int c = 0; c < len; ++c) et[c] -= bs * vt[c];
    }
  }
  int prev = 0;
  double* Pprev = nullptr;
  for (int x = 0; x < L; ++x) {
    if (!proven[x]) continue;
    Eigen::Map<RowMat> Pi(Pis + (size_t)x * n * n, n, n);
    if (rl[x] == n) {
      Pi.setIdentity();
      proven[x] = 2;
    } else {
      const Eigen::Map<const RowMat> Qb(E + (size_t)prev * n, rl[x] - prev, n);
      if (Pprev) {
        Pi = Eigen::Map<const RowMat>(Pprev, n, n);
        Pi.noalias() += Qb.transpose() * Qb;
      } else {
        Pi.noalias() = Qb.transpose() * Qb;
      }
    }
    prev = rl[x];
    Pprev = Pis + (size_t)x * n * n;
  }
  if (!spectral) return;
  double* Tw = col + k;  // [T_l; X_l], (r_l + dropped) x r_l
  double* a = Tw + (size_t)k * k;
  for (int x = 0; x < L; ++x) {
    if (proven[x]) continue;
    const int rr = rl[x], d = k - dz[x];
    Eigen::Map<RowMat> Pi(Pis + (size_t)x * n * n, n, n);
    Pi.setZero();
    proven[x] = 3;
    if (rr == 0) continue;
    for (int i = 0; i < rr; ++i)  // T_l, lower triangular (R's upper part holds the reflections)
      for (int j = 0; j < rr; ++j) Tw[(size_t)i * rr + j] = j <= i ? R[(size_t)i * n + j] : 0.0;
    for (int e = 0; e < d; ++e) std::memcpy(Tw + (size_t)(rr + e) * rr, R + (size_t)(dz[x] + e) * n, sizeof(double) * rr);
    if (d > 0) householder_rows(Tw, rr + d, rr);  // (upper triangular; T_l alone is lower)
    const Eigen::Map<const RowMat> Qm(E, rr, n);
    Eigen::Map<Eigen::RowVectorXd> am(a, n);
    double s1 = 0.0;
    // one direction at or below the band (two targets in conflict: the rows come within the
    // band of each other), the others proven above it: Pi_f = Q_l^T Q_l - (1 - f(s1)) w w^T,
    // w = v^T Q_l its unit direction (a Frobenius bound, a few substitutions, no sweeps)
    if (one_weak_direction(Tw, rr, d == 0, band > rtol ? band : rtol, U, v0, beta, col, s1)) {
      Pi.noalias() = Qm.transpose() * Qm;
      const double f = band_factor(s1, rtol, band);
      if (f != 1.0) {
        am.noalias() = Eigen::Map<const Eigen::RowVectorXd>(col, rr) * Qm;
        Pi.noalias() -= (1.0 - f) * am.transpose() * am;
      }
      continue;
    }
    jacobi_rows(Tw, rr, rr, col);
    for (int i = 0; i < rr; ++i) {
      const Eigen::Map<const Eigen::RowVectorXd> ti(Tw + (size_t)i * rr, rr);
      const double s2 = ti.squaredNorm();
      if (s2 <= 1e-28) continue;
      const double f = band_factor(std::sqrt(s2), rtol, band);
      if (f == 0.0) continue;
      am.noalias() = ti * Qm;
      Pi.noalias() += (f / s2) * am.transpose() * am;
    }
  }
}

// k < n rows of R (k x n): the projector onto their span, Pi = Q^T Q with P R = [T; X] Q
// (an LQ factorisation by Householder reflections from the right, the rows pivoted by their
// largest remaining norm: P a permutation, T r x r lower triangular), when the rows left
// out have remaining norms at or below drop (they lie in the span of the others to
// rounding: their singular values are below rtol, Pi_f ignores them) and T is provably well
// conditioned (its smallest singular value above thr, by the Frobenius bound of its
// inverse; the rows' r largest are at least T's): every singular value that counts is then
// past the band and Pi_f is the orthogonal projector. False (R overwritten) if that is not
// proven (or, with rtol > 0, Pi_f whatever the conditioning: see nested_lq_projectors).
// work: 2 k n + 2 k^2 + 3 k + n doubles.
bool lq_projector(double* R, int k, int n, double thr, double drop, double* work, double* Pi, double rtol = 0.0,
                  double band = 0.0) {
  const int gend = k;  // one set: the nested factorisation of a chain of one
  char proven = 0;
  nested_lq_projectors(R, k, n, &gend, 1, thr, drop, work, Pi, &proven, rtol, band);
  return proven != 0;
}

void normalise_block(const double* J, double* Jn, int r0, int r1, int n, double zero_tol, double band, double* phi) {
  double s2[128];  // the rows' squared norms (a block of more rows computes them twice)
  const bool kept = r1 - r0 <= 128;
  double top2 = 0.0;
  for (int r = r0; r < r1; ++r) {
    const double x = dot(J + (size_t)r * n, J + (size_t)r * n, n);
    if (kept) s2[r - r0] = x;
    top2 = std::max(top2, x);
  }
  const double top = std::sqrt(top2);
  for (int r = r0; r < r1; ++r) {
    const double nr = std::sqrt(kept ? s2[r - r0] : dot(J + (size_t)r * n, J + (size_t)r * n, n));
    double* out = Jn + (size_t)r * n;
    if (top > 0.0 && nr > zero_tol * top) {
      for (int j = 0; j < n; ++j) out[j] = J[(size_t)r * n + j] / nr;
      if (phi) phi[r] = band > 0.0 ? fade(nr / top, zero_tol, band) : 1.0;
    } else {
      std::memset(out, 0, sizeof(double) * (size_t)n);
      if (phi) phi[r] = 0.0;
    }
  }
}

// The non-zero rows among rows[0..k) of Jn, copied into R; returns how many.
int gather_rows(const double* Jn, int n, const int* rows, int k, double* R) {
  int kk = 0;
  for (int i = 0; i < k; ++i) {
    const double* src = Jn + (size_t)rows[i] * n;
    if (dot(src, src, n) == 0.0) continue;
    std::memcpy(R + (size_t)kk * n, src, sizeof(double) * (size_t)n);
    ++kk;
  }
  return kk;
}

// Pi_f of rows[0..k) of Jn into Pi; R: work of 3 k n + 2 k^2 + 3 k + n doubles (k <= m), col/nrm:
// max(n, k) doubles. True when Pi = I was proven: the rows' n-th singular value is past the
// band, and so is any superset's (adding rows never lowers a singular value).
bool span_projector_impl(const double* Jn, int n, const int* rows, int k, double rtol, double band, double* R,
                         double* nrm, double* Pi) {
  int kk = gather_rows(Jn, n, rows, k, R);
  std::memset(Pi, 0, sizeof(double) * (size_t)n * n);
  if (kk == 0) return false;
  if (kk >= n) {  // as many rows as columns or more: reduce to n x n, maybe prove Pi = I
    kk = householder_rows(R, kk, n);
    if (well_conditioned(R, n, band > rtol ? band : rtol, nrm)) {
      for (int a = 0; a < n; ++a) Pi[(size_t)a * n + a] = 1.0;
      return true;
    }
  } else {  // fewer: a pivoted LQ factorisation, then (not provably far from dependent) sweeps on T
    lq_projector(R, kk, n, band > rtol ? band : rtol, 1e-3 * rtol, R + (size_t)kk * n, Pi, rtol, band);
    return false;
  }
  jacobi_rows(R, kk, n, nrm);
  for (int i = 0; i < kk; ++i) {
    const double* r = R + (size_t)i * n;
    const double s2 = dot(r, r, n);
    if (s2 <= 1e-28) continue;
    const double s = std::sqrt(s2);
    const double f = band_factor(s, rtol, band);
    if (f == 0.0) continue;
    const double w = f / s2;
    for (int a = 0; a < n; ++a) {
      const double ra = w * r[a];
      for (int b = 0; b < n; ++b) Pi[(size_t)a * n + b] += ra * r[b];
    }
  }
  return false;
}

// the weight of a row of relative length rho: 0 at or below lo, a C1 smoothstep up to 1 at band
double fade(double rho, double lo, double band) {
  if (rho >= band) return 1.0;
  if (rho <= lo) return 0.0;
  const double x = (rho - lo) / (band - lo);
  return x * x * (3.0 - 2.0 * x);
}

void set_identity(double* P, int n) {
  std::memset(P, 0, sizeof(double) * (size_t)n * n);
  for (int a = 0; a < n; ++a) P[(size_t)a * n + a] = 1.0;
}

}  // namespace

double band_factor(double s, double rtol, double band) {
  if (band <= rtol) return s > rtol ? 1.0 : 0.0;
  const double x = (s - rtol) / (band - rtol);
  if (x <= 0.0) return 0.0;
  if (x >= 1.0) return 1.0;
  return x * x * (3.0 - 2.0 * x);
}

ProjectorKernel::ProjectorKernel(const std::vector<int>& block_sizes, int n, double rtol, double zero_tol, double band)
    : n_(n), m_(0), nt_((int)block_sizes.size()), rtol_(rtol), zero_tol_(zero_tol), band_(band) {
  if (nt_ <= 0 || nt_ > 64) throw std::invalid_argument("the projector kernel handles 1 to 64 tasks");
  if (n <= 0) throw std::invalid_argument("the projector kernel needs n > 0 columns");
  block_start_.push_back(0);
  for (int s : block_sizes) {
    if (s <= 0) throw std::invalid_argument("block sizes must be positive");
    m_ += s;
    block_start_.push_back(m_);
  }
  const int kmax = std::max(m_, n_);
  Jn_.resize((size_t)m_ * n_);
  R_.resize((size_t)3 * kmax * n_ + 2 * (size_t)kmax * kmax + 3 * (size_t)kmax + n_);
  Pi_.resize((size_t)n_ * n_);
  phi_.resize(m_);
  wrow_.resize(m_);
  nrm_.resize((size_t)kmax + 1);
  rows_.resize(m_);
  order_.resize(nt_);
  owner_.resize((size_t)nt_ * nt_);
  masks_.resize((size_t)nt_ * nt_);
  full_.resize((size_t)nt_ * nt_);
  uniq_.resize((size_t)nt_ * nt_);
  chained_.resize((size_t)nt_ * nt_);
  chain_.resize((size_t)nt_ * nt_);
  gend_.resize((size_t)nt_ * nt_);
  proven_.resize((size_t)nt_ * nt_);
  chainP_.resize((size_t)(nt_ + 1) * n_ * n_);

  coefs_.resize((size_t)nt_ * nt_);
}

void ProjectorKernel::normalise(const double* J, double* Jn, double* phi) const {
  for (int b = 0; b < nt_; ++b)
    normalise_block(J, Jn, block_start_[b], block_start_[b + 1], n_, zero_tol_, band_, phi);
}

void ProjectorKernel::span_projector(const double* Jn, const int* rows, int k, double band, double* Pi) {
  span_projector_impl(Jn, n_, rows, k, rtol_, band, R_.data(), nrm_.data(), Pi);
}

void ProjectorKernel::stack_projectors(const double* J, const double* alpha, double* P) {
  const int n = n_, nt = nt_;
  normalise(J, Jn_.data(), phi_.data());
  for (int r = 0; r < m_; ++r)
    if (phi_[r] != 1.0 && phi_[r] != 0.0) {
      row_projectors(alpha, P);  // a row fading out near a singularity: per-row weights
      return;
    }
  int nent = 0;
  for (int i = 0; i < nt; ++i) {
    set_identity(P + (size_t)i * n * n, n);
    const double* row = alpha + (size_t)i * nt;
    int cnt = 0;
    for (int j = 0; j < nt; ++j)
      if (row[j] > 0.0) order_[cnt++] = j;
    for (int x = 1; x < cnt; ++x) {  // insertion sort by decreasing weight (nt is small)
      const int v = order_[x];
      int y = x - 1;
      while (y >= 0 && row[order_[y]] < row[v]) {
        order_[y + 1] = order_[y];
        --y;
      }
      order_[y + 1] = v;
    }
    unsigned long long mask = 0ULL;
    for (int x = 0; x < cnt; ++x) {
      mask |= 1ULL << order_[x];
      const double a_l = row[order_[x]];
      if (x + 1 < cnt && row[order_[x + 1]] == a_l) continue;  // same level: extend the set
      const double next = (x + 1 < cnt) ? row[order_[x + 1]] : 0.0;
      masks_[nent] = mask;
      coefs_[nent] = a_l - next;
      owner_[nent] = i;
      ++nent;
    }
  }
  if (nent == 0) return;
  // the distinct sets, by size; chains of nested ones (a strict hierarchy's sets are one
  // chain) share one factorisation (nested_lq_projectors), the sets it does not prove are
  // projected alone
  int nu = 0;
  for (int e = 0; e < nent; ++e) {
    bool seen = false;
    for (int x = 0; x < nu && !seen; ++x) seen = uniq_[x] == masks_[e];
    if (!seen) uniq_[nu++] = masks_[e];
  }
  std::sort(uniq_.begin(), uniq_.begin() + nu, [](unsigned long long a, unsigned long long b) {
    const size_t pa = std::bitset<64>(a).count(), pb = std::bitset<64>(b).count();
    return pa != pb ? pa < pb : a < b;
  });
  for (int x = 0; x < nu; ++x) {  // a set of n rows or more is left to the path below (and its
    int k = 0;                      // superset shortcut), which proves Pi = I at less cost
    for (int j = 0; j < nt; ++j)
      if (uniq_[x] & (1ULL << j)) k += block_start_[j + 1] - block_start_[j];
    chained_[x] = k >= n;
  }
  int nfull = 0;  // the sets proven to span everything (Pi = I), in full_[0..nfull)
  const double thr = band_ > rtol_ ? band_ : rtol_;
  for (int x = 0; x < nu; ++x) {
    if (chained_[x]) continue;
    int len = 0;
    unsigned long long last = 0ULL;
    for (int y = x; y < nu; ++y) {
      if (chained_[y] || (y > x && ((last & ~uniq_[y]) != 0ULL || last == uniq_[y]))) continue;
      chain_[len++] = y;
      chained_[y] = 1;
      last = uniq_[y];
    }
    if (len < 2) continue;  // a set alone: below
    int k = 0;
    unsigned long long have = 0ULL;
    for (int c = 0; c < len; ++c) {  // the rows each set adds, in turn (zero rows left out)
      const unsigned long long add = uniq_[chain_[c]] & ~have;
      for (int j = 0; j < nt; ++j)
        if (add & (1ULL << j))
          for (int r = block_start_[j]; r < block_start_[j + 1]; ++r) rows_[k++] = r;
      have |= add;
      gend_[c] = k;
    }
    int kk = 0;
    {  // the zero rows out, the group ends moved with them
      int g = 0, src = 0;
      for (int c = 0; c < len; ++c) {
        for (; src < gend_[c]; ++src) {
          const double* row = Jn_.data() + (size_t)rows_[src] * n;
          if (dot(row, row, n) == 0.0) continue;
          std::memcpy(R_.data() + (size_t)kk * n, row, sizeof(double) * (size_t)n);
          ++kk;
        }
        gend_[g++] = kk;
      }
    }
    double* work = R_.data() + (size_t)kk * n;
    nested_lq_projectors(R_.data(), kk, n, gend_.data(), len, thr, 1e-3 * rtol_, work, chainP_.data(), proven_.data(),
                         rtol_, band_);
    for (int c = 0; c < len; ++c) {  // the proven sets' projectors to their owners
      if (!proven_[c]) continue;
      const unsigned long long mk = uniq_[chain_[c]];
      const double* Pc = chainP_.data() + (size_t)c * n * n;
      if (proven_[c] == 2) full_[nfull++] = mk;
      for (int f = 0; f < nent; ++f) {
        if (masks_[f] != mk) continue;
        double* Pk = P + (size_t)owner_[f] * n * n;
        const double cf = coefs_[f];
        if (proven_[c] == 2) {
          for (int a = 0; a < n; ++a) Pk[(size_t)a * n + a] -= cf;
        } else {
          for (size_t q = 0; q < (size_t)n * n; ++q) Pk[q] -= cf * Pc[q];
        }
        masks_[f] = 0ULL;
      }
    }
  }
  double* Pi = Pi_.data();
  for (int e = 0; e < nent; ++e) {
    if (masks_[e] == 0ULL) continue;  // already projected with an equal set
    const unsigned long long mk = masks_[e];
    bool full = false;
    for (int f = 0; f < nfull && !full; ++f) full = (full_[f] & ~mk) == 0ULL;  // a superset of one
    if (full) {
      set_identity(Pi, n);
    } else {
      int k = 0;
      for (int j = 0; j < nt; ++j)
        if (mk & (1ULL << j))
          for (int r = block_start_[j]; r < block_start_[j + 1]; ++r) rows_[k++] = r;
      full = span_projector_impl(Jn_.data(), n, rows_.data(), k, rtol_, band_, R_.data(), nrm_.data(), Pi);
      if (full) full_[nfull++] = mk;
    }
    for (int f = e; f < nent; ++f) {
      if (masks_[f] != mk) continue;
      double* Pk = P + (size_t)owner_[f] * n * n;
      const double c = coefs_[f];
      if (full) {
        for (int a = 0; a < n; ++a) Pk[(size_t)a * n + a] -= c;
      } else {
        for (size_t q = 0; q < (size_t)n * n; ++q) Pk[q] -= c * Pi[q];
      }
      if (f != e) masks_[f] = 0ULL;
    }
    masks_[e] = 0ULL;
  }
}

// Every row r of block j carries the weight alpha[i][j] * phi[r]: P_i = I - sum_l (a_l -
// a_(l+1)) Pi_f(rows of weight >= a_l), the basis-free form over rows (no sets shared).
void ProjectorKernel::row_projectors(const double* alpha, double* P) {
  const int n = n_, nt = nt_, m = m_;
  std::vector<double>& w = wrow_;
  for (int i = 0; i < nt; ++i) {
    double* Pk = P + (size_t)i * n * n;
    set_identity(Pk, n);
    int cnt = 0;
    for (int b = 0; b < nt; ++b)
      for (int r = block_start_[b]; r < block_start_[b + 1]; ++r) {
        w[r] = alpha[(size_t)i * nt + b] * phi_[r];
        if (w[r] > 0.0) rows_[cnt++] = r;
      }
    for (int x = 1; x < cnt; ++x) {  // insertion sort by decreasing weight
      const int v = rows_[x];
      int y = x - 1;
      while (y >= 0 && w[rows_[y]] < w[v]) {
        rows_[y + 1] = rows_[y];
        --y;
      }
      rows_[y + 1] = v;
    }
    bool full = false;  // the sets grow: once one spans everything, so do the rest
    for (int x = 0; x < cnt; ++x) {
      const double a_l = w[rows_[x]];
      if (x + 1 < cnt && w[rows_[x + 1]] == a_l) continue;
      const double next = (x + 1 < cnt) ? w[rows_[x + 1]] : 0.0;
      if (!full)
        full = span_projector_impl(Jn_.data(), n, rows_.data(), x + 1, rtol_, band_, R_.data(), nrm_.data(), Pi_.data());
      const double c = a_l - next;
      if (full) {
        for (int a = 0; a < n; ++a) Pk[(size_t)a * n + a] -= c;
      } else {
        for (size_t q = 0; q < (size_t)n * n; ++q) Pk[q] -= c * Pi_[q];
      }
    }
  }
  (void)m;
}

void ProjectorKernel::block_nullspaces(const double* J, double* N) {
  for (int b = 0; b < nt_; ++b) block_nullspace(J, b, N + (size_t)b * n_ * n_);
}

void ProjectorKernel::block_nullspace(const double* J, int b, double* N) {
  const int n = n_;
  normalise_block(J, Jn_.data(), block_start_[b], block_start_[b + 1], n, zero_tol_, band_, nullptr);
  const int k = block_start_[b + 1] - block_start_[b];
  for (int i = 0; i < k; ++i) rows_[i] = block_start_[b] + i;
  double* Pi = Pi_.data();
  span_projector_impl(Jn_.data(), n, rows_.data(), k, rtol_, 0.0, R_.data(), nrm_.data(), Pi);
  for (size_t e = 0; e < (size_t)n * n; ++e) N[e] = -Pi[e];
  for (int a = 0; a < n; ++a) N[(size_t)a * n + a] += 1.0;
}

void ProjectorKernel::block_svd(const double* J, double* S, double* V) {
  for (int b = 0; b < nt_; ++b) block_svd(J, b, S, V);
}

void ProjectorKernel::block_svd(const double* J, int b, double* S, double* V) {
  const int n = n_;
  const int k = block_start_[b + 1] - block_start_[b];
  double* R = R_.data();  // k x n (R_ holds max(m, n) rows)
  std::memcpy(R, J + (size_t)block_start_[b] * n, sizeof(double) * (size_t)k * n);
  double bt = 0.0;  // scale to unit largest row so that the noise threshold is relative
  for (int i = 0; i < k; ++i) bt = std::max(bt, dot(R + (size_t)i * n, R + (size_t)i * n, n));
  const double sc = bt > 0.0 ? 1.0 / std::sqrt(bt) : 0.0;
  for (int i = 0; i < k * n; ++i) R[i] *= sc;
  jacobi_rows(R, k, n, nrm_.data());
  for (int i = 0; i < k; ++i) {
    const int r = block_start_[b] + i;
    const double s2 = dot(R + (size_t)i * n, R + (size_t)i * n, n);
    if (s2 <= 1e-28 || sc == 0.0) {
      S[r] = 0.0;
      std::memset(V + (size_t)r * n, 0, sizeof(double) * (size_t)n);
      continue;
    }
    const double s = std::sqrt(s2);
    S[r] = s / sc;
    for (int j = 0; j < n; ++j) V[(size_t)r * n + j] = R[(size_t)i * n + j] / s;
  }
}

void generalized_projector(const double* J, const double* w, int m, int n, double rtol, double zero_tol, double band,
                           double* P) {
  const size_t km = (size_t)std::max(m, n);
  std::vector<double> Jn((size_t)m * n), R(3 * km * n + 2 * km * km + 3 * km + n), Pi((size_t)n * n), nrm(km + 1);
  std::vector<int> rows(m);
  std::vector<double> levels, phi(m), wr(m);
  normalise_block(J, Jn.data(), 0, m, n, zero_tol, band, phi.data());
  set_identity(P, n);
  for (int r = 0; r < m; ++r) {
    wr[r] = w[r] * phi[r];
    if (wr[r] > 0.0) levels.push_back(wr[r]);
  }
  std::sort(levels.begin(), levels.end(), [](double a, double b) { return a > b; });
  levels.erase(std::unique(levels.begin(), levels.end()), levels.end());
  bool full = false;  // the level sets grow: once one spans everything, so do the rest
  for (size_t l = 0; l < levels.size(); ++l) {
    const double c = levels[l] - (l + 1 < levels.size() ? levels[l + 1] : 0.0);
    int k = 0;
    for (int r = 0; r < m; ++r)
      if (wr[r] >= levels[l]) rows[k++] = r;
    if (!full) full = span_projector_impl(Jn.data(), n, rows.data(), k, rtol, band, R.data(), nrm.data(), Pi.data());
    if (full) {
      for (int a = 0; a < n; ++a) P[(size_t)a * n + a] -= c;
    } else {
      for (size_t q = 0; q < (size_t)n * n; ++q) P[q] -= c * Pi[q];
    }
  }
}

}  // namespace gproj
