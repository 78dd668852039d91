// replay CONTROLLER.gpc STATES.txt [--expect TORQUES.txt] [--out TORQUES.txt] [--no-alloc]
//
// A controller the Python package wrote (gproj_qp.export_controller), fixed-base or floating,
// run on recorded states: each line of STATES.txt is "t q_1 .. q_nq v_1 .. v_nv" (s; rad, m
// and the base's unit quaternion x y z w; rad/s, m/s). Each cycle's torque [N m] and status
// are printed, "tau_1 .. tau_n | status" (or written to --out). With --expect (lines of the
// same form, from the Python API), exit 1 if any torque differs by more than 1e-9 N m or any
// status differs. With --no-alloc, exit 1 if a cycle after the first 10 allocated memory.
// The cycles' median, p99 and max [us] are printed at the end (on stderr when the torques go
// to stdout). Exit 2 if a file is refused.
#include <gproj/api.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "count_alloc.hpp"

namespace {

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r") - a + 1);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: replay CONTROLLER.gpc STATES.txt [--expect TORQUES.txt] [--out TORQUES.txt] [--no-alloc]\n";
    return 2;
  }
  std::string expect, outpath;
  bool no_alloc = false;
  for (int k = 3; k < argc; ++k) {
    const std::string flag = argv[k];
    if (flag == "--no-alloc") {
      no_alloc = true;
    } else if ((flag == "--expect" || flag == "--out") && k + 1 < argc) {
      (flag == "--expect" ? expect : outpath) = argv[++k];
    } else {
      std::cerr << "replay: unknown option or missing value: " << flag << "\n";
      return 2;
    }
  }
  try {
    gproj::LoadedController lc = gproj::load_controller(argv[1]);
    const int nq = lc.fixed ? lc.fixed->nv() : lc.floating->nq();
    const int nv = lc.fixed ? lc.fixed->nv() : lc.floating->nv();
    const gproj::Vec& tau = lc.fixed ? lc.fixed->tau : lc.floating->tau;
    const std::string& status = lc.fixed ? lc.fixed->status : lc.floating->status;
    std::ifstream states(argv[2]);
    if (!states) throw std::invalid_argument(std::string("cannot open ") + argv[2]);
    std::ifstream want;
    if (!expect.empty()) {
      want.open(expect);
      if (!want) throw std::invalid_argument("cannot open " + expect);
    }
    std::ofstream out;
    if (!outpath.empty()) {
      out.open(outpath);
      if (!out) throw std::invalid_argument("cannot write " + outpath);
    }
    std::vector<double> us;  // each cycle's time [us]
    std::vector<double> q(nq), v(nv);
    double t = 0.0, worst = 0.0;
    int cycles = 0, status_mismatch = 0;
    long n_alloc = 0;
    std::string line;
    while (std::getline(states, line)) {
      if (trim(line).empty()) continue;
      std::istringstream in(line);
      in >> t;
      for (auto& x : q) in >> x;
      for (auto& x : v) in >> x;
      std::string extra;
      if (!in || (in >> extra))
        throw std::invalid_argument("states line " + std::to_string(cycles + 1) + ": expected t, q (" +
                                    std::to_string(nq) + "), v (" + std::to_string(nv) + "): " +
                                    std::to_string(1 + nq + nv) + " numbers");
      allocations = 0;
      counting = cycles >= 10;
      const auto t0 = std::chrono::steady_clock::now();
      if (lc.fixed)
        lc.fixed->step_at(q.data(), v.data(), t);
      else
        lc.floating->step_at(q.data(), v.data(), t, 0.0);
      const auto t1 = std::chrono::steady_clock::now();
      counting = false;
      us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
      n_alloc += allocations;
      std::ostringstream row;
      row.precision(17);
      for (int j = 0; j < tau.size(); ++j) row << (j ? " " : "") << tau[j];
      row << " | " << status;
      if (out) out << row.str() << '\n';
      if (!expect.empty()) {
        std::string wline;
        if (!std::getline(want, wline)) throw std::invalid_argument("the expected torques end before the states");
        const auto bar = wline.find('|');
        if (bar == std::string::npos) throw std::invalid_argument("an expected line has no '| status'");
        std::istringstream w(wline.substr(0, bar));
        for (int j = 0; j < tau.size(); ++j) {
          double x = 0.0;
          if (!(w >> x)) throw std::invalid_argument("an expected line has fewer torques than the controller");
          worst = std::max(worst, std::fabs(x - tau[j]));
        }
        if (trim(wline.substr(bar + 1)) != status) {
          if (status_mismatch < 5)
            std::fprintf(stderr, "cycle %d (t = %.4f s): status '%s', the Python API's '%s'\n", cycles, t,
                         status.c_str(), trim(wline.substr(bar + 1)).c_str());
          ++status_mismatch;
        }
      } else if (!out) {
        std::cout << row.str() << '\n';
      }
      ++cycles;
    }
    int rc = 0;
    if (!us.empty()) {
      std::sort(us.begin(), us.end());
      std::fprintf(expect.empty() && outpath.empty() ? stderr : stdout,
                   "replay: cycle median %.1f us, p99 %.1f us, max %.1f us over %zu cycles\n", us[us.size() / 2],
                   us[(size_t)(0.99 * (us.size() - 1))], us.back(), us.size());
    }
    if (!expect.empty()) {
      std::printf("replay: %d cycles, largest torque difference from the Python API %.3g N m, %d statuses differ\n",
                  cycles, worst, status_mismatch);
      if (!(worst <= 1e-9 && status_mismatch == 0 && cycles > 0)) rc = 1;
    }
    if (no_alloc) {
      std::printf("replay: %ld allocations in the cycles after the first 10\n", n_alloc);
      if (n_alloc != 0) rc = 1;
    }
    return rc;
  } catch (const std::exception& e) {
    std::cerr << "replay: " << e.what() << "\n";
    return 2;
  }
}
