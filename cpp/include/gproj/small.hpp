// Dense kernels for the small matrices of a fixed-base cycle (internal). Eigen evaluates a
// product of dynamic-size matrices through its blocked GEMM (packing both operands) once
// rows + cols + depth reach 20, and a triangular solve through its blocked TRSM: for the
// 7 x 7 to 13-column operands of an arm's cycle both cost several times their flops. These
// evaluate coefficient by coefficient up to kSmall rows, and hand larger sizes to Eigen.
#pragma once

#include <cmath>

#include <Eigen/Cholesky>
#include <Eigen/Core>

namespace gproj {

// up to this many rows (a robot's joints), the coefficient-based kernels below
constexpr int kSmall = 16;

// dst = a * b, dst not aliased with a or b
template <typename Dst, typename A, typename B>
inline void small_product(Dst&& dst, const A& a, const B& b) {
  if (a.rows() <= kSmall && a.cols() <= kSmall)
    dst = a.lazyProduct(b);
  else
    dst.noalias() = a * b;
}

// X <- L^-1 X (trans false) or L^-T X (trans true), with L the lower triangle of llt_matrix
// (Eigen::LLT::matrixLLT()), X column-major with L's rows (a matrix or a block of its columns)
template <typename X_t>
inline void small_lower_solve(const Eigen::MatrixXd& llt_matrix, X_t&& X, bool trans) {
  const int n = (int)llt_matrix.rows(), c = (int)X.cols();
  if (n > kSmall) {
    const auto L = llt_matrix.triangularView<Eigen::Lower>();
    if (trans)
      L.transpose().solveInPlace(X);
    else
      L.solveInPlace(X);
    return;
  }
  // row by row, every column of X at once: the columns' updates are independent (a
  // column at a time, each row waits for the one before it: latency-bound, 2x Eigen's time)
  const double* l = llt_matrix.data();  // column-major: L(i, k) = l[i + k n]
  double* x = X.data();                 // X(i, j) = x[i + j ld]
  const Eigen::Index ld = X.outerStride();
  if (!trans) {
    for (int i = 0; i < n; ++i) {
      for (int k = 0; k < i; ++k) {
        const double lik = l[i + k * n];
        for (int j = 0; j < c; ++j) x[i + j * ld] -= lik * x[k + j * ld];
      }
      const double inv = 1.0 / l[i + i * n];
      for (int j = 0; j < c; ++j) x[i + j * ld] *= inv;
    }
  } else {
    for (int i = n - 1; i >= 0; --i) {  // L^T(i, k) = L(k, i), k > i
      for (int k = i + 1; k < n; ++k) {
        const double lki = l[k + i * n];
        for (int j = 0; j < c; ++j) x[i + j * ld] -= lki * x[k + j * ld];
      }
      const double inv = 1.0 / l[i + i * n];
      for (int j = 0; j < c; ++j) x[i + j * ld] *= inv;
    }
  }
}

// The Cholesky factor A = L L^T of a symmetric positive definite matrix: its own
// column-by-column factorisation up to kSmall rows (Eigen's LLT evaluates each column's
// update through block expressions: several times the flops of a 7 x 7), Eigen's beyond.
class SmallLLT {
 public:
  SmallLLT() = default;
  // sized for n x n matrices (no allocation when they are factored)
  explicit SmallLLT(int n) : big_(n > kSmall), L_(Eigen::MatrixXd::Zero(n, n)), llt_(n) {}
  // false when A is not (numerically) positive definite or not finite
  bool compute(const Eigen::MatrixXd& A) {
    const int n = (int)A.rows();
    big_ = n > kSmall;
    if (big_) {
      llt_.compute(A);
      return llt_.info() == Eigen::Success && std::isfinite(llt_.matrixLLT().diagonal().sum());
    }
    L_ = A;  // the lower triangle is overwritten with L (no allocation at a constant size)
    double* a = L_.data();  // column-major: A(i, j) = a[i + j n]
    for (int j = 0; j < n; ++j) {
      double d = a[j + j * n];
      for (int k = 0; k < j; ++k) d -= a[j + k * n] * a[j + k * n];
      if (!(d > 0.0) || !std::isfinite(d)) return false;
      d = std::sqrt(d);
      a[j + j * n] = d;
      const double inv = 1.0 / d;
      for (int k = 0; k < j; ++k) {
        const double ljk = a[j + k * n];
        for (int i = j + 1; i < n; ++i) a[i + j * n] -= a[i + k * n] * ljk;
      }
      for (int i = j + 1; i < n; ++i) a[i + j * n] *= inv;
    }
    return true;
  }
  // L in the lower triangle (the strict upper one is not L^T)
  const Eigen::MatrixXd& factor() const { return big_ ? llt_.matrixLLT() : L_; }
  // x <- A^-1 x
  void solve_in_place(Eigen::Ref<Eigen::VectorXd> x) const {
    Eigen::Map<Eigen::MatrixXd> X(x.data(), x.size(), 1);
    small_lower_solve(factor(), X, false);
    small_lower_solve(factor(), X, true);
  }

 private:
  bool big_ = false;
  Eigen::MatrixXd L_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
};

}  // namespace gproj
