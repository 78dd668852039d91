#include "gproj/util.hpp"
#include "gproj/model_terms.hpp"

#include <string>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>

namespace gproj {

namespace {

// the joint types whose motion subspace is constant in their own frame and whose bias
// c(q, v) is zero (their Bias_t is MotionZeroTpl in Pinocchio 4.1): revolute (bounded or
// not, aligned or not), prismatic, helical, translation, free-flyer, spherical
// (quaternion). Not: spherical ZYX, universal, planar, ellipsoid, composite, mimic.
bool constant_subspace(const std::string& name) {
  static const char* kinds[] = {"JointModelRX",
                                "JointModelRY",
                                "JointModelRZ",
                                "JointModelRevoluteUnaligned",
                                "JointModelPX",
                                "JointModelPY",
                                "JointModelPZ",
                                "JointModelPrismaticUnaligned",
                                "JointModelRUBX",
                                "JointModelRUBY",
                                "JointModelRUBZ",
                                "JointModelRevoluteUnboundedUnaligned",
                                "JointModelHX",
                                "JointModelHY",
                                "JointModelHZ",
                                "JointModelHelicalUnaligned",
                                "JointModelTranslation",
                                "JointModelFreeFlyer",
                                "JointModelSpherical"};
  for (const char* k : kinds)
    if (name == k) return true;
  return false;
}

}  // namespace

BiasTerms::BiasTerms(const Model& model) : S_((size_t)model.njoints) {
  fast_ = true;
  for (int j = 1; j < model.njoints; ++j)
    if (!constant_subspace(model.joints[(size_t)j].shortname())) fast_ = false;
  if (!fast_) return;
  // each joint's S, read once at the neutral configuration (constant for these types)
  Data data(model);
  const Eigen::VectorXd q0 = pinocchio::neutral(model);
  pinocchio::forwardKinematics(model, data, pin_arg(q0));
  for (int j = 1; j < model.njoints; ++j) S_[(size_t)j] = data.joints[(size_t)j].S().matrix();
}

void BiasTerms::compute(const Model& model, Data& data, const Eigen::VectorXd& q, const Eigen::VectorXd& v) const {
  if (!fast_) {
    pinocchio::nonLinearEffects(model, data, pin_arg(q), pin_arg(v));
    return;
  }
  using Motion = pinocchio::Motion;
  using Force = pinocchio::Force;
  const int nj = model.njoints;
  data.v[0].setZero();
  data.a_gf[0] = -model.gravity;
  for (int j = 1; j < nj; ++j) {
    const auto p = model.parents[(size_t)j];
    const pinocchio::SE3& liMi = data.liMi[(size_t)j];
    const auto& S = S_[(size_t)j];
    const int iv = model.idx_vs[(size_t)j], nvj = model.nvs[(size_t)j];
    Motion vJ;
    if (nvj == 1)
      vJ = Motion(Motion::Vector6(S.col(0) * v[iv]));
    else
      vJ = Motion(Motion::Vector6(S * v.segment(iv, nvj)));
    Motion& vj = data.v[(size_t)j];
    vj = vJ;
    if (p > 0) vj += liMi.actInv(data.v[p]);
    Motion& aj = data.a_gf[(size_t)j];
    aj = vj ^ vJ;
    aj += liMi.actInv(data.a_gf[p]);
    const pinocchio::Inertia& Y = model.inertias[(size_t)j];
    data.f[(size_t)j] = Y * aj + Y.vxiv(vj);
  }
  for (int j = nj - 1; j > 0; --j) {
    const auto p = model.parents[(size_t)j];
    const auto& S = S_[(size_t)j];
    const int iv = model.idx_vs[(size_t)j], nvj = model.nvs[(size_t)j];
    const Force& f = data.f[(size_t)j];
    if (nvj == 1)
      data.nle[iv] = S.col(0).dot(f.toVector());
    else
      data.nle.segment(iv, nvj).noalias() = S.transpose() * f.toVector();
    if (p > 0) data.f[p] += data.liMi[(size_t)j].act(f);
  }
}

Eigen::VectorXd nonlinear_effects_after_crba(const Model& model, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
                                             bool* fast) {
  Data data(model);
  const BiasTerms terms(model);
  pinocchio::crba(model, data, pin_arg(q), pinocchio::Convention::WORLD);
  terms.compute(model, data, q, v);
  if (fast) *fast = terms.fast();
  return data.nle;
}

}  // namespace gproj
