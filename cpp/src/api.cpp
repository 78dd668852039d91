// The C++ API's helpers (api.hpp): models from files, tasks by frame name, priority matrices
// from their specification, a fixed-base controller's default options, and the controller
// files the Python package writes (gproj_qp/controllers/export.py, the format's reference).
#include "gproj/util.hpp"
#include "gproj/api.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <locale>
#include <map>
#include <sstream>
#include <stdexcept>
#include <tuple>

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

constexpr double kInf = std::numeric_limits<double>::infinity();

std::string show(double x) {  // a number in a message
  std::ostringstream s;
  s.imbue(std::locale::classic());
  s.precision(6);
  s << x;
  return s.str();
}

// A refusal of a controller file (a std::invalid_argument naming the file, the line and its
// keyword); the core's own refusals while the file is read are rethrown as one.
struct FileError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

// The file line by line: each line a keyword and its values, all of them read (a count that
// does not match its values is refused where it is, not lines later).
struct Reader {
  Reader(std::istream& file, const std::string& name) : f(file), path(name) {}
  std::istream& f;
  std::string path;
  std::streamoff size = 0;  // the file's size [bytes]
  int line_no = 0;
  std::string key;  // the current line's keyword
  std::istringstream in;

  [[noreturn]] void fail(const std::string& what) const {
    std::string where = "controller file '" + path + "'";
    if (line_no > 0) where += ", line " + std::to_string(line_no);
    if (!key.empty()) where += " (" + shown(key) + ")";
    throw FileError(where + ": " + what);
  }
  // A word of the file in a message: at most 40 characters, unprintable ones as '?'.
  static std::string shown(const std::string& w) {
    std::string out = w.substr(0, 40);
    for (char& c : out)
      if (!std::isprint((unsigned char)c)) c = '?';
    return w.size() > 40 ? out + "..." : out;
  }
  // The next line that is not blank (false at the end of the file); its keyword in `key`.
  bool next_line() {
    std::string text;
    while (std::getline(f, text)) {
      ++line_no;
      in.clear();
      in.str(text);
      key.clear();
      if (in >> key) return true;
    }
    key.clear();
    return false;
  }
  void done() {
    std::string extra;
    if (in >> extra)
      fail("more values than the line's counts declare (from '" + shown(extra) +
           "' on): a count does not match its values");
  }
  std::string word(const std::string& what) {
    std::string w;
    if (!(in >> w)) fail("the line ends before its " + what + " (a count does not match its values, or the file is truncated)");
    return w;
  }
  // A decimal number (C locale, whatever the program's locale), inf or -inf; never NaN.
  double num(const std::string& what) {
    const std::string w = word(what);
    if (w == "inf") return kInf;
    if (w == "-inf") return -kInf;
    std::istringstream s(w);
    s.imbue(std::locale::classic());
    double x = 0.0;
    s >> x;
    if (s.fail() || !(s >> std::ws).eof())
      fail(what + ": '" + shown(w) + "' is not a decimal number within a double's range (nor inf, -inf)");
    return x;
  }
  double finite(const std::string& what) {
    const double x = num(what);
    if (!std::isfinite(x)) fail(what + " must be finite, got " + (x > 0 ? "inf" : "-inf"));
    return x;
  }
  int whole(const std::string& what, int lo = 0, int hi = std::numeric_limits<int>::max()) {
    const std::string w = word(what);
    std::istringstream s(w);
    s.imbue(std::locale::classic());
    long long x = 0;
    s >> x;
    if (s.fail() || !(s >> std::ws).eof() || x < lo || x > hi)
      fail(what + ": expected a whole number in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got '" +
           shown(w) + "'");
    return (int)x;
  }
  std::vector<double> values(int n, const std::string& what, bool finite_only = true) {
    std::vector<double> v((size_t)n);
    for (auto& x : v) x = finite_only ? finite(what) : num(what);
    return v;
  }
  // A vector: its length (at most 2^20), then its entries.
  Vec vec(const std::string& what, bool finite_only = true) {
    const int n = whole(what + "'s length", 0, 1 << 20);
    Vec v(n);
    for (int k = 0; k < n; ++k) v[k] = finite_only ? finite(what) : num(what);
    return v;
  }
  std::vector<int> ints(const std::string& what, int lo) {
    const int n = whole(what + "'s length", 0, 1 << 20);
    std::vector<int> v((size_t)n);
    for (auto& x : v) x = whole(what, lo);
    return v;
  }
};

