// test_api LWR4.xml: the C++ API's checks, and no allocation in a cycle (after its first
// ones) in each mode, limits far and binding. Exit 0 when every check holds.
#include <gproj/api.hpp>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "count_alloc.hpp"

namespace {

int failures = 0;
void check(bool ok, const std::string& what) {
  std::printf("%s  %s\n", ok ? "ok    " : "FAILED", what.c_str());
  failures += !ok;
}
bool throws(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::exception&) {
    return true;
  }
  return false;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: test_api LWR4.xml\n");
    return 2;
  }
  const std::string xml = argv[1];
  // priority matrices: alpha[i * nt + j] = 1 where j is strictly above i
  const std::vector<std::string> names = {"posture", "ee", "elbow"};
  const auto A = gproj::priority_matrix(names, "posture > ee > elbow");
  check(A == std::vector<double>({0, 0, 0, 1, 0, 0, 1, 1, 0}), "a chain is a strict ladder");
  const auto N = gproj::priority_matrix({"1", "2", "3", "4"}, "1 > 2, 3 > 4; 2 > 4");
  check(N[1 * 4 + 0] == 1 && N[3 * 4 + 2] == 1 && N[3 * 4 + 1] == 1 && N[3 * 4 + 0] == 0 && N[2 * 4 + 0] == 0,
        "a network: chains, not their transitive closure");
  check(throws([&] { gproj::priority_matrix(names, "ee > wrist"); }), "an unknown task is refused");
  check(throws([&] { gproj::priority_matrix(names, "ee > elbow, elbow > ee"); }), "a strict cycle is refused");
  check(throws([&] { gproj::load_model("/nonexistent.urdf"); }), "a missing model file is refused");
  check(throws([&] { gproj::load_model(xml + ".stl"); }), "a file that is not URDF or MJCF is refused");
  auto model = gproj::load_model(xml);
  check(model->nv == 7, "the LWR's MJCF: 7 joints");
  check(throws([&] { gproj::position_task(*model, "wrist"); }), "an unknown frame is refused");
  const std::vector<gproj::TaskSpec> tasks = {gproj::posture_task(*model), gproj::position_task(*model, "ee"),
                                              gproj::position_task(*model, "elbow")};
  const double home[7] = {0, -0.6981317, 0, 1.3962634, 0, -1.0471976, 0};
  const double ee[3] = {0.6762, 0.0470, 0.3781}, elbow[3] = {0.0866, 0.0, 0.7010};
  const std::vector<double> zero(7, 0.0);
  for (int mode : {gproj::kAnalytical, gproj::kWrench, gproj::kDynamics}) {
    for (double scale : {1.0, 0.15}) {  // limits far, and binding (the QP solved)
      gproj::Vec tau(7);
      tau << 176, 176, 100, 100, 100, 38, 38;
      gproj::Vec damping(7);
      damping << 4, 4, 2, 2, 1, 1, 1;
      gproj::Options o = gproj::qp_options(*model, mode, scale * tau, damping, 1e-3);
      gproj::Controller c(model, tasks, o);
      c.set_gains(0, gproj::diagonal(7, 5.0), gproj::diagonal(7, 0.01), gproj::diagonal(7, 9.0),
                  gproj::diagonal(7, 6.0));
      for (int i = 1; i <= 2; ++i)
        c.set_gains(i, gproj::diagonal(3, 300.0), gproj::diagonal(3, 80.0), gproj::diagonal(3, 100.0),
                    gproj::diagonal(3, 20.0));
      if (mode == gproj::kAnalytical)
        check(throws([&] { c.set_gains(1, gproj::diagonal(2, 1.0), gproj::diagonal(2, 1.0)); }),
              "a gain of another size is refused");
      c.set_target(0, home, zero.data(), zero.data());
      c.set_target(1, ee, zero.data(), zero.data());
      c.set_target(2, elbow, zero.data(), zero.data());
      const auto A1 = gproj::priority_matrix(names, "ee > elbow > posture");
      c.timeline.set_priority(A.data());
      c.timeline.add_transition(0.5, 1.5, A.data(), A1.data());
      double q[7], v[7];
      auto state = [&](int k) {  // a smooth path around home
        for (int j = 0; j < 7; ++j) {
          q[j] = home[j] + 0.3 * std::sin(0.002 * k + j);
          v[j] = 0.6 * std::cos(0.002 * k + j);
        }
      };
      int solved = 0, failed = 0;
      for (int k = 0; k < 300; ++k) {  // the first cycles: warm starts, the active sets' sizes
        state(k);
        c.step_at(q, v, 1e-3 * k);
      }
      allocations = 0;
      counting = true;
      for (int k = 300; k < 2300; ++k) {
        state(k);
        c.set_target(1, ee, zero.data(), zero.data());  // (a target streamed from the real-time thread)
        const int code = c.step_at(q, v, 1e-3 * k);
        solved += code >= 1;
        failed += code < 0;
      }
      counting = false;
      const long n_alloc = allocations;
      check(n_alloc == 0 && failed == 0,
            "mode " + std::to_string(mode) + ", torque limits x" + std::to_string(scale) + ": 2000 cycles (" +
                std::to_string(solved) + " QP solves), " + std::to_string(n_alloc) + " allocations, " +
                std::to_string(failed) + " failed");
      // failed cycles, each the first of its kind: a non-finite state, a non-finite target
      const double nan = std::numeric_limits<double>::quiet_NaN(), bad[3] = {nan, 0.0, 0.0};
      state(2300);
      const double q0 = q[0];
      allocations = 0;
      counting = true;
      q[0] = nan;
      const int code_state = c.step_at(q, v, 2.3);
      q[0] = q0;
      c.set_target(1, bad, zero.data(), zero.data());
      const int code_task = c.step_at(q, v, 2.301);
      counting = false;
      check(code_state == gproj::kNonFiniteState && code_task == gproj::kNonFiniteCommand && allocations == 0,
            "mode " + std::to_string(mode) + ": failed cycles (codes " + std::to_string(code_state) + ", " +
                std::to_string(code_task) + ") flagged, " + std::to_string((long)allocations) + " allocations");
      if (mode != gproj::kAnalytical && scale < 1.0) check(solved > 100, "the binding limits made the QP solve");
      c.set_target(1, ee, zero.data(), zero.data());
      allocations = 0;
      counting = true;
      const int code_time = c.step_at(q, v, nan);  // a clock gone wrong
      counting = false;
      const int code_after = c.step_at(q, v, 2.302);
      check(code_time == gproj::kNonFiniteState && c.status != "non-finite time" && code_after >= 0 && allocations == 0,
            "mode " + std::to_string(mode) + ": a non-finite time fails the cycle (code " + std::to_string(code_time) +
                "), the next one runs");
      if (mode != gproj::kAnalytical && scale < 1.0) {
        // a limited cycle, the first of its kind: j2 past its stop and still moving out, its
        // bounds beyond what the torque limits can reach (certified infeasible, relaxed)
        c.set_target(1, ee, zero.data(), zero.data());
        state(2400);
        q[1] = model->upperPositionLimit[1] + 0.2;
        v[1] = 2.0;
        allocations = 0;
        counting = true;
        const int code_limited = c.step_at(q, v, 2.4);
        counting = false;
        check(code_limited == gproj::kLimited && allocations == 0 && c.message.find("missed by") != std::string::npos,
              "mode " + std::to_string(mode) + ": a limited cycle (code " + std::to_string(code_limited) + "), " +
                  std::to_string((long)allocations) + " allocations: " + c.message.substr(0, 80));
      }
    }
  }
  std::printf("%s\n", failures ? "test_api: FAILED" : "test_api: every check holds");
  return failures ? 1 : 0;
}
