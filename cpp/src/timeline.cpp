// The schedules and target paths a compiled cycle samples at t (see timeline.hpp). Every
// expression keeps its Python reference's order of operations, so the two agree to the bit
// where the C library's functions (cos, sin, pow) do.
#include "gproj/timeline.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace gproj {

namespace {
constexpr double kPi = 3.14159265358979323846;  // == Python's math.pi
}

double transition_profile(double t, double t1, double t2) {
  if (t <= t1) return 0.0;
  if (t >= t2) return 1.0;
  return 0.5 - 0.5 * std::cos(kPi * (t - t1) / (t2 - t1));
}

Timeline::Timeline(int nt, std::vector<int> dims, int nc) : nt_(nt), nc_(nc), dims_(std::move(dims)) {
  if (nt < 0 || nc < 0 || (int)dims_.size() != nt) throw std::invalid_argument("timeline: one target size per task");
  alpha.assign((size_t)nt * nt, 0.0);
  s.assign((size_t)nc, 1.0);
  engaging.assign((size_t)nc, 0.0);
  c_initial_.assign((size_t)nc, 1.0);
  switches_.resize((size_t)nc);
  paths_.resize((size_t)nt);
  p.resize((size_t)nt);
  v.resize((size_t)nt);
  a.resize((size_t)nt);
  for (int i = 0; i < nt; ++i) {
    if (dims_[i] < 0) throw std::invalid_argument("timeline: a negative target size");
    p[i].assign((size_t)dims_[i], 0.0);
    v[i].assign((size_t)dims_[i], 0.0);
    a[i].assign((size_t)dims_[i], 0.0);
  }
}

void Timeline::set_priority(const double* initial) {
  const size_t n2 = (size_t)nt_ * nt_;
  initial_.assign(initial, initial + n2);
  t1_.clear();
  t2_.clear();
  ends_max_.clear();
  start_.clear();
  end_.clear();
  delta_.clear();
  mask_.clear();
  has_priority_ = true;
}

void Timeline::add_transition(double t1, double t2, const double* start, const double* end) {
  if (!has_priority_) throw std::invalid_argument("timeline: set_priority before add_transition");
  if (!(t2 > t1) || (!t1_.empty() && t1 < t1_.back()))
    throw std::invalid_argument("timeline: transitions must end after they start and come in start order");
  const size_t n2 = (size_t)nt_ * nt_;
  std::vector<double> st(start, start + n2), en(end, end + n2), d(n2, 0.0);
  std::vector<char> mk(n2, 0);
  for (size_t k = 0; k < n2; ++k) {
    mk[k] = st[k] != en[k];
    if (mk[k]) d[k] = en[k] - st[k];  // np.where(mask, end - start, 0)
  }
  t1_.push_back(t1);
  t2_.push_back(t2);
  ends_max_.push_back(ends_max_.empty() ? t2 : std::max(ends_max_.back(), t2));
  start_.push_back(std::move(st));
  end_.push_back(std::move(en));
  delta_.push_back(std::move(d));
  mask_.push_back(std::move(mk));
}

// PrioritySchedule._evaluate
void Timeline::priority_at(double t) {
  const size_t n2 = (size_t)nt_ * nt_;
  const int K = (int)t1_.size();
  const int m = (int)(std::upper_bound(ends_max_.begin(), ends_max_.end(), t) - ends_max_.begin());
  if (m < K && t1_[m] < t && t < t2_[m] && (m + 1 == K || t <= t1_[m + 1])) {
    const double sv = transition_profile(t, t1_[m], t2_[m]);
    const std::vector<double>& st = start_[m];
    const std::vector<double>& d = delta_[m];
    for (size_t k = 0; k < n2; ++k) alpha[k] = st[k] + sv * d[k];
    return;
  }
  const std::vector<double>& base = m ? end_[m - 1] : initial_;
  std::copy(base.begin(), base.end(), alpha.begin());
  for (int k = m; k < K; ++k) {
    if (t <= t1_[k]) break;
    const std::vector<char>& mk = mask_[k];
    const std::vector<double>& st = start_[k];
    const std::vector<double>& en = end_[k];
    if (t >= t2_[k]) {
      for (size_t e = 0; e < n2; ++e)
        if (mk[e]) alpha[e] = en[e];
    } else {
      const double sv = transition_profile(t, t1_[k], t2_[k]);
      for (size_t e = 0; e < n2; ++e)
        if (mk[e]) alpha[e] = st[e] + sv * (en[e] - st[e]);
    }
  }
}

void Timeline::set_contact(int k, double initial, const std::vector<double>& t1, const std::vector<double>& t2,
                           const std::vector<double>& target) {
  if (k < 0 || k >= nc_) throw std::out_of_range("timeline: contact index out of range");
  if (t1.size() != t2.size() || t1.size() != target.size())
    throw std::invalid_argument("timeline: one window start, end and target per switch");
  c_initial_[k] = initial;
  switches_[k].clear();
  for (size_t j = 0; j < t1.size(); ++j) switches_[k].push_back({t1[j], t2[j], target[j]});
}