// Options by name (the file's "option" lines; their names are the core's fields), each
// checked against what the Python package can write.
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
  // (name, lowest, highest)
  static const std::map<std::string, std::tuple<int Options::*, int, int>> ints = {
      {"mode", {&Options::mode, kAnalytical, kDynamics}},
      {"max_iter", {&Options::max_iter, 0, std::numeric_limits<int>::max()}},
      {"mass_estimate", {&Options::mass_estimate, 0, 2}}};
  static const std::map<std::string, bool Options::*> flags = {
      {"torque_limits", &Options::torque_limits}, {"bounds", &Options::bounds},
      {"bound_position", &Options::bound_position}, {"bound_velocity", &Options::bound_velocity},
      {"bound_damped", &Options::bound_damped}, {"implicit_damping", &Options::implicit_damping},
      {"skip_solve_when_feasible", &Options::skip_solve_when_feasible}, {"warm_active_set", &Options::warm_active_set}};
  // the per-joint vectors; inf where a limit may be absent
  static const std::map<std::string, Vec Options::*> vecs = {
      {"tau_limit", &Options::tau_limit}, {"q_min", &Options::q_min}, {"q_max", &Options::q_max},
      {"v_max", &Options::v_max}, {"a_max", &Options::a_max}, {"damping", &Options::damping},
      {"plausible_q_lo", &Options::plausible_q_lo}, {"plausible_q_hi", &Options::plausible_q_hi},
      {"plausible_v_abs", &Options::plausible_v_abs}};
  const std::string what = "option " + name;
  if (auto it = reals.find(name); it != reals.end()) {
    const double x = r.finite(what);
    const bool positive = name == "control_dt" || name == "bound_dt" || name == "mass";
    if (name != "budget" && (positive ? !(x > 0.0) : !(x >= 0.0)))
      r.fail(what + " must be " + (positive ? "> 0" : ">= 0") + ", got " + show(x));
    o.*(it->second) = x;
  } else if (auto it2 = ints.find(name); it2 != ints.end()) {
    const auto& [field, lo, hi] = it2->second;
    o.*field = r.whole(what, lo, hi);
  } else if (auto it3 = flags.find(name); it3 != flags.end()) {
    o.*(it3->second) = r.whole(what, 0, 1) != 0;
  } else if (auto it4 = vecs.find(name); it4 != vecs.end()) {
    const bool may_be_inf = name != "damping";
    const Vec v = r.vec(what, !may_be_inf);
    const bool signed_ = name == "q_min" || name == "q_max" || name == "plausible_q_lo" || name == "plausible_q_hi";
    if (!signed_)
      for (Eigen::Index j = 0; j < v.size(); ++j)
        if (!(v[j] >= 0.0)) r.fail(what + " must be >= 0, entry " + std::to_string(j) + " is " + show(v[j]));
    o.*(it4->second) = v;
  } else if (name == "constraint") {
    UserConstraint c;
    c.name = r.word("constraint's name");
    c.on = r.whole("constraint's 'on' (0: ddq, 1: tau)", 0, 1);
    const int k = r.whole("constraint's row count", 1, 1 << 12), n = r.whole("constraint's column count", 1, 1 << 12);
    c.E = Mat(k, n);
    for (int i = 0; i < k; ++i)
      for (int j = 0; j < n; ++j) c.E(i, j) = r.finite("constraint's E");
    c.lower = Vec(k);
    c.upper = Vec(k);
    for (int i = 0; i < k; ++i) c.lower[i] = r.num("constraint's lower bound");
    for (int i = 0; i < k; ++i) c.upper[i] = r.num("constraint's upper bound");
    o.constraints.push_back(std::move(c));
  } else {
    r.fail("unknown option '" + name + "'");
  }
}

