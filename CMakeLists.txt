cmake_minimum_required(VERSION 3.18)
project(msotq_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

# One source file per topic (voxel, ikdtree, lio, de); bind_*.cpp files hold the bindings.
file(GLOB MSOTQ_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/msotq_core/*.cpp)
pybind11_add_module(_core ${MSOTQ_CORE_SOURCES})
target_include_directories(_core PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/cpp/msotq_core)
target_compile_options(_core PRIVATE -O3 -Wall -Wextra)
# The trot controller must give the Python reference's bits: no fused multiply-adds.
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/cpp/msotq_core/trot.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
install(TARGETS _core DESTINATION msotq)
