// The generalized projector kernel (Liu, Hak, Padois, ICRA 2015, eq. 4), basis-free form.
//
// For task i, P_i = I - sum_l (a_l - a_(l+1)) Pi_f(S_l), where a_1 > a_2 > ... are the
// distinct positive weights alpha_ij of the task's row i, S_l the span of the (normalised)
// rows of every block j with alpha_ij >= a_l, and Pi_f(S) = V f(Sigma) V^T the spectral
// projector onto a span with f = 0 at or below rtol, a C1 smoothstep up to 1 at the band
// (or a step at rtol when band <= rtol). The same algorithm as gproj_qp/projector.py, which
// is its reference (tests hold the two equal).
//
// Row normalisation (units are mixed: rad, m): every row is a unit row, so that rank
// decisions are invariant to the scaling of any row; rows at or below zero_tol * top are
// zero, top being the longest row of their block. With band > 0 a row also fades out as it
// vanishes relative to its block (an axis a task loses at a singularity): its priority
// weight is multiplied by phi, a C1 smoothstep of its relative length rho from 0 at
// zero_tol to 1 at the band, so that it no longer counts fully until it is dropped (a
// torque jump at the singular configuration itself). Rows of relative length above the
// band (all of them away from singularities) keep their block's weights.
//
// All matrices are row-major doubles. Inputs are trusted: callers check shapes and ranges.
#pragma once

#include <cstddef>
#include <vector>

namespace gproj {

// Weight of a direction of normalised singular value s.
double band_factor(double s, double rtol, double band);

class ProjectorKernel {
 public:
  // block_sizes: rows of each task (nt blocks), n: columns.
  ProjectorKernel(const std::vector<int>& block_sizes, int n, double rtol, double zero_tol, double band);

  int n() const { return n_; }
  int m() const { return m_; }
  int nt() const { return nt_; }
  const std::vector<int>& block_start() const { return block_start_; }
  double rtol() const { return rtol_; }
  double zero_tol() const { return zero_tol_; }
  double band() const { return band_; }

  // Every task's projector: J (m x n), alpha (nt x nt, alpha[i][j] the priority of j
  // w.r.t. i), P (nt x n x n, written). Equal cumulative sets are projected once.
  void stack_projectors(const double* J, const double* alpha, double* P);

  // N_j = I - Pi(rows of block j), hard rank decision at rtol (no band): nt x n x n.
  void block_nullspaces(const double* J, double* N);
  // N_b (n x n) of block b alone.
  void block_nullspace(const double* J, int b, double* N);

  // Singular values S (m) and unit right singular vectors V (m x n) of each block's rows,
  // in task units (not normalised); a dependent row gets S = 0 and a zero vector.
  void block_svd(const double* J, double* S, double* V);
  // The same for block b alone (its rows of S and V).
  void block_svd(const double* J, int b, double* S, double* V);

  // Unit rows (see the header comment): Jn (m x n), and each row's fade phi (m) if given.
  void normalise(const double* J, double* Jn, double* phi) const;

  // Pi_f of the listed rows of Jn (k rows), written into Pi (n x n).
  void span_projector(const double* Jn, const int* rows, int k, double band, double* Pi);

 private:
  int n_, m_, nt_;
  double rtol_, zero_tol_, band_;
  std::vector<int> block_start_;
  void row_projectors(const double* alpha, double* P);
  std::vector<double> Jn_, R_, Pi_, nrm_, phi_, wrow_;
  std::vector<int> rows_, order_, owner_;
  std::vector<unsigned long long> masks_, full_, uniq_;
  std::vector<char> chained_, proven_;
  std::vector<int> chain_, gend_;
  std::vector<double> chainP_;
  std::vector<double> coefs_;
};

// One task's projector from an augmented Jacobian J (m x n) with per-row weights w (m):
// the rows form one normalisation block. P (n x n) is written.
void generalized_projector(const double* J, const double* w, int m, int n, double rtol, double zero_tol, double band,
                           double* P);

}  // namespace gproj
