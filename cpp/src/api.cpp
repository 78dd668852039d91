// The C++ API's helpers (api.hpp): models from files, tasks by frame name, priority matrices
// from their specification, a fixed-base controller's default options, and the controller
// files the Python package writes (gproj_qp/controllers/export.py, the format's reference).
#include "gproj/util.hpp"
#include "gproj/api.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/parsers/mjcf.hpp>
#include <pinocchio/parsers/urdf.hpp>

namespace gproj {

namespace {

bool ends_with(const std::string& s, const std::string& tail) {
  return s.size() >= tail.size() && std::equal(tail.rbegin(), tail.rend(), s.rbegin(), [](char a, char b) {
           return std::tolower((unsigned char)a) == std::tolower((unsigned char)b);
         });
}

int frame_id(const Model& model, const std::string& frame) {
  if (!model.existFrame(frame)) {
    std::string names;
    for (const auto& f : model.frames) names += (names.empty() ? "" : ", ") + f.name;
    throw std::invalid_argument("no frame '" + frame + "' in the model; its frames: " + names);
  }
  return (int)model.getFrameId(frame);
}

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t\r\n"), b = s.find_last_not_of(" \t\r\n");
  return a == std::string::npos ? std::string() : s.substr(a, b - a + 1);
}

}  // namespace

std::shared_ptr<Model> load_model(const std::string& path, bool floating) {
  auto model = std::make_shared<Model>();
  std::ifstream probe(path);
  if (!probe) throw std::invalid_argument("cannot open the model file '" + path + "'");
  try {
    if (ends_with(path, ".urdf")) {
      if (floating)
        pinocchio::urdf::buildModel(path, pinocchio::JointModelFreeFlyer(), *model);
      else
        pinocchio::urdf::buildModel(path, *model);
    } else if (ends_with(path, ".xml") || ends_with(path, ".mjcf")) {
      if (floating)
        pinocchio::mjcf::buildModel(path, pinocchio::JointModelFreeFlyer(), *model);
      else
        pinocchio::mjcf::buildModel(path, *model);
    } else {
      throw std::invalid_argument("expected a .urdf or an MJCF .xml file");
    }
  } catch (const std::exception& e) {
    throw std::invalid_argument("Pinocchio cannot read '" + path + "': " + e.what());
  }
  return model;
}

TaskSpec posture_task(const Model& model) {
  TaskSpec t;
  t.type = kPosture;
  const int first = (model.njoints > 1 && model.joints[1].shortname() == "JointModelFreeFlyer") ? 2 : 1;
  for (int j = first; j < (int)model.njoints; ++j) {
    const auto& jm = model.joints[(size_t)j];
    if (jm.nq() != jm.nv()) throw std::invalid_argument("posture task: joint '" + model.names[(size_t)j] + "' has nq != nv");
    for (int k = 0; k < jm.nv(); ++k) {
      t.rows.push_back(jm.idx_v() + k);
      t.q_rows.push_back(jm.idx_q() + k);
    }
  }
  return t;
}

TaskSpec position_task(const Model& model, const std::string& frame, const std::vector<int>& axes) {
  TaskSpec t;
  t.type = kPosition;
  t.frame = frame_id(model, frame);
  t.rows = axes;
  return t;
}

TaskSpec orientation_task(const Model& model, const std::string& frame) {
  TaskSpec t;
  t.type = kOrientation;
  t.frame = frame_id(model, frame);
  return t;
}

TaskSpec pose_task(const Model& model, const std::string& frame) {
  TaskSpec t;
  t.type = kPose;
  t.frame = frame_id(model, frame);
  return t;
}

std::vector<double> diagonal(int d, double value) {
  if (d < 1) throw std::invalid_argument("diagonal: need a size >= 1");
  std::vector<double> out((size_t)d * d, 0.0);
  for (int i = 0; i < d; ++i) out[(size_t)i * d + i] = value;
  return out;
}

