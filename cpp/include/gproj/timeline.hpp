// What a compiled cycle samples at its time t before it runs: the priority matrix alpha(t)
// (eq. 7 transitions), the contacts' activations s(t) and which of them are being engaged,
// and the tasks' targets that follow a known trajectory (minimum-jerk moves, waypoints, the
// lemniscate). Each mirrors its Python reference operation for operation, so both give the
// same numbers: gproj_qp/transitions.py (PrioritySchedule._evaluate, transition_profile),
// gproj_qp/contacts.py (ContactSchedule.value), gproj_qp/trajectories.py (sample), and
// gproj_qp/controllers/wholebody.py (_engaging). Python hands the schedules over when they
// change (gproj_qp/controllers/compiled.py); a target of another kind of trajectory is sampled
// in Python and set with set_target.
//
// Units: t [s]; targets in the task's units (m, m/s, m/s^2; rad, rad/s, rad/s^2).
#pragma once

#include <stdexcept>
#include <vector>

namespace gproj {

// Eq. 7: 0 for t <= t1, 1 for t >= t2, 0.5 - 0.5 cos(pi (t - t1) / (t2 - t1)) between.
double transition_profile(double t, double t1, double t2);

class Timeline {
 public:
  // nt tasks (their target sizes dims), nc contacts.
  Timeline(int nt, std::vector<int> dims, int nc);
  Timeline() : Timeline(0, {}, 0) {}

  int nt() const { return nt_; }
  int nc() const { return nc_; }

  // The priority schedule: its initial matrix (nt x nt, row-major) and no transition, then
  // each transition in start order, from the matrix every earlier one reaches (start) to end.
  void set_priority(const double* initial);
  void add_transition(double t1, double t2, const double* start, const double* end);
  int transitions() const { return (int)t1_.size(); }
  bool has_priority() const { return has_priority_; }

  // Contact k's schedule: its initial activation and its switches (window, target), in order.
  void set_contact(int k, double initial, const std::vector<double>& t1, const std::vector<double>& t2,
                   const std::vector<double>& target);

  // Task i's target path. kind 0: none (set_target holds); 1: one minimum-jerk move
  // (start, goal, t0 = times[0], duration = times[1]); 2: waypoints (start, then moves
  // (times[2k], times[2k+1], goals[k])); 3: the lemniscate (points = center, u, v;
  // times = size, period, phase, t0).
  void set_path(int i, int kind, const std::vector<double>& points, const std::vector<double>& times);
  int path_kind(int i) const {
    if (i < 0 || i >= (int)paths_.size()) throw std::out_of_range("timeline: task index out of range");
    return paths_[(size_t)i].kind;
  }
  bool has_paths() const { return n_paths_ > 0; }

  // Everything at t: alpha (if a priority schedule was set), every contact's activation and
  // engagement at t - lag, and each path's target (p, v, a).
  void evaluate(double t, double lag);

  std::vector<double> alpha, s, engaging;
  std::vector<std::vector<double>> p, v, a;  // per task (only the paths' are written)

 private:
  struct Path {
    int kind = 0;
    std::vector<double> points, times;
  };
  struct Switch {
    double t1, t2, target;
  };
  int nt_, nc_, n_paths_ = 0;
  std::vector<int> dims_;
  bool has_priority_ = false;
  std::vector<double> initial_, t1_, t2_, ends_max_;
  std::vector<std::vector<double>> start_, end_, delta_;
  std::vector<std::vector<char>> mask_;
  std::vector<double> c_initial_;
  std::vector<std::vector<Switch>> switches_;
  std::vector<Path> paths_;

  void priority_at(double t);
  void sample(int i, double t);
};

}  // namespace gproj
