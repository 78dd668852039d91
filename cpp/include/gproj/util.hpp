// Small helpers the compiled core's units share (internal).
#pragma once

#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <string>

#include <Eigen/Core>

namespace gproj {

// A configuration or velocity as Pinocchio's algorithms are instantiated for in its library
// (PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION: extern templates on Eigen::Ref<const VectorXd>):
// passing a VectorXd itself instantiates the whole algorithm again in our translation unit
// (most of the build's time and memory).
inline Eigen::Ref<const Eigen::VectorXd> pin_arg(const Eigen::VectorXd& x) { return Eigen::Ref<const Eigen::VectorXd>(x); }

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

// A cycle's status and message are written into strings whose capacity was reserved at
// construction: appended text that would need more is cut (with "..."), so that writing a
// limited or failed cycle's message allocates nothing in the real-time thread.
constexpr std::size_t kMessageCapacity = 2047, kStatusCapacity = 63;

inline void put(std::string& out, const char* text) {
  const std::size_t room = out.capacity() > out.size() ? out.capacity() - out.size() : 0;
  std::size_t n = std::char_traits<char>::length(text);
  if (n <= room) {
    out.append(text, n);
    return;
  }
  if (room >= 3) {
    out.append(text, room - 3);
    out.append("...");
  }
}

// put() of a printf format
#if defined(__GNUC__)
__attribute__((format(printf, 2, 3)))
#endif
inline void putf(std::string& out, const char* f, ...) {
  char buf[256];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  put(out, buf);
}

}  // namespace gproj