// gproj_qp/priority.py: PriorityMatrix.from_spec (chains and networks; no soft entries here)
std::vector<double> priority_matrix(const std::vector<std::string>& names, const std::string& spec) {
  const int nt = (int)names.size();
  std::map<std::string, int> index;
  for (int i = 0; i < nt; ++i) index[names[(size_t)i]] = i;
  std::vector<double> A((size_t)nt * nt, 0.0);
  auto known = [&](const std::string& n) {
    auto it = index.find(n);
    if (it == index.end()) {
      std::string all;
      for (const auto& x : names) all += (all.empty() ? "" : ", ") + x;
      throw std::invalid_argument("priority: unknown task '" + n + "'; tasks: " + all);
    }
    return it->second;
  };
  std::string part;
  std::vector<std::string> parts;
  for (char c : spec) {
    if (c == ',' || c == ';') {
      parts.push_back(part);
      part.clear();
    } else {
      part += c;
    }
  }
  parts.push_back(part);
  for (const std::string& p : parts) {
    if (trim(p).empty()) continue;
    std::vector<int> order;
    size_t start = 0;
    while (true) {
      const size_t gt = p.find('>', start);
      const std::string name = trim(p.substr(start, gt == std::string::npos ? std::string::npos : gt - start));
      if (name.empty()) throw std::invalid_argument("priority: an empty name in '" + p + "'");
      order.push_back(known(name));
      if (gt == std::string::npos) break;
      start = gt + 1;
    }
    for (size_t a = 0; a < order.size(); ++a)
      for (size_t b = a + 1; b < order.size(); ++b) {
        const int hi = order[a], lo = order[b];
        if (hi == lo || A[(size_t)hi * nt + lo] == 1.0)
          throw std::invalid_argument("priority: '" + names[(size_t)hi] + "' and '" + names[(size_t)lo] +
                                      "' are each above the other (a strict cycle)");
        A[(size_t)lo * nt + hi] = 1.0;  // lo yields to hi
      }
  }
  return A;
}

// gproj_qp/controllers/qp_controller.py: QPController's defaults (default_joint_deceleration,
// JointLimitBounds' time constants)
Options qp_options(const Model& model, int mode, Vec tau_limit, Vec damping, double control_dt) {
  const int n = model.nv;
  if (model.nq != model.nv) throw std::invalid_argument("qp_options: a fixed-base model (nq == nv)");
  if (mode != kAnalytical && mode != kWrench && mode != kDynamics)
    throw std::invalid_argument("qp_options: mode must be kAnalytical, kWrench or kDynamics");
  if (!(control_dt > 0.0 && control_dt <= 1.0)) throw std::invalid_argument("qp_options: control_dt in (0, 1] s");
  Options o;
  o.mode = mode;
  o.tau_limit = tau_limit.size() ? tau_limit : Vec(model.effortLimit);
  o.damping = damping.size() ? damping : Vec::Zero(n);
  if (o.tau_limit.size() != n || o.damping.size() != n)
    throw std::invalid_argument("qp_options: tau_limit and damping need one entry per joint");
  o.control_dt = o.bound_dt = control_dt;
  if (mode != kAnalytical) {
    const double big = 1e30;  // Pinocchio's "no limit" is the largest double
    o.bounds = true;
    o.q_min = model.lowerPositionLimit;
    o.q_max = model.upperPositionLimit;
    o.v_max = model.velocityLimit;
    for (int j = 0; j < n; ++j) {
      if (!(std::fabs(o.q_min[j]) < big)) o.q_min[j] = -std::numeric_limits<double>::infinity();
      if (!(std::fabs(o.q_max[j]) < big)) o.q_max[j] = std::numeric_limits<double>::infinity();
      if (!(o.v_max[j] > 0.0 && o.v_max[j] < big)) o.v_max[j] = std::numeric_limits<double>::infinity();
    }
    Data data(model);
    const Vec q0 = pinocchio::neutral(model);
    pinocchio::crba(model, data, pin_arg(q0));
    o.a_max = Vec(n);
    for (int j = 0; j < n; ++j) o.a_max[j] = std::min(10.0, 0.25 * o.tau_limit[j] / data.M(j, j));
    o.bound_tau_v = 0.02;
    o.bound_damped = true;
    o.bound_w = 1.0 / 0.05;
  }
  return o;
}

