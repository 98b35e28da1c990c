# libFuzzer harnesses (clang only), a standalone project so the main build (g++) is untouched:
#   cmake -S tests/fuzz -B build-fuzz -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang
#   cmake --build build-fuzz -j2
# or simply tests/fuzz/run.sh [SECONDS_PER_HARNESS].
# Only the sources the decoders need are compiled (no GL, EGL, Embree, Beast).
cmake_minimum_required(VERSION 3.20)
project(chameleon_fuzz LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "libFuzzer harnesses need clang: -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Fuzz CACHE STRING "" FORCE)
endif()
# -O1 -g: the usual fuzzing trade-off (readable stacks, decent speed); assertions stay on.
set(CMAKE_CXX_FLAGS_FUZZ "-O1 -g")
set(CMAKE_C_FLAGS_FUZZ "-O1 -g")

get_filename_component(ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)

find_package(glm REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(PNG REQUIRED)
find_package(draco REQUIRED)

set(SAN -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
# Third-party header code excluded from single UBSan checks (see the file).
set(IGNORE -fsanitize-ignorelist=${CMAKE_CURRENT_SOURCE_DIR}/ubsan_ignore.txt)
# Library code: instrumented for coverage and sanitizers, without libFuzzer's main.
add_compile_options(${SAN} ${IGNORE} -fsanitize=fuzzer-no-link -Wall -Wno-unused-parameter)
add_link_options(${SAN})

# Draco ships a non-instrumented library; its headers are used from ours only.
if(TARGET draco::draco)
  set(DRACO_LIB draco::draco)
else()
  set(DRACO_LIB ${DRACO_LIBRARIES})
  include_directories(${DRACO_INCLUDE_DIRS})
endif()

add_library(fuzz_protocol_lib STATIC ${ROOT}/protocol/ops_json.cpp ${ROOT}/protocol/session.cpp
            ${ROOT}/protocol/session_out.cpp ${ROOT}/protocol/wire.cpp ${ROOT}/server/core/ops.cpp ${ROOT}/server/core/patch.cpp
            ${ROOT}/server/codec/png_codec.cpp ${ROOT}/server/codec/draco_codec.cpp ${ROOT}/server/base/file.cpp)
target_include_directories(fuzz_protocol_lib PRIVATE ${ROOT}/server/codec ${DRACO_INCLUDE_DIRS})
target_include_directories(fuzz_protocol_lib PUBLIC ${ROOT}/protocol ${ROOT}/server/base ${ROOT}/server/core)
target_link_libraries(fuzz_protocol_lib PUBLIC glm::glm nlohmann_json::nlohmann_json PRIVATE PNG::PNG ${DRACO_LIB})

add_library(fuzz_mesh_lib STATIC
  ${ROOT}/server/core/mesh_io.cpp ${ROOT}/server/core/mesh_io_gltf.cpp ${ROOT}/server/core/mesh.cpp
  ${ROOT}/server/codec/png_codec.cpp ${ROOT}/server/base/file.cpp)
target_include_directories(fuzz_mesh_lib PUBLIC ${ROOT}/server/base ${ROOT}/server/core ${ROOT}/server/codec)
target_link_libraries(fuzz_mesh_lib PUBLIC glm::glm PRIVATE nlohmann_json::nlohmann_json PNG::PNG ${DRACO_LIB})

function(fuzz_harness name)
  add_executable(${name} ${name}.cpp)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${name} PRIVATE ${ARGN})
endfunction()

fuzz_harness(fuzz_protocol fuzz_protocol_lib)
foreach(fmt obj ply gltf stl)
  fuzz_harness(fuzz_${fmt} fuzz_mesh_lib)
  target_sources(fuzz_${fmt} PRIVATE mesh_check.h)
endforeach()

# Binary wire decoders + PNG codec (client side of MESH / PATCH / FACES messages).
add_library(fuzz_wire_lib STATIC ${ROOT}/protocol/wire.cpp ${ROOT}/server/core/patch.cpp ${ROOT}/server/codec/png_codec.cpp ${ROOT}/server/codec/draco_codec.cpp
            ${ROOT}/server/base/file.cpp)
target_include_directories(fuzz_wire_lib PUBLIC ${ROOT}/protocol ${ROOT}/server/base ${ROOT}/server/core ${ROOT}/server/codec)
target_link_libraries(fuzz_wire_lib PUBLIC glm::glm PRIVATE PNG::PNG ${DRACO_LIB})
fuzz_harness(fuzz_wire fuzz_wire_lib)
