// Model terms the compiled cycles take from what Pinocchio's world-convention CRBA leaves
// (internal). Pinocchio's own algorithms are the reference; tests hold the two equal.
#pragma once

#include <vector>

#include <Eigen/Core>

#include "gproj/tasks.hpp"

namespace gproj {

// h(q, v) = C(q, v) v + g(q) into data.nle, with what nonLinearEffects also leaves (each
// joint's velocity data.v, its acceleration at ddq = 0 with gravity's -g data.a_gf, its
// body's force data.f), all in the joints' local frames: the recursive Newton-Euler passes
// of nonLinearEffects, reading the joint placements data.liMi that crba (either convention)
// has just computed at the same q instead of computing every joint's transform again (its
// sines and cosines, one SE3 product per joint).
//
// That needs each joint's motion subspace S constant in its own frame and its bias c zero:
// revolute (bounded or not), prismatic and helical joints (aligned with an axis or not),
// translation, free-flyer and spherical joints. A model with any other joint (a mimic, a
// composite, a universal, a spherical ZYX, a planar one) is served by
// pinocchio::nonLinearEffects itself.
class BiasTerms {
 public:
  explicit BiasTerms(const Model& model);
  // true: the passes above; false: pinocchio::nonLinearEffects (see the class comment)
  bool fast() const { return fast_; }
  // After crba(model, data, q): data.nle, data.v, data.a_gf, data.f at (q, v).
  void compute(const Model& model, Data& data, const Eigen::VectorXd& q, const Eigen::VectorXd& v) const;

 private:
  bool fast_ = false;
  // per joint (index j, 0 the universe): its motion subspace in its own frame, 6 x nv_j,
  // linear rows first
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> S_;
};

// h(q, v) as the cycles compute it: crba (world convention), then BiasTerms; *fast: which
// path BiasTerms took (for tests).
Eigen::VectorXd nonlinear_effects_after_crba(const Model& model, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
                                             bool* fast);

}  // namespace gproj
