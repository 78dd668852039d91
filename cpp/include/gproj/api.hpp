// gproj_qp's C++ API: what a C++ program (a real-time thread, a ros2_control plugin) needs to
// build and run the controllers of the Python package without Python.
//
//   #include <gproj/api.hpp>
//
//   auto model = gproj::load_model("lwr4.xml");                  // MJCF or URDF (Pinocchio)
//   std::vector<gproj::TaskSpec> tasks = {gproj::posture_task(*model),
//                                         gproj::position_task(*model, "ee"),
//                                         gproj::position_task(*model, "elbow")};
//   gproj::Options o = gproj::qp_options(*model, gproj::kWrench, tau_limit, damping, 1e-3);
//   gproj::Controller ctrl(model, tasks, o);
//   ctrl.set_gains(0, gproj::diagonal(7, 5.0), gproj::diagonal(7, 0.01));  // N m/rad, N m s/rad
//   ...
//   ctrl.timeline.set_priority(gproj::priority_matrix({"posture", "ee", "elbow"},
//                                                    "posture > ee > elbow").data());
//   int code = ctrl.step_at(q, v, t);  // q [rad], v [rad/s], t [s]; ctrl.tau [N m]
//
// or, configured and checked in Python (gproj_qp.export_controller), loaded in C++:
//
//   auto loaded = gproj::load_controller("paper.gpc");
//   gproj::Controller& ctrl = *loaded.fixed;
//
// Real time: a controller allocates when it is built; its cycles (Controller::step_at,
// WholeBody::step_at) allocate nothing, limited or failed ones included (their status and
// message are written into strings reserved at construction). cpp/examples' test_api and
// replay --no-alloc count every allocation of the process; a whole-body controller with
// more than six contacts makes each set of loaded contacts' solver the first time it occurs.
// set_target, set_rotation and set_weight copy into the controller's buffers (no allocation:
// a trajectory streamed from the real-time thread); set_gains and the timeline's setters
// allocate, call them outside it. The setters that take pointers (set_target, set_rotation,
// the pointer set_gains, Timeline::set_priority, add_transition) read as many values as the
// task or the stack has and check neither the arrays' sizes nor the task index: pass arrays
// of task_dim(i) (3 x 3, nt x nt) values; set_gains' vector form checks its sizes.
// Units: q [rad or m], v [rad/s or m/s], torques [N m or N], t [s], task errors in task units.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include "gproj/controller.hpp"
#include "gproj/timeline.hpp"
#include "gproj/wholebody.hpp"

namespace gproj {

// A robot model from a URDF (.urdf) or an MJCF (.xml) file, by its extension, through
// Pinocchio's parsers; floating: a free-flyer root (a floating-base robot). Throws
// std::invalid_argument saying what was wrong.
std::shared_ptr<Model> load_model(const std::string& path, bool floating = false);

// Tasks on a model (frames by name: std::invalid_argument when there is none).
TaskSpec posture_task(const Model& model);  // every joint after the root
TaskSpec position_task(const Model& model, const std::string& frame, const std::vector<int>& axes = {0, 1, 2});
TaskSpec orientation_task(const Model& model, const std::string& frame);
TaskSpec pose_task(const Model& model, const std::string& frame);

// A d x d diagonal gain, row-major (set_gains takes row-major d x d gains).
std::vector<double> diagonal(int d, double value);

// The priority matrix of the tasks `names` from a specification (gproj_qp.PriorityMatrix's):
// chains "a > b > c" are strict ladders (every pair of the chain), several chains separated by
// ',' or ';' form a network, pairs in no chain are free. nt x nt, row-major; alpha[i * nt + j]
// is the priority of task j with respect to task i (1: j strictly above i). Throws
// std::invalid_argument for an unknown name or a strict cycle.
std::vector<double> priority_matrix(const std::vector<std::string>& names, const std::string& spec);

// Options of a fixed-base controller: mode (kAnalytical, kWrench, kDynamics), the torque
// limits [N m] (nv; empty: the model's effortLimit) and the joints' viscous damping [N m s/rad]
// (nv; empty: zero), the control period [s]; the joint bounds from the model's position and
// velocity limits with QPController's defaults (20 ms velocity time constant, 50 ms critically
// damped approach, a deceleration of min(10, tau_limit / (4 M_jj(q_neutral))) rad/s^2), a
// budget of 0.5 ms.
Options qp_options(const Model& model, int mode, Vec tau_limit = Vec(), Vec damping = Vec(), double control_dt = 1e-3);

// A controller written by the Python package (gproj_qp.export_controller: its model, tasks,
// gains, targets, schedules and options, exactly as its compiled cycle holds them), primed as
// the Python controller is when it is built: its cycles give the Python API's torques, bit for
// bit, on the same states from the same first cycle. One of fixed / floating is set. A file
// that is not one (truncated, a count that does not match its values, NaN, a value out of its
// range, an unknown keyword or option) throws std::invalid_argument naming the file, the line
// and what was wrong; a declared size is checked against the file before it is allocated.
struct LoadedController {
  std::unique_ptr<Controller> fixed;
  std::unique_ptr<WholeBody> floating;
  std::vector<std::string> task_names, joint_names;
  std::string scenario;  // the name the file was written under (may be empty)
};
LoadedController load_controller(const std::string& path);

}  // namespace gproj