void Timeline::set_path(int i, int kind, const std::vector<double>& points, const std::vector<double>& times) {
  if (i < 0 || i >= nt_) throw std::out_of_range("timeline: task index out of range");
  const size_t d = (size_t)dims_[i];
  bool ok = kind >= 0 && kind <= 3;
  if (kind == 1) ok = points.size() == 2 * d && times.size() == 2 && times[1] > 0.0;
  if (kind == 2) ok = times.size() % 2 == 0 && points.size() == d * (1 + times.size() / 2);
  if (kind == 3) ok = d == 3 && points.size() == 9 && times.size() == 4 && times[1] > 0.0;
  if (!ok) throw std::invalid_argument("timeline: path of task " + std::to_string(i) + " has the wrong sizes");
  const bool had = paths_[i].kind != 0;
  paths_[i] = Path{kind, points, times};
  n_paths_ += (kind != 0) - (int)had;
}

// trajectories.py: MinimumJerk.sample, Waypoints.sample, Lemniscate.sample
void Timeline::sample(int i, double t) {
  const Path& P = paths_[i];
  const int d = dims_[i];
  double* pp = p[i].data();
  double* pv = v[i].data();
  double* pa = a[i].data();
  auto minimum_jerk = [&](const double* start, const double* goal, double t0, double T) {
    const double tau = std::min(std::max((t - t0) / T, 0.0), 1.0);
    const double sv = std::pow(tau, 3.0) * (10.0 - 15.0 * tau + 6.0 * tau * tau);
    double ds = 0.0, dds = 0.0;
    if (0.0 < tau && tau < 1.0) {
      ds = 30.0 * std::pow(tau, 2.0) * std::pow(1.0 - tau, 2.0) / T;
      dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (T * T);
    }
    for (int k = 0; k < d; ++k) {
      const double dk = goal[k] - start[k];
      pp[k] = start[k] + sv * dk;
      pv[k] = ds * dk;
      pa[k] = dds * dk;
    }
  };
  auto hold = [&](const double* point) {
    for (int k = 0; k < d; ++k) {
      pp[k] = point[k];
      pv[k] = pa[k] = 0.0;
    }
  };
  if (P.kind == 1) {
    minimum_jerk(P.points.data(), P.points.data() + d, P.times[0], P.times[1]);
  } else if (P.kind == 2) {
    const double* point = P.points.data();
    const size_t moves = P.times.size() / 2;
    for (size_t k = 0; k < moves; ++k) {
      const double t0 = P.times[2 * k], T = P.times[2 * k + 1];
      const double* goal = P.points.data() + (k + 1) * d;
      if (t < t0) return hold(point);
      if (t < t0 + T) return minimum_jerk(point, goal, t0, T);
      point = goal;
    }
    hold(point);
  } else if (P.kind == 3) {
    const double* c = P.points.data();
    const double* u = c + 3;
    const double* w2 = c + 6;
    const double size = P.times[0], period = P.times[1], phase = P.times[2], t0 = P.times[3];
    const double w = 2.0 * kPi / period;
    const double theta = w * (t - t0) + phase;
    const double sn = std::sin(theta), cs = std::cos(theta);
    const double D = 1.0 + sn * sn;
    const double x = size * cs / D;
    const double y = size * sn * cs / D;
    const double dx = -size * sn * (3.0 - sn * sn) / std::pow(D, 2.0);
    const double dy = size * (1.0 - 3.0 * sn * sn) / std::pow(D, 2.0);
    const double ddx = -size * cs * (3.0 - 12.0 * sn * sn + std::pow(sn, 4.0)) / std::pow(D, 3.0);
    const double ddy = -size * sn * cs * (10.0 - 6.0 * sn * sn) / std::pow(D, 3.0);
    for (int k = 0; k < 3; ++k) {
      pp[k] = c[k] + x * u[k] + y * w2[k];
      pv[k] = w * (dx * u[k] + dy * w2[k]);
      pa[k] = w * w * (ddx * u[k] + ddy * w2[k]);
    }
  }
}

void Timeline::evaluate(double t, double lag) {
  if (has_priority_) priority_at(t);
  const double tc = t - lag;
  for (int k = 0; k < nc_; ++k) {
    // ContactSchedule.value
    double sv = c_initial_[k];
    for (const Switch& sw : switches_[k]) {
      if (tc <= sw.t1) break;
      if (tc < sw.t2) {
        sv = sv + (sw.target - sv) * transition_profile(tc, sw.t1, sw.t2);
        break;
      }
      sv = sw.target;
    }
    s[k] = sv;
    // WholeBodyController._engaging: the running switch is an engagement
    bool eng = false;
    if (0.0 < sv && sv < 1.0)
      for (const Switch& sw : switches_[k])
        if (sw.t1 < tc && tc < sw.t2) {
          eng = sw.target == 1.0;
          break;
        }
    engaging[k] = eng ? 1.0 : 0.0;
  }
  if (n_paths_)
    for (int i = 0; i < nt_; ++i)
      if (paths_[i].kind) sample(i, t);
}

}  // namespace gproj
