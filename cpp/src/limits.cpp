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
    if (lo[j] > hi[j]) lo[j] = hi[j] = 0.5 * (lo[j] + hi[j]);  // crossed: their midpoint (joint_limits.py)
  }
}

bool plausible(const double* q, const double* v, int n, bool floating, const Eigen::VectorXd& q_lo,
               const Eigen::VectorXd& q_hi, const Eigen::VectorXd& v_abs, double quat_tol, double base_p,
               double base_v) {
  if (q_lo.size() != n) return true;  // no bounds given
  int oq = 0, ov = 0;
  if (floating) {
    const double nq = std::sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]);
    if (!(std::fabs(nq - 1.0) <= quat_tol)) return false;
    for (int i = 0; i < 3; ++i)
      if (!(std::fabs(q[i]) <= base_p)) return false;
    for (int i = 0; i < 6; ++i)
      if (!(std::fabs(v[i]) <= base_v)) return false;
    oq = 7;
    ov = 6;
  }
  for (int j = 0; j < n; ++j) {
    const double x = q[oq + j];
    if (!(x >= q_lo[j] && x <= q_hi[j]) || !(std::fabs(v[ov + j]) <= v_abs[j])) return false;
  }
  return true;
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
