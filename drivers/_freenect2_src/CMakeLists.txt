# Builds tunnelbot's libfreenect2 binding (drivers/_freenect2*.so) next to the package sources.
# Driven by scripts/install-kinect.sh:
#   cmake -S drivers/_freenect2_src -B build/_freenect2 -DCMAKE_PREFIX_PATH=<libfreenect2 prefix>
#         -Dpybind11_DIR=$(python -m pybind11 --cmakedir) -DPython_EXECUTABLE=.venv/bin/python
cmake_minimum_required(VERSION 3.15)
project(tunnelbot_freenect2 LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
find_package(pybind11 CONFIG REQUIRED)
find_package(freenect2 CONFIG REQUIRED)  # libfreenect2's own freenect2Config.cmake

pybind11_add_module(_freenect2 _freenect2.cpp)
target_include_directories(_freenect2 PRIVATE ${freenect2_INCLUDE_DIRS})
target_link_libraries(_freenect2 PRIVATE ${freenect2_LIBRARIES})
# libfreenect2's internal headers (installed by scripts/install-kinect.sh) let the replay feed JPEGs
find_path(FREENECT2_INTERNAL_INCLUDE libfreenect2/rgb_packet_processor.h
          PATHS ${freenect2_INCLUDE_DIRS}/libfreenect2-internal
          NO_DEFAULT_PATH)
if(FREENECT2_INTERNAL_INCLUDE)
  target_include_directories(_freenect2 PRIVATE ${FREENECT2_INTERNAL_INCLUDE})
  target_compile_definitions(_freenect2 PRIVATE TB_REPLAY_COLOR=1)
endif()
# the library's directory is baked in (RUNPATH): no LD_LIBRARY_PATH needed at run time
get_filename_component(FREENECT2_LIBDIR "${freenect2_LIBRARY}" DIRECTORY)
set_target_properties(_freenect2 PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/.."
  BUILD_RPATH "${FREENECT2_LIBDIR}"
  INSTALL_RPATH "${FREENECT2_LIBDIR}")
