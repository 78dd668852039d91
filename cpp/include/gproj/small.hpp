// Dense kernels for the small matrices of a fixed-base cycle (internal). Eigen evaluates a
// product of dynamic-size matrices through its blocked GEMM (packing both operands) once
// rows + cols + depth reach 20, and a triangular solve through its blocked TRSM: for the
// 7 x 7 to 13-column operands of an arm's cycle both cost several times their flops. These
// evaluate coefficient by coefficient up to kSmall rows, and hand larger sizes to Eigen.
#pragma once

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

}  // namespace gproj
