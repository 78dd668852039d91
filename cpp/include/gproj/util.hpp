// Small helpers the compiled core's units share (internal).
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

namespace gproj {

inline double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

inline bool all_finite(const double* a, long n) {
  for (long k = 0; k < n; ++k)
    if (!std::isfinite(a[k])) return false;
  return true;
}

inline std::string fmt(const char* f, double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, x);
  return buf;
}

}  // namespace gproj
