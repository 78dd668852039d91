// Every heap allocation of the process counted while `counting` is set: malloc and its kin
// replaced by wrappers of glibc's own allocator (C++'s new calls malloc). Include it in one
// translation unit of a test program only. GPROJ_TRAP_ALLOC=1 in the environment stops the
// program at the first counted allocation (under gdb, `bt` names where it was made).
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdlib>

extern "C" void* __libc_malloc(size_t);
extern "C" void* __libc_calloc(size_t, size_t);
extern "C" void* __libc_realloc(void*, size_t);
extern "C" void __libc_free(void*);
extern "C" void* __libc_memalign(size_t, size_t);

static std::atomic<bool> counting{false};
static std::atomic<long> allocations{0};
static const bool trap_alloc = std::getenv("GPROJ_TRAP_ALLOC") != nullptr;

static inline void count_one() {
  if (counting) {
    ++allocations;
    if (trap_alloc) __builtin_trap();
  }
}

extern "C" void* malloc(size_t n) {
  count_one();
  return __libc_malloc(n);
}
extern "C" void* calloc(size_t a, size_t b) {
  count_one();
  return __libc_calloc(a, b);
}
extern "C" void* realloc(void* p, size_t n) {
  count_one();
  return __libc_realloc(p, n);
}
extern "C" void free(void* p) { __libc_free(p); }
extern "C" int posix_memalign(void** out, size_t align, size_t n) {
  count_one();
  *out = __libc_memalign(align, n);
  return *out ? 0 : 12;
}
extern "C" void* aligned_alloc(size_t align, size_t n) {
  count_one();
  return __libc_memalign(align, n);
}
