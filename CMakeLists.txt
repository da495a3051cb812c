cmake_minimum_required(VERSION 3.18...3.31)
project(nav_tune LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module ${SKBUILD_SABI_COMPONENT} REQUIRED)

# nanobind and Eigen both come from PyPI (build requirements in pyproject.toml).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
# cmeel-eigen installs a CMake prefix "cmeel.prefix" beside site-packages of
# whichever environment holds the build requirements; look for it on sys.path.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
          "import sys, pathlib; print(next((str(pathlib.Path(p) / 'cmeel.prefix') for p in sys.path if (pathlib.Path(p) / 'cmeel.prefix').is_dir()), ''))"
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE _cmeel_prefix)
list(APPEND CMAKE_PREFIX_PATH "${_cmeel_prefix}")
find_package(Eigen3 3.4 CONFIG REQUIRED)

# NOMINSIZE: nanobind compiles with -Os by default (smaller bindings); the fixed-size
# Eigen code of the EKF replay runs ~3x slower at -Os than at -O3.
nanobind_add_module(_native STABLE_ABI NB_STATIC NOMINSIZE cpp/src/native.cpp)
target_include_directories(_native PRIVATE cpp/include)
target_link_libraries(_native PRIVATE Eigen3::Eigen)
target_compile_options(_native PRIVATE -Wall -Wextra -Wpedantic)

# Optional: compile for the build machine's CPU (AVX2/FMA/AVX-512 where present). Faster
# EKF replay, but the wheel then runs only on CPUs with the same instruction sets, and
# FMA contraction changes the last bits of the results (still deterministic per build).
option(NAV_TUNE_NATIVE_ARCH "Compile _native with -march=native" OFF)
if(NAV_TUNE_NATIVE_ARCH)
  target_compile_options(_native PRIVATE -march=native)
endif()

# The same module built a second time for x86-64-v3 CPUs (AVX2 + FMA: Intel Haswell and
# AMD Zen on): the EKF replay runs ~20 % faster there (bench/bench_replay.py).
# nav_tune.replay.kernel loads it when the CPU has those instructions (_native tells) and
# falls back to _native otherwise, so the wheel still runs on any x86-64. Its C++
# namespace is renamed (nav_tune → nav_tune_x86_64_v3) so that its types are distinct C++
# types: nanobind registers bound classes by C++ type, shared across modules.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-march=x86-64-v3 NAV_TUNE_HAS_X86_64_V3)
if(NAV_TUNE_HAS_X86_64_V3 AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$"
   AND NOT NAV_TUNE_NATIVE_ARCH)
  nanobind_add_module(_native_x86_64_v3 STABLE_ABI NB_STATIC NOMINSIZE cpp/src/native.cpp)
  target_include_directories(_native_x86_64_v3 PRIVATE cpp/include)
  target_link_libraries(_native_x86_64_v3 PRIVATE Eigen3::Eigen)
  target_compile_options(_native_x86_64_v3 PRIVATE -Wall -Wextra -Wpedantic -march=x86-64-v3)
  target_compile_definitions(_native_x86_64_v3 PRIVATE nav_tune=nav_tune_x86_64_v3
                                                       NAV_TUNE_MODULE=_native_x86_64_v3)
  # GCC's generic tuning copies objects (Eigen vectors, records) in 128-bit moves; read
  # back as 256-bit packets, such a copy cannot be forwarded from the store buffer and the
  # load stalls. 256-bit moves match the packets (~5 % of the replay; GCC 12+).
  check_cxx_compiler_flag("-march=x86-64-v3 -mmove-max=256 -mstore-max=256"
                          NAV_TUNE_HAS_MOVE_MAX)
  if(NAV_TUNE_HAS_MOVE_MAX)
    target_compile_options(_native_x86_64_v3 PRIVATE -mmove-max=256 -mstore-max=256)
  endif()
  install(TARGETS _native_x86_64_v3 LIBRARY DESTINATION nav_tune)
endif()

install(TARGETS _native LIBRARY DESTINATION nav_tune)
# The C++ headers ship inside the wheel so flight code can compile the exact
# code that was tested (nav_tune.get_include()).
install(DIRECTORY cpp/include/ DESTINATION nav_tune/include)