// What one option cannot say alone: lower limits below upper ones.
void check_options(Reader& r, const Options& o) {
  auto ordered = [&r](const Vec& lo, const Vec& hi, const char* a, const char* b) {
    if (lo.size() != hi.size()) r.fail(std::string(a) + " and " + b + " have different lengths");
    for (Eigen::Index j = 0; j < lo.size(); ++j)
      if (!(lo[j] <= hi[j]))
        r.fail(std::string(a) + " must be <= " + b + ", joint " + std::to_string(j) + ": " + show(lo[j]) +
               " > " + show(hi[j]));
  };
  ordered(o.q_min, o.q_max, "option q_min", "option q_max");
  ordered(o.plausible_q_lo, o.plausible_q_hi, "option plausible_q_lo", "option plausible_q_hi");
}

}  // namespace

// The format (written by gproj_qp/controllers/export.py): a header line "gproj-controller 1",
// then lines of a keyword and its values (one line each: a line's values are all read),
// numbers in decimal (inf, -inf; never NaN), names without spaces, vectors as their length
// then their entries:
//   scenario NAME | kind fixed|floating | model NBYTES\n<Pinocchio's saveToString text>\n
//   joint NAME (one per actuated joint) | option NAME VALUE... | task NAME TYPE FRAME WEIGHT ROWS QROWS
//   contact NAME FRAME KIND MU FMAX POINTS | build (the controller is made here)
//   gains I D HAS_ACCEL KP KD [KPA KDA] FF (d x d row-major, d) | rotation I R(9) | target I P V A
//   priority ALPHA(nt x nt) | transition T1 T2 START END | path I KIND POINTS TIMES
//   prime Q0 | contact_schedule K INITIAL T1S T2S TARGETS | end
// The model, options, tasks and contacts come before 'build', the rest after it.
LoadedController load_controller(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    throw std::invalid_argument("the controller file '" + path + "' is a directory");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::invalid_argument("cannot open the controller file '" + path + "'");
  Reader r{f, path};
  f.seekg(0, std::ios::end);
  r.size = (std::streamoff)f.tellg();
  f.seekg(0, std::ios::beg);
  if (!r.next_line()) r.fail("the file is empty (a gproj_qp controller file begins 'gproj-controller 1')");
  if (r.key != "gproj-controller")
    r.fail("not a gproj_qp controller file (its first line is not 'gproj-controller 1')");
  const std::string version = r.word("version");
  if (version != "1") r.fail("version '" + Reader::shown(version) + "': this library reads version 1");
  r.done();
  LoadedController out;
  std::shared_ptr<Model> model;
  Options o;
  std::vector<TaskSpec> tasks;
  std::vector<ContactSpec> contacts;
  bool floating = false, built = false, ended = false;
  auto timeline = [&]() -> Timeline& {
    if (out.fixed) return out.fixed->timeline;
    if (out.floating) return out.floating->timeline;
    r.fail("a schedule before 'build'");
  };
  auto task_index = [&]() {
    if (tasks.empty()) r.fail("the controller has no tasks");
    return r.whole("task index", 0, (int)tasks.size() - 1);
  };
  auto before_build = [&]() {
    if (built) r.fail("'" + r.key + "' after 'build' (the controller is made there: its model, options, tasks and contacts come before it)");
  };
  while (r.next_line()) {
    const std::string& key = r.key;
    try {
      if (key == "end") {
        ended = true;
        break;
      }
      if (key == "scenario") {
        out.scenario = r.word("name");
      } else if (key == "kind") {
        before_build();
        const std::string k = r.word("kind");
        if (k != "fixed" && k != "floating") r.fail("kind must be fixed or floating, got '" + Reader::shown(k) + "'");
        floating = k == "floating";
      } else if (key == "model") {
        before_build();
        if (model) r.fail("a second model");
        const int nbytes = r.whole("model's byte count", 1, 1 << 30);
        r.done();
        const std::streamoff at = (std::streamoff)f.tellg();
        if (at < 0 || nbytes > r.size - at)
          r.fail("the model's text is truncated (" + std::to_string(nbytes) + " bytes declared, " +
                 std::to_string(at < 0 ? 0 : r.size - at) + " left in the file)");
        std::string text((size_t)nbytes, '\0');
        if (!f.read(&text[0], nbytes)) r.fail("the model's text is truncated");
        const int after = f.get();
        if (after != '\n' && after != std::char_traits<char>::eof())
          r.fail("the model's text does not end where its byte count (" + std::to_string(nbytes) + ") says");
        model = model_from_string(text);
        r.line_no += (int)std::count(text.begin(), text.end(), '\n') + 1;
        continue;  // (the line's values were read)
      } else if (key == "joint") {
        before_build();
        out.joint_names.push_back(r.word("joint's name"));
      } else if (key == "option") {
        before_build();
        read_option(r, o, r.word("option's name"));
      } else if (key == "task") {
        before_build();
        const std::string name = r.word("task's name");
        TaskSpec t;
        t.type = r.whole("task's type", 0, 4);
        t.frame = r.whole("task's frame", -1, model ? (int)model->nframes - 1 : std::numeric_limits<int>::max());
        t.weight = r.finite("task's weight");
        if (!(t.weight > 0.0)) r.fail("task's weight must be > 0, got " + show(t.weight));
        t.rows = r.ints("task's rows", 0);
        t.q_rows = r.ints("task's q rows", 0);
        out.task_names.push_back(name);
        tasks.push_back(std::move(t));
      } else if (key == "contact") {
        before_build();
        ContactSpec c;
        c.name = r.word("contact's name");
        c.frame = r.whole("contact's frame", 0, model ? (int)model->nframes - 1 : std::numeric_limits<int>::max());
        c.kind = r.whole("contact's kind", 0, 1);
        c.mu = r.finite("contact's friction coefficient");
        c.f_max = r.num("contact's largest force");
        if (!(c.mu >= 0.0 && c.f_max >= 0.0)) r.fail("a contact's friction coefficient and largest force must be >= 0");
        const Vec p = r.vec("contact's points");
        c.points.assign(p.data(), p.data() + p.size());
        contacts.push_back(std::move(c));
      } else if (key == "build") {
        if (built) r.fail("a second 'build'");
        if (!model) r.fail("'build' before 'model'");
        const int actuated = floating ? model->nv - 6 : model->nv;
        if (!out.joint_names.empty() && (int)out.joint_names.size() != actuated)
          r.fail(std::to_string(out.joint_names.size()) + " 'joint' lines, the model has " + std::to_string(actuated) +
                 " actuated joints");
        check_options(r, o);
        if (floating)
          out.floating = std::make_unique<WholeBody>(model, tasks, contacts, o);
        else
          out.fixed = std::make_unique<Controller>(model, tasks, o);
        built = true;
      } else if (key == "gains") {
        const int i = task_index(), d = r.whole("gains' size", 1, 1 << 10), accel = r.whole("gains' has-acceleration flag", 0, 1);
        const auto kp = r.values(d * d, "kp"), kd = r.values(d * d, "kd");
        std::vector<double> kpa, kda;
        if (accel) {
          kpa = r.values(d * d, "acceleration kp");
          kda = r.values(d * d, "acceleration kd");
        }
        const auto ff = r.values(d, "feed-forward");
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
        const int i = task_index();
        const auto R = r.values(9, "rotation");
        if (!built) r.fail("'rotation' before 'build'");
        if (out.fixed) out.fixed->set_rotation(i, R.data());
        if (out.floating) out.floating->set_rotation(i, R.data());
      } else if (key == "target") {
        const int i = task_index(), k = r.whole("target's size", 1, 1 << 16);
        if ((int)timeline().p[(size_t)i].size() != k) r.fail("task " + std::to_string(i) + "'s target is not of its size");
        const auto p = r.values(k, "target position"), v = r.values(k, "target velocity"),
                   a = r.values(k, "target acceleration");
        if (out.fixed) out.fixed->set_target(i, p.data(), v.data(), a.data());
        if (out.floating) out.floating->set_target(i, p.data(), v.data(), a.data());
      } else if (key == "priority") {
        const Vec A = r.vec("priority matrix");
        if (A.size() != (Eigen::Index)tasks.size() * (Eigen::Index)tasks.size()) r.fail("the priority matrix is not nt x nt");
        timeline().set_priority(A.data());
      } else if (key == "transition") {
        const double t1 = r.finite("transition's start"), t2 = r.finite("transition's end");
        const Vec a = r.vec("transition's start matrix"), b = r.vec("transition's end matrix");
        if (a.size() != b.size() || a.size() != (Eigen::Index)tasks.size() * (Eigen::Index)tasks.size())
          r.fail("a transition's matrices are not nt x nt");
        timeline().add_transition(t1, t2, a.data(), b.data());
      } else if (key == "path") {
        const int i = task_index(), kind = r.whole("path's kind", 0, 3);
        const Vec pts = r.vec("path's points"), times = r.vec("path's times");
        timeline().set_path(i, kind, std::vector<double>(pts.data(), pts.data() + pts.size()),
                            std::vector<double>(times.data(), times.data() + times.size()));
      } else if (key == "prime") {
        // the cycle a controller runs once when it is built (Controller._prime): at q0, at
        // rest, t = 0, no budget, and a fixed base's QP solved even where the unconstrained
        // optimum is feasible (QPController._prime); its warm start stays
        const Vec q0 = r.vec("q0");
        if (out.fixed) {
          if (q0.size() != out.fixed->nv()) r.fail("q0 is not of the model's size");
          const double b = out.fixed->budget();
          const bool skip = out.fixed->skip_solve();
          out.fixed->set_budget(-1.0);
          out.fixed->set_skip_solve(false);
          const Vec v0 = Vec::Zero(out.fixed->nv());
          out.fixed->step_at(q0.data(), v0.data(), 0.0);
          out.fixed->set_budget(b);
          out.fixed->set_skip_solve(skip);
        } else if (out.floating) {
          if (q0.size() != out.floating->nq()) r.fail("q0 is not of the model's size");
          const double b = out.floating->budget();
          out.floating->set_budget(-1.0);
          const Vec v0 = Vec::Zero(out.floating->nv());
          out.floating->step_at(q0.data(), v0.data(), 0.0, 0.0);
          out.floating->set_budget(b);
        } else {
          r.fail("'prime' before 'build'");
        }
      } else if (key == "contact_schedule") {
        if (contacts.empty()) r.fail("the controller has no contacts");
        const int k = r.whole("contact index", 0, (int)contacts.size() - 1);
        const double initial = r.finite("contact's initial activation");
        const Vec t1 = r.vec("switches' starts"), t2 = r.vec("switches' ends"), tg = r.vec("switches' targets");
        auto v = [](const Vec& x) { return std::vector<double>(x.data(), x.data() + x.size()); };
        timeline().set_contact(k, initial, v(t1), v(t2), v(tg));
      } else {
        r.fail("unknown keyword '" + Reader::shown(key) + "'");
      }
      r.done();
    } catch (const FileError&) {
      throw;
    } catch (const std::exception& e) {  // the core's refusals, where in the file they came from
      r.fail(e.what());
    }
  }
  if (!ended) {
    r.key.clear();
    r.fail("no 'end' line: the file is truncated");
  }
  if (!built) r.fail("no 'build' line");
  return out;
}

}  // namespace gproj
