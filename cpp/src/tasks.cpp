// The tasks' terms and PD laws: see tasks.hpp. Every formula mirrors the Python reference
// named in the comments.
#include "gproj/util.hpp"
#include "gproj/tasks.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/spatial.hpp>

namespace gproj {

TaskSet::TaskSet(const Model& model, std::vector<TaskSpec> specs) : specs_(std::move(specs)) {
  if (specs_.empty()) throw std::invalid_argument("a controller needs at least one task");
  row0_.push_back(0);
  const int n = model.nv;
  for (const TaskSpec& t : specs_) {
    int d = 0;
    switch (t.type) {
      case kPosture:
        d = (int)t.rows.size();
        if ((int)t.q_rows.size() != d) throw std::invalid_argument("posture task: rows and q_rows differ in size");
        for (int r : t.rows)
          if (r < 0 || r >= model.nv) throw std::invalid_argument("posture task: joint index out of range");
        for (int r : t.q_rows)
          if (r < 0 || r >= model.nq) throw std::invalid_argument("posture task: configuration index out of range");
        break;
      case kPosition:
      case kCom:
        d = (int)t.rows.size();
        for (int r : t.rows)
          if (r < 0 || r > 2) throw std::invalid_argument("position task: axes must be among 0, 1, 2");
        break;
      case kOrientation:
        d = 3;
        break;
      case kPose:
        d = 6;
        break;
      default:
        throw std::invalid_argument("unknown task type");
    }
    const bool framed = t.type == kPosition || t.type == kOrientation || t.type == kPose;
    if (framed && (t.frame < 0 || t.frame >= (int)model.nframes))
      throw std::invalid_argument("frame task: frame id out of range");
    if (framed && std::find(frames_.begin(), frames_.end(), t.frame) == frames_.end()) frames_.push_back(t.frame);
    if (t.type == kCom) com_ = true;
    if (d <= 0) throw std::invalid_argument("a task needs at least one row");
    sizes_.push_back(d);
    row0_.push_back(row0_.back() + d);
    kp_.push_back(Mat::Identity(d, d));
    kd_.push_back(Mat::Zero(d, d));
    kpa_.push_back(Mat::Zero(d, d));
    kda_.push_back(Mat::Zero(d, d));
    has_accel_.push_back(false);
    ff_.push_back(Vec::Zero(d));
    const int td = t.type == kPosture ? d : 3;
    tp_.push_back(Vec::Zero(td));
    tv_.push_back(Vec::Zero(td));
    ta_.push_back(Vec::Zero(td));
    Rd_.push_back(Eigen::Matrix3d::Identity());
    J6_.push_back(Eigen::Matrix<double, 6, Eigen::Dynamic>::Zero(6, n));
  }
  ad_ = Vec::Zero(*std::max_element(sizes_.begin(), sizes_.end()));
}

void TaskSet::set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda,
                        const double* ff, bool has_accel) {
  const int d = sizes_[i];
  kp_[i] = Eigen::Map<const RowMat>(kp, d, d);
  kd_[i] = Eigen::Map<const RowMat>(kd, d, d);
  has_accel_[i] = has_accel;
  if (has_accel) {
    kpa_[i] = Eigen::Map<const RowMat>(kpa, d, d);
    kda_[i] = Eigen::Map<const RowMat>(kda, d, d);
  }
  ff_[i] = Eigen::Map<const Vec>(ff, d);
}

void TaskSet::set_target(int i, const double* p, const double* v, const double* a) {
  const int k = (int)tp_[i].size();
  tp_[i] = Eigen::Map<const Vec>(p, k);
  tv_[i] = Eigen::Map<const Vec>(v, k);
  ta_[i] = Eigen::Map<const Vec>(a, k);
}

void TaskSet::set_rotation(int i, const double* R) {
  Rd_[i] = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R);
}

Eigen::Matrix<double, 6, 1> frame_drift(const Model& model, const Data& data, int f) {
  const pinocchio::Frame& fr = model.frames[(size_t)f];
  const auto j = fr.parentJoint;
  // the joint's acceleration at ddq = 0 without gravity: a_gf less -g in its own axes
  pinocchio::Motion a = data.a_gf[j];
  a.linear() += data.oMi[j].rotation().transpose() * model.gravity.linear();
  const pinocchio::Motion vf = fr.placement.actInv(data.v[j]);
  const pinocchio::Motion af = fr.placement.actInv(a);
  const Eigen::Matrix3d& R = data.oMf[(size_t)f].rotation();
  Eigen::Matrix<double, 6, 1> out;
  out.head<3>().noalias() = R * (af.linear() + vf.angular().cross(vf.linear()));
  out.tail<3>().noalias() = R * af.angular();
  return out;
}

