// Joint bounds and priority factors: see limits.hpp.
#include "gproj/limits.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace gproj {

// gproj_qp/controllers/joint_limits.py: JointLimitBounds.acceleration_bounds (signed form)
void joint_bounds(const JointBoundSpec& o, const double* q, const double* v, int n, Eigen::VectorXd& lo,
                  Eigen::VectorXd& hi) {
  for (int j = 0; j < n; ++j) {
    const double a = o.a_max[j], adt = a * o.dt, adt2 = adt * adt, two_a = 2.0 * a;
    for (int side = 0; side < 2; ++side) {
      const double sg = side ? 1.0 : -1.0;
      const double sdq = sg * v[j];
      double b = std::numeric_limits<double>::infinity();
      const double L = side ? o.q_max[j] : o.q_min[j];
      if (o.position && std::isfinite(L)) {
        const double D = sg * (L - q[j]);
        b = (std::sqrt(adt2 + two_a * (D > 0.0 ? D : 0.0)) - adt - sdq) / o.dt;
        if (o.damped) {
          double bd = o.w * o.w * D - 2.0 * o.w * sdq;
          if (bd < -a) bd = -a;
          if (bd < b) b = bd;
        }
      }
      if (o.velocity) {
        const double bv = (o.v_max[j] - sdq) / o.tau_v;
        if (bv < b) b = bv;
      }
      if (side)
        hi[j] = b;
      else
        lo[j] = -b;
    }
  }
}

void priority_factors(const double* alpha, int nt, double ratio, Eigen::VectorXd& factors) {
  // r (each task's rank: how much the others yield to it less how much it yields) in
  // factors, then the exponents in place (no allocation: this runs every cycle)
  factors.setZero();
  for (int i = 0; i < nt; ++i)
    for (int j = 0; j < nt; ++j) {
      if (i == j) continue;
      factors[j] += alpha[i * nt + j];
      factors[i] -= alpha[i * nt + j];
    }
  const double rmax = factors.maxCoeff();
  for (int i = 0; i < nt; ++i) factors[i] = std::clamp((factors[i] - rmax) / 2.0, -4.0, 0.0);
  const double emin = factors.minCoeff();
  for (int i = 0; i < nt; ++i) factors[i] = std::pow(ratio, factors[i] - emin);
}

}  // namespace gproj
