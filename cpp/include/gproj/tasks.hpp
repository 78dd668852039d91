// The tasks of a compiled cycle: their specification, gains, targets, and their terms at a
// state (error, rate, Jacobian, drift, PD law). The Python reference: gproj_qp/tasks/*.py
// (TaskTerms, the PD laws of gproj_qp/tasks/base.py) and gproj_qp/state.py.
//
// Units: task errors in task units (m, rad), frame quantities in LOCAL_WORLD_ALIGNED (origin
// at the frame, axes of the world), linear rows first.
#pragma once

#include <stdexcept>
#include <vector>

#include <Eigen/Core>
#include <pinocchio/multibody/fwd.hpp>

namespace gproj {

using Model = pinocchio::Model;
using Data = pinocchio::Data;
using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// The drift of frame f at (q, v): dJ_f v with J_f its LOCAL_WORLD_ALIGNED Jacobian, what
// getFrameJacobianTimeVariation times v gives (the classical linear acceleration of the
// frame's origin and its angular acceleration, in world axes, at ddq = 0), from what
// nonLinearEffects leaves (each joint's velocity data.v and its acceleration at ddq = 0
// with gravity's -g, data.a_gf) and the placements data.oMi and data.oMf[f]: no pass of
// computeJointJacobiansTimeVariation.
Eigen::Matrix<double, 6, 1> frame_drift(const Model& model, const Data& data, int f);

enum TaskType { kPosture = 0, kPosition = 1, kOrientation = 2, kPose = 3, kCom = 4 };

struct TaskSpec {
  int type = kPosture;
  int frame = -1;           // Pinocchio frame id (frame tasks)
  std::vector<int> rows;    // position, centre of mass: world axes kept (0, 1, 2); posture: joint velocity indices
  std::vector<int> q_rows;  // posture: the joints' configuration indices
  double weight = 1.0;      // scalar task weight of the QP formulations
};

class TaskSet {
 public:
  // Checks every specification against the model (std::invalid_argument).
  TaskSet(const Model& model, std::vector<TaskSpec> specs);

  int nt() const { return (int)specs_.size(); }
  int m() const { return row0_.back(); }
  const std::vector<TaskSpec>& specs() const { return specs_; }
  // Task i's scalar weight (> 0, finite: std::invalid_argument otherwise).
  void set_weight(int i, double w) {
    if (i < 0 || i >= (int)specs_.size()) throw std::out_of_range("task index out of range");
    if (!(w > 0.0) || !(w < 1e300)) throw std::invalid_argument("a task's weight must be finite and > 0");
    specs_[(size_t)i].weight = w;
  }
  const std::vector<int>& row0() const { return row0_; }  // nt + 1 row offsets
  const std::vector<int>& sizes() const { return sizes_; }
  const std::vector<int>& frames() const { return frames_; }  // the frames the tasks read
  bool has_com() const { return com_; }

  // Gains (dim x dim, row-major) and the wrench feed-forward (dim) of task i.
  void set_gains(int i, const double* kp, const double* kd, const double* kpa, const double* kda, const double* ff,
                 bool has_accel);
  // Target of task i: position, velocity, acceleration (dim for posture, 3 for the others).
  void set_target(int i, const double* p, const double* v, const double* a);
  // Target rotation of task i (3 x 3, row-major, frame to world).
  void set_rotation(int i, const double* R);
  // The size of each task's target (set_target's p, v, a).
  std::vector<int> target_sizes() const {
    std::vector<int> out;
    for (const Vec& t : tp_) out.push_back((int)t.size());
    return out;
  }

  // The terms at (q, v): data must hold the joint Jacobians and the placements of frames()
  // (and, with accel, nonLinearEffects' body velocities and accelerations at ddq = 0:
  // data.v, data.a_gf, from which the drifts come: frame_drift);
  // com_data is used for the centre of mass. W is the PD law: the wrench w = Kp e + Kd de + w_ff, or with accel the desired
  // task acceleration a* = xdd_d + Kp^a e + Kd^a de (drift then set). 0: ok; 1: a task has
  // no acceleration gains (accel); 2: a term is not finite.
  int compute(const Model& model, Data& data, Data& com_data, const Vec& q, const Vec& v, bool accel, Vec& E,
              Vec& dE, RowMat& J, Vec& drift, Vec& W);

 private:
  std::vector<TaskSpec> specs_;
  std::vector<int> row0_, sizes_, frames_;
  bool com_ = false;
  std::vector<Mat> kp_, kd_, kpa_, kda_;
  std::vector<Vec> ff_, tp_, tv_, ta_;
  std::vector<Eigen::Matrix3d> Rd_;
  std::vector<bool> has_accel_;
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> J6_;
  Vec ad_;
};

}  // namespace gproj