// gproj_qp/tasks/*.py: e = desired - actual, de its rate, J (LOCAL_WORLD_ALIGNED), drift.
int TaskSet::compute(const Model& model, Data& data, Data& com_data, const Vec& q, const Vec& v, bool accel, Vec& E,
                     Vec& dE, RowMat& J, Vec& drift, Vec& W) {
  const int n = model.nv;
  bool com_done = false;
  Eigen::Vector3d com, com_v, com_a;
  for (int i = 0; i < nt(); ++i) {
    const TaskSpec& t = specs_[i];
    const int r0 = row0_[i], d = sizes_[i];
    auto e = E.segment(r0, d);
    auto de = dE.segment(r0, d);
    auto dr = drift.segment(r0, d);
    auto ad = ad_.head(d);
    if (t.type == kPosture) {
      for (int k = 0; k < d; ++k) {
        e[k] = tp_[i][k] - q[t.q_rows[k]];
        de[k] = tv_[i][k] - v[t.rows[k]];
        J.row(r0 + k).setZero();
        J(r0 + k, t.rows[k]) = 1.0;
      }
      dr.setZero();
      ad = ta_[i];
    } else if (t.type == kCom) {
      // gproj_qp/state.py: com (jacobianCenterOfMass) and com_drift (centerOfMass at ddq = 0)
      if (!com_done) {
        if (accel) {
          // the model's passes already made hold the placements and, from nonLinearEffects,
          // every body's velocity and acceleration at ddq = 0 (gravity's -g included): the
          // Jacobian's pass reads the placements, the drift is the bodies' mass-weighted
          // classical accelerations, -g taken out (centerOfMass(q, v, 0)'s acom, one pass fewer)
          for (int j = 1; j < model.njoints; ++j) com_data.oMi[(size_t)j] = data.oMi[(size_t)j];
          pinocchio::jacobianCenterOfMass(model, com_data, false);
          Eigen::Vector3d acc = Eigen::Vector3d::Zero();
          double mass = 0.0;
          for (int j = 1; j < model.njoints; ++j) {
            const pinocchio::Inertia& Y = model.inertias[(size_t)j];
            const pinocchio::Motion& vj = data.v[(size_t)j];
            const pinocchio::Motion& aj = data.a_gf[(size_t)j];
            const Eigen::Vector3d vp = vj.linear() + vj.angular().cross(Y.lever());
            const Eigen::Vector3d ap = aj.linear() + aj.angular().cross(Y.lever()) + vj.angular().cross(vp);
            acc.noalias() += Y.mass() * (data.oMi[(size_t)j].rotation() * ap);
            mass += Y.mass();
          }
          com_a = acc / mass + model.gravity.linear();
        } else {
          pinocchio::jacobianCenterOfMass(model, com_data, pin_arg(q), false);
        }
        com = com_data.com[0];
        com_v.noalias() = com_data.Jcom * v;
        com_done = true;
      }
      for (int k = 0; k < d; ++k) {
        const int a = t.rows[k];
        e[k] = tp_[i][a] - com[a];
        de[k] = tv_[i][a] - com_v[a];
        J.row(r0 + k) = com_data.Jcom.row(a);
        dr[k] = accel ? com_a[a] : 0.0;
        ad[k] = ta_[i][a];
      }
    } else {
      auto& J6 = J6_[i];
      J6.setZero();
      pinocchio::getFrameJacobian(model, data, (pinocchio::FrameIndex)t.frame, pinocchio::LOCAL_WORLD_ALIGNED, J6);
      Eigen::Matrix<double, 6, 1> a6 = Eigen::Matrix<double, 6, 1>::Zero();
      if (accel) a6 = frame_drift(model, data, t.frame);
      const pinocchio::SE3& oMf = data.oMf[(size_t)t.frame];
      if (t.type == kPosition) {
        const Eigen::Vector3d p = oMf.translation();
        Eigen::Vector3d vel;
        vel.noalias() = J6.topRows(3) * v;
        for (int k = 0; k < d; ++k) {
          const int a = t.rows[k];
          e[k] = tp_[i][a] - p[a];
          de[k] = tv_[i][a] - vel[a];
          J.row(r0 + k) = J6.row(a);
          dr[k] = a6[a];
          ad[k] = ta_[i][a];
        }
      } else {
        Eigen::Vector3d w;
        w.noalias() = J6.bottomRows(3) * v;
        const Eigen::Vector3d eo = pinocchio::log3(Eigen::Matrix3d(Rd_[i] * oMf.rotation().transpose()));
        if (t.type == kOrientation) {
          e = eo;
          de = -w;
          J.block(r0, 0, 3, n) = J6.bottomRows(3);
          dr = a6.tail<3>();
          ad.setZero();
        } else {
          const Eigen::Vector3d p = oMf.translation();
          Eigen::Vector3d vel;
          vel.noalias() = J6.topRows(3) * v;
          e.head<3>() = tp_[i] - p;
          e.tail<3>() = eo;
          de.head<3>() = tv_[i] - vel;
          de.tail<3>() = -w;
          J.block(r0, 0, 6, n) = J6;
          dr = a6;
          ad.head<3>() = ta_[i];
          ad.tail<3>().setZero();
        }
      }
    }
    // PD laws (gproj_qp/tasks/base.py): w = Kp e + Kd de + w_ff; a* = xdd_d + Kp^a e + Kd^a de
    auto w = W.segment(r0, d);
    if (accel) {
      if (!has_accel_[i]) return 1;
      w = ad;
      w.noalias() += kpa_[i] * e;
      w.noalias() += kda_[i] * de;
    } else {
      w.noalias() = kp_[i] * e;
      w.noalias() += kd_[i] * de;
      w += ff_[i];
    }
  }
  const int m = this->m();
  const bool ok = all_finite(E.data(), m) && all_finite(dE.data(), m) && all_finite(W.data(), m) &&
                  all_finite(J.data(), (Eigen::Index)m * n) && (!accel || all_finite(drift.data(), m));
  return ok ? 0 : 2;
}

}  // namespace gproj
