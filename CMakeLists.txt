cmake_minimum_required(VERSION 3.25)
project(voxcast VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(VOXCAST_BUILD_TESTS "Build the GoogleTest suites" ON)
option(VOXCAST_BUILD_BENCH "Build the benchmarks" ON)
option(VOXCAST_BUILD_FUZZERS "Build libFuzzer targets (needs clang)" OFF)

# Binaries land directly in build/ (DESIGN.md contracts: build/voxcast, build/voxcast-server).
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})

# Every dependency comes from Debian 12 packages (deploy/install-deps.sh).
find_package(absl CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(DCMTK CONFIG REQUIRED)
# Debian's NIFTIConfig.cmake points at /usr/lib instead of the multiarch directory, so
# nifticlib is found by hand.
find_path(NIFTI_INCLUDE_DIR nifti2_io.h PATH_SUFFIXES nifti REQUIRED)
find_library(NIFTI2_LIBRARY nifti2 REQUIRED)
find_library(ZNZ_LIBRARY znz REQUIRED)
add_library(voxcast_nifticlib INTERFACE)
target_include_directories(voxcast_nifticlib INTERFACE ${NIFTI_INCLUDE_DIR})
target_link_libraries(voxcast_nifticlib INTERFACE ${NIFTI2_LIBRARY} ${ZNZ_LIBRARY} m)
find_package(ZLIB REQUIRED)
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
find_package(OpenEXR CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(Threads REQUIRED)
find_package(SQLite3 REQUIRED)
# PACS over DICOMweb (server/pacs/dicomweb_client.h).
find_package(CURL REQUIRED)
find_package(LibXml2 REQUIRED)  # S3 listings and error documents (server/store)
find_package(prometheus-cpp CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)
pkg_check_modules(OPENJP2 REQUIRED IMPORTED_TARGET libopenjp2)
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)
# WebP frames (server/render/image_io.h).
pkg_check_modules(WEBP REQUIRED IMPORTED_TARGET libwebp)
# Text burned into frames (server/render/overlay.h): orientation letters, scale bar, LOSSY.
find_package(Freetype REQUIRED)
# Peer codecs for the codec benchmark (server/bench/codec_peers.h): JPEG-LS and zfp.
find_package(charls CONFIG REQUIRED)
find_package(zfp CONFIG REQUIRED)
pkg_check_modules(OSMESA REQUIRED IMPORTED_TARGET osmesa)
set(OpenGL_GL_PREFERENCE GLVND)
find_package(OpenGL REQUIRED COMPONENTS OpenGL EGL)

add_compile_options(-Wall -Wextra -Wno-unused-parameter -Wno-sign-compare)

add_subdirectory(proto)
add_subdirectory(common)
add_subdirectory(server)
add_subdirectory(client)

if(VOXCAST_BUILD_TESTS)
  enable_testing()
  find_package(GTest CONFIG REQUIRED)
  add_subdirectory(tests)
endif()
