// paper_lwr LWR4.xml [--seconds S] [--controller FILE.gpc]
//
// The paper's LWR stack (posture > ee > elbow, then ee > elbow > posture through a 3 s eq. 7
// transition at t = 5 s) built with the C++ API, or a controller the Python package wrote
// (--controller), driven at 1 kHz by MuJoCo's C API on the same MJCF (its torque motors, its
// "home" keyframe). Prints the cycle's median, p99 and max [us], its outcomes, and each task's
// error at the end. Exit 1 if a cycle failed, 2 if the arguments or a file are refused.
#include <gproj/api.hpp>
#include <mujoco/mujoco.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <map>
#include <string>
#include <vector>

namespace {

// The stack of tasks/icra2015_static.toml, in code: gains [N m/rad, N m s/rad; N/m, N s/m],
// acceleration gains [1/s^2, 1/s], targets [rad; m, world frame]
std::unique_ptr<gproj::Controller> paper_stack(const std::string& xml, const mjModel* m, const double* home) {
  auto model = gproj::load_model(xml);
  const int n = model->nv;
  std::vector<gproj::TaskSpec> tasks = {gproj::posture_task(*model), gproj::position_task(*model, "ee"),
                                        gproj::position_task(*model, "elbow")};
  gproj::Vec tau_limit(n), damping(n);
  for (int j = 0; j < n; ++j) {
    tau_limit[j] = m->actuator_ctrlrange[2 * j + 1];  // the motors' ctrlrange: the torque limits [N m]
    damping[j] = m->dof_damping[j];
  }
  gproj::Options o = gproj::qp_options(*model, gproj::kWrench, tau_limit, damping, m->opt.timestep);
  auto c = std::make_unique<gproj::Controller>(model, tasks, o);
  c->set_gains(0, gproj::diagonal(n, 5.0), gproj::diagonal(n, 0.01), gproj::diagonal(n, 9.0), gproj::diagonal(n, 6.0));
  for (int i = 1; i <= 2; ++i)
    c->set_gains(i, gproj::diagonal(3, 300.0), gproj::diagonal(3, 80.0), gproj::diagonal(3, 100.0),
                 gproj::diagonal(3, 20.0));
  const std::vector<double> zero_n(n, 0.0), zero3(3, 0.0);
  c->set_target(0, home, zero_n.data(), zero_n.data());
  const double ee[3] = {0.6762, 0.0470, 0.3781}, elbow[3] = {0.0866, 0.0, 0.7010};
  c->set_target(1, ee, zero3.data(), zero3.data());
  c->set_target(2, elbow, zero3.data(), zero3.data());
  const std::vector<std::string> names = {"posture", "ee", "elbow"};
  const auto A0 = gproj::priority_matrix(names, "posture > ee > elbow");
  const auto A1 = gproj::priority_matrix(names, "ee > elbow > posture");
  c->timeline.set_priority(A0.data());
  c->timeline.add_transition(5.0, 8.0, A0.data(), A1.data());
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: paper_lwr LWR4.xml [--seconds S] [--controller FILE.gpc]\n";
    return 2;
  }
  double seconds = 10.0;
  std::string file;
  for (int k = 2; k < argc; k += 2) {
    const bool known = !std::strcmp(argv[k], "--seconds") || !std::strcmp(argv[k], "--controller");
    if (!known || k + 1 >= argc) {
      std::cerr << "paper_lwr: " << (known ? "missing the value of " : "unknown option ") << argv[k]
                << "\nusage: paper_lwr LWR4.xml [--seconds S] [--controller FILE.gpc]\n";
      return 2;
    }
    if (!std::strcmp(argv[k], "--controller")) {
      file = argv[k + 1];
      continue;
    }
    char* end = nullptr;
    seconds = std::strtod(argv[k + 1], &end);
    if (end == argv[k + 1] || *end != '\0' || !(seconds > 0.0 && seconds <= 1e6)) {
      std::cerr << "paper_lwr: --seconds takes a duration in (0, 1e6] s, got '" << argv[k + 1] << "'\n";
      return 2;
    }
  }
  char err[1000] = "";
  mjModel* m = mj_loadXML(argv[1], nullptr, err, sizeof err);
  if (!m) {
    std::cerr << "paper_lwr: MuJoCo cannot load " << argv[1] << ": " << err << "\n";
    return 2;
  }
  mjData* d = mj_makeData(m);
  const int key = mj_name2id(m, mjOBJ_KEY, "home");
  if (key >= 0) std::memcpy(d->qpos, m->key_qpos + key * m->nq, sizeof(double) * m->nq);
  mj_forward(m, d);
  std::unique_ptr<gproj::Controller> own;
  gproj::LoadedController loaded;
  std::vector<std::string> names = {"posture", "ee", "elbow"};  // (the stack's tasks)
  gproj::Controller* c = nullptr;
  try {
    if (file.empty()) {
      own = paper_stack(argv[1], m, d->qpos);
      c = own.get();
    } else {
      loaded = gproj::load_controller(file);
      if (!loaded.fixed)
        throw std::invalid_argument(file + " holds a floating-base controller; paper_lwr drives the fixed-base LWR "
                                    "(replay runs any controller file on recorded states)");
      c = loaded.fixed.get();
      names = loaded.task_names;
    }
  } catch (const std::exception& e) {
    std::cerr << "paper_lwr: " << e.what() << "\n";
    return 2;
  }
  if (c->nv() != m->nv) {
    std::cerr << "paper_lwr: the controller has " << c->nv() << " joints, the MuJoCo model " << m->nv << "\n";
    return 2;
  }
  const double dt = m->opt.timestep;
  const long cycles = (long)(seconds / dt + 0.5);
  std::vector<double> us;
  us.reserve((size_t)cycles);
  std::map<int, long> codes;
  for (long k = 0; k < cycles; ++k) {
    const double t = k * dt;
    const auto t0 = std::chrono::steady_clock::now();
    const int code = c->step_at(d->qpos, d->qvel, t);  // (a fixed base: MuJoCo's qpos, qvel are Pinocchio's q, v)
    const auto t1 = std::chrono::steady_clock::now();
    us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    ++codes[code];
    for (int j = 0; j < m->nu; ++j) d->ctrl[j] = c->tau[j];
    mj_step(m, d);
  }
  std::vector<double> sorted = us;
  std::sort(sorted.begin(), sorted.end());
  const double median = sorted[sorted.size() / 2], p99 = sorted[(size_t)(0.99 * (sorted.size() - 1))];
  std::printf("paper_lwr (%s): %ld cycles at %.0f Hz; cycle median %.1f us, p99 %.1f us, max %.1f us\n",
              file.empty() ? "stack built in C++" : file.c_str(), cycles, 1.0 / dt, median, p99, sorted.back());
  std::printf("  outcomes:");
  for (const auto& kv : codes) std::printf(" code %d: %ld", kv.first, kv.second);
  std::printf("\n  at the end, the tasks' errors (task units):");
  for (int i = 0, row = 0; i < c->nt(); row += c->task_dim(i), ++i)
    std::printf(" %s %.3g", i < (int)names.size() ? names[(size_t)i].c_str() : "?", c->E.segment(row, c->task_dim(i)).norm());
  std::printf("; status '%s'\n", c->status.c_str());
  mj_deleteData(d);
  mj_deleteModel(m);
  long failed = 0;
  for (const auto& kv : codes) failed += kv.first < 0 ? kv.second : 0;
  return failed ? 1 : 0;
}