// ---------------------------------------------------------------------------- controller files
namespace {

struct Reader {
  std::istream& in;
  std::string path;
  [[noreturn]] void fail(const std::string& what) const {
    throw std::invalid_argument("controller file '" + path + "': " + what);
  }
  std::string word() {
    std::string w;
    if (!(in >> w)) fail("unexpected end of the file");
    return w;
  }
  double num() {
    const std::string w = word();
    if (w == "inf") return std::numeric_limits<double>::infinity();
    if (w == "-inf") return -std::numeric_limits<double>::infinity();
    try {
      size_t used = 0;
      const double x = std::stod(w, &used);
      if (used != w.size()) fail("'" + w + "' is not a number");
      return x;
    } catch (const std::logic_error&) {
      fail("'" + w + "' is not a number");
    }
  }
  int whole(int lo = 0, int hi = std::numeric_limits<int>::max()) {
    const double x = num();
    if (!(x == std::floor(x) && x >= lo && x <= hi)) fail("expected a whole number in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return (int)x;
  }
  std::vector<double> values(int n) {
    std::vector<double> v((size_t)n);
    for (auto& x : v) x = num();
    return v;
  }
  Vec vec() {
    const int n = whole(0, 1 << 20);
    Vec v(n);
    for (int k = 0; k < n; ++k) v[k] = num();
    return v;
  }
  std::vector<int> ints() {
    const int n = whole(0, 1 << 20);
    std::vector<int> v((size_t)n);
    for (auto& x : v) x = whole(-1);
    return v;
  }
};

// Options by name (the file's "option" lines; their names are the core's fields')
void read_option(Reader& r, Options& o, const std::string& name) {
  static const std::map<std::string, double Options::*> reals = {
      {"rtol", &Options::rtol}, {"zero_tol", &Options::zero_tol}, {"band", &Options::band},
      {"bound_dt", &Options::bound_dt}, {"bound_w", &Options::bound_w}, {"bound_tau_v", &Options::bound_tau_v},
      {"control_dt", &Options::control_dt}, {"priority_weight_ratio", &Options::priority_weight_ratio},
      {"nullspace_regularisation", &Options::nullspace_regularisation},
      {"singularity_band", &Options::singularity_band}, {"wrench_regularisation", &Options::wrench_regularisation},
      {"slack_weight", &Options::slack_weight}, {"regularisation", &Options::regularisation},
      {"force_regularisation", &Options::force_regularisation}, {"release_weight", &Options::release_weight},
      {"mass", &Options::mass}, {"mass_estimate_time_constant", &Options::mass_estimate_time_constant},
      {"budget", &Options::budget}, {"plausible_quaternion_tol", &Options::plausible_quaternion_tol},
      {"plausible_base_p", &Options::plausible_base_p}, {"plausible_base_v", &Options::plausible_base_v}};
  static const std::map<std::string, int Options::*> ints = {
      {"mode", &Options::mode}, {"max_iter", &Options::max_iter}, {"mass_estimate", &Options::mass_estimate}};
  static const std::map<std::string, bool Options::*> flags = {
      {"torque_limits", &Options::torque_limits}, {"bounds", &Options::bounds},
      {"bound_position", &Options::bound_position}, {"bound_velocity", &Options::bound_velocity},
      {"bound_damped", &Options::bound_damped}, {"implicit_damping", &Options::implicit_damping},
      {"skip_solve_when_feasible", &Options::skip_solve_when_feasible}, {"warm_active_set", &Options::warm_active_set}};
  static const std::map<std::string, Vec Options::*> vecs = {
      {"tau_limit", &Options::tau_limit}, {"q_min", &Options::q_min}, {"q_max", &Options::q_max},
      {"v_max", &Options::v_max}, {"a_max", &Options::a_max}, {"damping", &Options::damping},
      {"plausible_q_lo", &Options::plausible_q_lo}, {"plausible_q_hi", &Options::plausible_q_hi},
      {"plausible_v_abs", &Options::plausible_v_abs}};
  if (auto it = reals.find(name); it != reals.end()) {
    o.*(it->second) = r.num();
  } else if (auto it2 = ints.find(name); it2 != ints.end()) {
    o.*(it2->second) = r.whole(-1000);
  } else if (auto it3 = flags.find(name); it3 != flags.end()) {
    o.*(it3->second) = r.whole(0, 1) != 0;
  } else if (auto it4 = vecs.find(name); it4 != vecs.end()) {
    o.*(it4->second) = r.vec();
  } else if (name == "constraint") {
    UserConstraint c;
    c.name = r.word();
    c.on = r.whole(0, 1);
    const int k = r.whole(1, 1 << 16), n = r.whole(1, 1 << 16);
    c.E = Mat(k, n);
    for (int i = 0; i < k; ++i)
      for (int j = 0; j < n; ++j) c.E(i, j) = r.num();
    c.lower = Vec(k);
    c.upper = Vec(k);
    for (int i = 0; i < k; ++i) c.lower[i] = r.num();
    for (int i = 0; i < k; ++i) c.upper[i] = r.num();
    o.constraints.push_back(std::move(c));
  } else {
    r.fail("unknown option '" + name + "'");
  }
}

}  // namespace

// The format (written by gproj_qp/controllers/export.py): a header "gproj-controller 1",
// then lines of a keyword and its values, numbers in decimal (inf, -inf), names without
// spaces, vectors as their length then their entries:
//   scenario NAME | kind fixed|floating | model NBYTES\n<Pinocchio's saveToString text>
//   joint NAME (one per actuated joint) | option NAME VALUE... | task NAME TYPE FRAME WEIGHT ROWS QROWS
//   contact NAME FRAME KIND MU FMAX POINTS | build (the controller is made here)
//   gains I D HAS_ACCEL KP KD [KPA KDA] FF (d x d row-major, d) | rotation I R(9) | target I P V A
//   priority ALPHA(nt x nt) | transition T1 T2 START END | path I KIND POINTS TIMES
//   contact_schedule K INITIAL T1S T2S TARGETS | end
LoadedController load_controller(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::invalid_argument("cannot open the controller file '" + path + "'");
  Reader r{f, path};
  if (r.word() != "gproj-controller" || r.whole() != 1) r.fail("not a gproj_qp controller file (version 1)");
  LoadedController out;
  std::shared_ptr<Model> model;
  Options o;
  std::vector<TaskSpec> tasks;
  std::vector<ContactSpec> contacts;
  bool floating = false;
  auto timeline = [&]() -> Timeline& {
    if (out.fixed) return out.fixed->timeline;
    if (out.floating) return out.floating->timeline;
    r.fail("a schedule before 'build'");
  };
  for (;;) {
    const std::string key = r.word();
    if (key == "end") break;
    if (key == "scenario") {
      out.scenario = r.word();
    } else if (key == "kind") {
      const std::string k = r.word();
      if (k != "fixed" && k != "floating") r.fail("kind must be fixed or floating");
      floating = k == "floating";
    } else if (key == "model") {
      const int nbytes = r.whole(1, 1 << 30);
      f.get();  // the newline after the count
      std::string text((size_t)nbytes, '\0');
      if (!f.read(&text[0], nbytes)) r.fail("the model's text is truncated");
      model = model_from_string(text);
    } else if (key == "joint") {
      out.joint_names.push_back(r.word());
    } else if (key == "option") {
      read_option(r, o, r.word());
    } else if (key == "task") {
      out.task_names.push_back(r.word());
      TaskSpec t;
      t.type = r.whole(0, 4);
      t.frame = r.whole(-1);
      t.weight = r.num();
      t.rows = r.ints();
      t.q_rows = r.ints();
      tasks.push_back(std::move(t));
    } else if (key == "contact") {
      ContactSpec c;
      c.name = r.word();
      c.frame = r.whole(0);
      c.kind = r.whole(0, 1);
      c.mu = r.num();
      c.f_max = r.num();
      const Vec p = r.vec();
      c.points.assign(p.data(), p.data() + p.size());
      contacts.push_back(std::move(c));
    } else if (key == "build") {
      if (!model) r.fail("'build' before 'model'");
      if (floating)
        out.floating = std::make_unique<WholeBody>(model, tasks, contacts, o);
      else
        out.fixed = std::make_unique<Controller>(model, tasks, o);
    } else if (key == "gains") {
      const int i = r.whole(0, (int)tasks.size() - 1), d = r.whole(1, 1 << 10), accel = r.whole(0, 1);
      const auto kp = r.values(d * d), kd = r.values(d * d);
      std::vector<double> kpa, kda;
      if (accel) {
        kpa = r.values(d * d);
        kda = r.values(d * d);
      }
      const auto ff = r.values(d);
      if (out.fixed) {
        if (out.fixed->task_dim(i) != d) r.fail("task " + std::to_string(i) + "'s gains are not of its size");
        out.fixed->set_gains(i, kp.data(), kd.data(), accel ? kpa.data() : nullptr, accel ? kda.data() : nullptr,
                             ff.data(), accel != 0);
      } else if (out.floating) {
        if (out.floating->task_dim(i) != d) r.fail("task " + std::to_string(i) + "'s gains are not of its size");
        out.floating->set_gains(i, kp.data(), kd.data(), accel ? kpa.data() : nullptr, accel ? kda.data() : nullptr,
                                ff.data(), accel != 0);
      } else {
        r.fail("'gains' before 'build'");
      }
    } else if (key == "rotation") {
      const int i = r.whole(0, (int)tasks.size() - 1);
      const auto R = r.values(9);
      if (out.fixed) out.fixed->set_rotation(i, R.data());
      if (out.floating) out.floating->set_rotation(i, R.data());
    } else if (key == "target") {
      const int i = r.whole(0, (int)tasks.size() - 1), k = r.whole(1, 1 << 16);
      if ((int)timeline().p[(size_t)i].size() != k) r.fail("task " + std::to_string(i) + "'s target is not of its size");
      const auto p = r.values(k), v = r.values(k), a = r.values(k);
      if (out.fixed) out.fixed->set_target(i, p.data(), v.data(), a.data());
      if (out.floating) out.floating->set_target(i, p.data(), v.data(), a.data());
    } else if (key == "priority") {
      const Vec A = r.vec();
      if (A.size() != (Eigen::Index)tasks.size() * (Eigen::Index)tasks.size()) r.fail("the priority matrix is not nt x nt");
      timeline().set_priority(A.data());
    } else if (key == "transition") {
      const double t1 = r.num(), t2 = r.num();
      const Vec a = r.vec(), b = r.vec();
      if (a.size() != b.size() || a.size() != (Eigen::Index)tasks.size() * (Eigen::Index)tasks.size())
        r.fail("a transition's matrices are not nt x nt");
      timeline().add_transition(t1, t2, a.data(), b.data());
    } else if (key == "path") {
      const int i = r.whole(0, (int)tasks.size() - 1), kind = r.whole(0, 3);
      const Vec pts = r.vec(), times = r.vec();
      timeline().set_path(i, kind, std::vector<double>(pts.data(), pts.data() + pts.size()),
                          std::vector<double>(times.data(), times.data() + times.size()));
    } else if (key == "prime") {
      // the cycle a controller runs once when it is built (Controller._prime): at q0, at
      // rest, t = 0, no budget; its warm start stays
      const Vec q0 = r.vec();
      if (out.fixed) {
        if (q0.size() != out.fixed->nv()) r.fail("prime: q0 is not of the model's size");
        const double b = out.fixed->budget();
        out.fixed->set_budget(-1.0);
        const Vec v0 = Vec::Zero(out.fixed->nv());
        out.fixed->step_at(q0.data(), v0.data(), 0.0);
        out.fixed->set_budget(b);
      } else if (out.floating) {
        if (q0.size() != out.floating->nq()) r.fail("prime: q0 is not of the model's size");
        const double b = out.floating->budget();
        out.floating->set_budget(-1.0);
        const Vec v0 = Vec::Zero(out.floating->nv());
        out.floating->step_at(q0.data(), v0.data(), 0.0, 0.0);
        out.floating->set_budget(b);
      } else {
        r.fail("'prime' before 'build'");
      }
    } else if (key == "contact_schedule") {
      const int k = r.whole(0, (int)contacts.size() - 1);
      const double initial = r.num();
      const Vec t1 = r.vec(), t2 = r.vec(), tg = r.vec();
      auto v = [](const Vec& x) { return std::vector<double>(x.data(), x.data() + x.size()); };
      timeline().set_contact(k, initial, v(t1), v(t2), v(tg));
    } else {
      r.fail("unknown keyword '" + key + "'");
    }
  }
  if (!out.fixed && !out.floating) r.fail("no 'build' line");
  return out;
}

}  // namespace gproj
