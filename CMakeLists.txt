# gproj_qp's compiled core, built by scikit-build-core when the package is installed.
#
# It compiles against the headers and libraries of the Python wheels it runs with:
# Pinocchio (pin / libpinocchio) and Eigen (cmeel-eigen), found through
# their CMake package configs under the build environment's cmeel.prefix. The versions the
# build and the run must share are pinned in pyproject.toml ([build-system] requires and
# [project] dependencies) and checked at import (gproj_qp/core.py).
cmake_minimum_required(VERSION 3.18)
# C is enabled too: a build environment whose C compiler is broken (CC=false) does not
# build the core either, and says so, like one without a C++ compiler.
project(gproj_qp_core LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

# NumPy: its C API reads a cycle's q and dq and makes its result array (numpy's own calls,
# a few tens of nanoseconds, where the buffer protocol and ndarray.copy take hundreds)
find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

# the cmeel prefix of the environment running the build (pip's isolated build env)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE CMEEL_PREFIX
  OUTPUT_STRIP_TRAILING_WHITESPACE
  RESULT_VARIABLE CMEEL_RESULT)
if(NOT CMEEL_RESULT EQUAL 0 OR NOT CMEEL_PREFIX)
  message(FATAL_ERROR "gproj_qp core: 'python -m cmeel cmake' failed; the build needs the cmeel wheels of pyproject.toml")
endif()
list(APPEND CMAKE_PREFIX_PATH "${CMEEL_PREFIX}")

execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT
  OUTPUT_STRIP_TRAILING_WHITESPACE)
find_package(nanobind CONFIG REQUIRED)

find_package(pinocchio 4.1.0 EXACT CONFIG REQUIRED)

# Compile jobs capped by the memory free at configure time: a translation unit on
# Pinocchio's headers peaks at 1-2 GB (its algorithms are not instantiated here: they are
# called on Eigen::Ref arguments, the types libpinocchio instantiates, see gproj/util.hpp's
# pin_arg), so a machine short of memory compiles one at a time instead of swapping.
# GPROJ_COMPILE_JOB_MB overrides the memory budgeted per job [MiB].
set(GPROJ_COMPILE_JOB_MB 2200 CACHE STRING "memory budgeted per compile job [MiB]")
cmake_host_system_information(RESULT _gproj_free_mb QUERY AVAILABLE_PHYSICAL_MEMORY)
math(EXPR _gproj_jobs "${_gproj_free_mb} / ${GPROJ_COMPILE_JOB_MB}")
cmake_host_system_information(RESULT _gproj_cores QUERY NUMBER_OF_LOGICAL_CORES)
if(_gproj_jobs GREATER _gproj_cores)
  set(_gproj_jobs ${_gproj_cores})
endif()
if(_gproj_jobs LESS 1)
  set(_gproj_jobs 1)
endif()
set_property(GLOBAL APPEND PROPERTY JOB_POOLS gproj_compile=${_gproj_jobs})
set(CMAKE_JOB_POOL_COMPILE gproj_compile)
message(STATUS "gproj_qp: at most ${_gproj_jobs} compile jobs at once (${_gproj_cores} cores, ${_gproj_free_mb} MiB free, ${GPROJ_COMPILE_JOB_MB} MiB each)")

# The controller library (cpp/src): a static library, installed with its headers and a
# CMake package (find_package(gproj_qp) from a C++ program: see cpp/examples); the Python
# module links the same library. The core needs Pinocchio alone (its own QP solver).
add_library(gproj_core STATIC
  cpp/src/projector.cpp
  cpp/src/controller.cpp
  cpp/src/limits.cpp
  cpp/src/model_io.cpp
  cpp/src/model_terms.cpp
  cpp/src/api.cpp
  cpp/src/qp_solve.cpp
  cpp/src/tasks.cpp
  cpp/src/timeline.cpp
  cpp/src/wholebody.cpp)
add_library(gproj_qp::core ALIAS gproj_core)
set_target_properties(gproj_core PROPERTIES POSITION_INDEPENDENT_CODE ON OUTPUT_NAME gproj_qp EXPORT_NAME core)
target_compile_features(gproj_core PUBLIC cxx_std_17)
target_include_directories(gproj_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/cpp/include>
  $<INSTALL_INTERFACE:gproj_qp/include>)
target_link_libraries(gproj_core PUBLIC pinocchio::pinocchio_default pinocchio::pinocchio_parsers)
if(DEFINED SKBUILD_PROJECT_VERSION)
  target_compile_definitions(gproj_core PUBLIC GPROJ_QP_VERSION="${SKBUILD_PROJECT_VERSION}")
endif()

nanobind_add_module(_core NB_STATIC NOMINSIZE cpp/bindings/module.cpp)
target_link_libraries(_core PRIVATE gproj_core Python::NumPy)
target_compile_definitions(_core PRIVATE GPROJ_BUILD_TYPE="${CMAKE_BUILD_TYPE}")

# find the wheels' shared libraries (libpinocchio_default, boost) next to the package at run
# time, whether or not pinocchio was imported first
set_target_properties(_core PROPERTIES
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib"
  BUILD_RPATH "${CMEEL_PREFIX}/lib")

# what the core was built against and a digest of the installed library, read and checked
# before the core is imported (gproj_qp/core.py): a damaged or replaced library is refused
if(NOT DEFINED SKBUILD_PROJECT_VERSION)
  set(SKBUILD_PROJECT_VERSION "0.0.0")
endif()
install(TARGETS _core LIBRARY DESTINATION gproj_qp)
install(CODE "
set(GPROJ_SO \"$<TARGET_FILE_NAME:_core>\")
set(GPROJ_VERSION \"${SKBUILD_PROJECT_VERSION}\")
set(GPROJ_PINOCCHIO \"${pinocchio_VERSION}\")
set(GPROJ_COMPILER \"${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}\")
set(GPROJ_BUILD_TYPE \"${CMAKE_BUILD_TYPE}\")
")
install(SCRIPT cpp/build_record.cmake)

# the C++ library: headers, the static library, its CMake package (under the installed
# package: gproj_qp/include, gproj_qp/lib, gproj_qp/lib/cmake/gproj_qp)
install(TARGETS gproj_core EXPORT gproj_qpTargets ARCHIVE DESTINATION gproj_qp/lib)
install(DIRECTORY cpp/include/gproj DESTINATION gproj_qp/include)
install(EXPORT gproj_qpTargets NAMESPACE gproj_qp:: DESTINATION gproj_qp/lib/cmake/gproj_qp)
include(CMakePackageConfigHelpers)
configure_package_config_file(cpp/gproj_qpConfig.cmake.in "${CMAKE_CURRENT_BINARY_DIR}/gproj_qpConfig.cmake"
  INSTALL_DESTINATION gproj_qp/lib/cmake/gproj_qp)
string(REGEX MATCH "^[0-9]+\\.[0-9]+\\.[0-9]+" GPROJ_NUMERIC_VERSION "${SKBUILD_PROJECT_VERSION}")
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/gproj_qpConfigVersion.cmake"
  VERSION "${GPROJ_NUMERIC_VERSION}" COMPATIBILITY ExactVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/gproj_qpConfig.cmake" "${CMAKE_CURRENT_BINARY_DIR}/gproj_qpConfigVersion.cmake"
  DESTINATION gproj_qp/lib/cmake/gproj_qp)
