# C++ programs on gproj_qp's C++ library, built against the installed Python package (a
# project of its own: copy this folder anywhere):
#
#   pip install 'gproj-qp[cpp]'    # Pinocchio's headers and CMake package, CMake
#   cmake -S cpp/examples -B build -DCMAKE_PREFIX_PATH="$(python -m gproj_qp.cmake)" \
#         -DMUJOCO_DIR="$(python -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')"
#   cmake --build build -j2 && (cd build && ctest --output-on-failure)
#
# paper_lwr: the paper's LWR stack built in C++ (or a controller file the Python package
# wrote), driven at 1 kHz by MuJoCo's C API (the mujoco wheel's headers and library),
# printing the cycle's median, p99 and max; replay: an exported controller on recorded
# states, its torques printed (the test compares them with the Python API's); test_api: the
# API's checks and no allocation in a cycle.
cmake_minimum_required(VERSION 3.18)
project(gproj_qp_examples LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(gproj_qp CONFIG REQUIRED)

add_executable(replay replay.cpp)
target_link_libraries(replay PRIVATE gproj_qp::core)

add_executable(test_api test_api.cpp)
target_link_libraries(test_api PRIVATE gproj_qp::core)

# MuJoCo's C API from the mujoco wheel (it ships include/ and libmujoco.so.*, no CMake package)
set(MUJOCO_DIR "" CACHE PATH "the mujoco Python package's folder (its include/ and libmujoco.so.*)")
file(GLOB MUJOCO_LIB "${MUJOCO_DIR}/libmujoco.so.*")
if(MUJOCO_DIR AND MUJOCO_LIB AND EXISTS "${MUJOCO_DIR}/include/mujoco/mujoco.h")
  list(GET MUJOCO_LIB 0 MUJOCO_LIB)
  add_executable(paper_lwr paper_lwr.cpp)
  target_include_directories(paper_lwr PRIVATE "${MUJOCO_DIR}/include")
  target_link_libraries(paper_lwr PRIVATE gproj_qp::core "${MUJOCO_LIB}")
  set_target_properties(paper_lwr PROPERTIES BUILD_RPATH "${MUJOCO_DIR}")
else()
  message(WARNING "MUJOCO_DIR does not hold MuJoCo's headers and library: paper_lwr is not built")
endif()

enable_testing()
# GPROJ_EXAMPLE_DATA: a folder with lwr4.xml and, per recorded run NAME, NAME.gpc (a controller
# gproj_qp.export_controller wrote), NAME.states.txt and NAME.torques.txt (the Python API's
# torques on those states): tests/test_cpp_library.py writes one
set(GPROJ_EXAMPLE_DATA "" CACHE PATH "a folder with lwr4.xml and recorded runs NAME.gpc, NAME.states.txt, NAME.torques.txt")
if(GPROJ_EXAMPLE_DATA)
  add_test(NAME api COMMAND test_api "${GPROJ_EXAMPLE_DATA}/lwr4.xml")
  file(GLOB RUNS "${GPROJ_EXAMPLE_DATA}/*.gpc")
  foreach(run ${RUNS})
    get_filename_component(name "${run}" NAME_WE)
    add_test(NAME replay_${name} COMMAND replay "${run}" "${GPROJ_EXAMPLE_DATA}/${name}.states.txt"
                                          --expect "${GPROJ_EXAMPLE_DATA}/${name}.torques.txt" --no-alloc)
  endforeach()
  if(TARGET paper_lwr)
    add_test(NAME paper_lwr COMMAND paper_lwr "${GPROJ_EXAMPLE_DATA}/lwr4.xml" --seconds 2)
  endif()
endif()
