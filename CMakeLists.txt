cmake_minimum_required(VERSION 3.25)
project(chameleon VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()
# -g costs compile time on Beast; keep the default build lean. assert() stays on unless asked
# (the test command's build checks its contracts; the few asserts cost nothing measurable).
option(CHAMELEON_ASSERTS "Keep assert() in optimised builds" ON)
if(CHAMELEON_ASSERTS)
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2")
else()
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -DNDEBUG")
endif()
option(CHAMELEON_WERROR "Treat warnings as errors (the test command sets it)" OFF)

option(CHAMELEON_TESTS "Build tests" ON)
option(CHAMELEON_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
option(CHAMELEON_FUZZ "Build libFuzzer harnesses (clang)" OFF)
option(CHAMELEON_WITH_EXPORT "Build the exporter (server/export)" ON)
option(CHAMELEON_WITH_NET "Build the server (server/net, server/store)" ON)

add_compile_options(-Wall -Wextra -Wshadow -Wno-unused-parameter)
if(CHAMELEON_WERROR)
  add_compile_options(-Werror)
endif()
if(CHAMELEON_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Threads REQUIRED)
find_package(glm REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(PNG REQUIRED)
find_package(draco REQUIRED)
find_package(embree 3 REQUIRED)
set(OpenGL_GL_PREFERENCE GLVND)
find_package(OpenGL REQUIRED COMPONENTS OpenGL EGL)
find_package(Boost 1.74 REQUIRED)

# Sources are picked up per folder so a new file needs no edit here.
file(GLOB_RECURSE CORE_SOURCES CONFIGURE_DEPENDS server/base/*.cpp server/core/*.cpp server/codec/*.cpp)
add_library(chameleon_core STATIC ${CORE_SOURCES})
target_include_directories(chameleon_core PUBLIC server/base server/core server/codec)
target_link_libraries(chameleon_core PUBLIC glm::glm PRIVATE PNG::PNG embree draco::draco Threads::Threads)

file(GLOB GL_SOURCES CONFIGURE_DEPENDS server/gl/*.cpp)
add_library(chameleon_gl STATIC ${GL_SOURCES})
target_include_directories(chameleon_gl PUBLIC server/gl)
target_compile_definitions(chameleon_gl PRIVATE GL_GLEXT_PROTOTYPES)
target_link_libraries(chameleon_gl PUBLIC chameleon_core PRIVATE OpenGL::OpenGL OpenGL::EGL)

file(GLOB PROTOCOL_SOURCES CONFIGURE_DEPENDS protocol/*.cpp)
add_library(chameleon_protocol STATIC ${PROTOCOL_SOURCES})
target_include_directories(chameleon_protocol PUBLIC protocol)
find_package(ZLIB REQUIRED)
target_link_libraries(chameleon_protocol PUBLIC chameleon_core nlohmann_json::nlohmann_json PRIVATE ZLIB::ZLIB)

file(GLOB EXPORT_SOURCES CONFIGURE_DEPENDS server/export/*.cpp)
if(EXPORT_SOURCES AND CHAMELEON_WITH_EXPORT)
  add_library(chameleon_export STATIC ${EXPORT_SOURCES})
  target_include_directories(chameleon_export PUBLIC server/export)
  target_link_libraries(chameleon_export PUBLIC chameleon_core PRIVATE PNG::PNG draco::draco
                        nlohmann_json::nlohmann_json)
  set(CHAMELEON_HAVE_EXPORT 1)
endif()

# The server, one way: protocol -> store -> service (documents, threads; no sockets, no GL) ->
# net (Beast: HTTP + WebSocket). The app gives the service its renderer (EGL).
file(GLOB NET_SOURCES CONFIGURE_DEPENDS server/net/*.cpp)
if(NET_SOURCES AND CHAMELEON_WITH_NET)
  find_package(SQLite3 REQUIRED)
  find_package(PostgreSQL REQUIRED)  # libpq: the shared store (server/store/pg_store.cpp)
  find_package(CURL REQUIRED)        # the S3 blob store (server/store/s3_blob_store.cpp)
  file(GLOB STORE_SOURCES CONFIGURE_DEPENDS server/store/*.cpp)
  add_library(chameleon_store STATIC ${STORE_SOURCES})
  target_include_directories(chameleon_store PUBLIC server/store)
  target_link_libraries(chameleon_store PUBLIC chameleon_core PRIVATE SQLite::SQLite3 PostgreSQL::PostgreSQL CURL::libcurl ZLIB::ZLIB nlohmann_json::nlohmann_json)

  file(GLOB SERVICE_SOURCES CONFIGURE_DEPENDS server/service/*.cpp)
  add_library(chameleon_service STATIC ${SERVICE_SOURCES})
  target_include_directories(chameleon_service PUBLIC server/service)
  target_link_libraries(chameleon_service PUBLIC chameleon_protocol chameleon_store PRIVATE Threads::Threads)
  if(CHAMELEON_HAVE_EXPORT)
    target_link_libraries(chameleon_service PUBLIC chameleon_export)
  endif()

  add_library(chameleon_net STATIC ${NET_SOURCES})
  target_include_directories(chameleon_net PUBLIC server/net)
  target_compile_definitions(chameleon_net PRIVATE BOOST_ASIO_NO_DEPRECATED BOOST_BEAST_USE_STD_STRING_VIEW)
  target_link_libraries(chameleon_net PUBLIC chameleon_service PRIVATE Boost::headers Threads::Threads)
  set(CHAMELEON_HAVE_NET 1)
endif()

file(GLOB APP_SOURCES CONFIGURE_DEPENDS server/app/*.cpp)
add_executable(chameleon ${APP_SOURCES})
target_link_libraries(chameleon PRIVATE chameleon_protocol chameleon_gl nlohmann_json::nlohmann_json)
if(CHAMELEON_HAVE_EXPORT)
  target_link_libraries(chameleon PRIVATE chameleon_export)
  target_compile_definitions(chameleon PRIVATE CHAMELEON_HAVE_EXPORT=1)
endif()
if(CHAMELEON_HAVE_NET)
  target_link_libraries(chameleon PRIVATE chameleon_net)
  target_compile_definitions(chameleon PRIVATE CHAMELEON_HAVE_NET=1)
endif()

# A WebSocket client for tests and benchmarks (one Beast translation unit, built once).
if(CHAMELEON_HAVE_NET)
  add_library(chameleon_wsclient STATIC tests/support/ws_client.cpp tests/support/client_copy.cpp)
  target_include_directories(chameleon_wsclient PUBLIC tests/support)
  target_compile_definitions(chameleon_wsclient PRIVATE BOOST_ASIO_NO_DEPRECATED BOOST_BEAST_USE_STD_STRING_VIEW)
  target_link_libraries(chameleon_wsclient PUBLIC chameleon_protocol PRIVATE Boost::headers Threads::Threads)
endif()

# Where tests and benches find the shared real meshes (../shared/meshes beside the checkout).
set(CHAMELEON_MESH_DIR "${CMAKE_SOURCE_DIR}/../shared/meshes" CACHE PATH "Test meshes")

if(CHAMELEON_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_library(chameleon_testlib INTERFACE)
  target_compile_definitions(chameleon_testlib INTERFACE
    CHAMELEON_MESH_DIR="${CHAMELEON_MESH_DIR}" CHAMELEON_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    CHAMELEON_BINARY_DIR="${CMAKE_BINARY_DIR}")
  target_include_directories(chameleon_testlib INTERFACE tests tests/support)
  target_link_libraries(chameleon_testlib INTERFACE chameleon_protocol chameleon_gl GTest::gtest_main
                        nlohmann_json::nlohmann_json)
  if(CHAMELEON_HAVE_EXPORT)
    target_link_libraries(chameleon_testlib INTERFACE chameleon_export)
  endif()
  if(CHAMELEON_HAVE_NET)
    target_link_libraries(chameleon_testlib INTERFACE chameleon_net chameleon_wsclient)
  endif()
  # One executable per test file: test_<name>, run by ctest as one test each.
  file(GLOB TEST_SOURCES CONFIGURE_DEPENDS tests/test_*.cpp)
  if(NOT CHAMELEON_HAVE_NET)
    list(FILTER TEST_SOURCES EXCLUDE REGEX "tests/test_(server|store|service|hostile|cluster)[^/]*$")
  endif()
  if(NOT CHAMELEON_HAVE_EXPORT)
    list(FILTER TEST_SOURCES EXCLUDE REGEX "tests/test_export[^/]*$")
  endif()
  # The tests' shared support code (tests/support/*.cpp but the WebSocket client above), compiled
  # once into a library every test binary links (it was compiled again for each of them).
  file(GLOB TEST_SUPPORT CONFIGURE_DEPENDS tests/support/*.cpp)
  list(FILTER TEST_SUPPORT EXCLUDE REGEX "(ws_client|client_copy)[.]cpp$")
  add_library(chameleon_test_support STATIC ${TEST_SUPPORT})
  target_link_libraries(chameleon_test_support PUBLIC chameleon_testlib)
  foreach(src ${TEST_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_link_libraries(${name} PRIVATE chameleon_test_support)
    add_test(NAME ${name} COMMAND ${name} WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
    set_tests_properties(${name} PROPERTIES TIMEOUT 900)
  endforeach()
endif()

file(GLOB BENCH_SOURCES CONFIGURE_DEPENDS bench/bench_*.cpp)
if(NOT CHAMELEON_HAVE_NET)
  list(FILTER BENCH_SOURCES EXCLUDE REGEX "bench/bench_(server|store|load)[^/]*$")
endif()
if(NOT CHAMELEON_HAVE_EXPORT)
  list(FILTER BENCH_SOURCES EXCLUDE REGEX "bench/bench_(pack|export)[^/]*$")
endif()
foreach(src ${BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_compile_definitions(${name} PRIVATE CHAMELEON_MESH_DIR="${CHAMELEON_MESH_DIR}")
  target_link_libraries(${name} PRIVATE chameleon_protocol chameleon_gl nlohmann_json::nlohmann_json)
  if(CHAMELEON_HAVE_EXPORT)
    target_link_libraries(${name} PRIVATE chameleon_export)
  endif()
  if(CHAMELEON_HAVE_NET)
    target_link_libraries(${name} PRIVATE chameleon_net chameleon_wsclient)
  endif()
endforeach()

# Script-driven suites (headless Chromium end-to-end, libFuzzer with sanitizers) run by ctest
# too, so the one test command covers everything. Each prints "N passed, M failed".
if(CHAMELEON_TESTS)
  if(EXISTS ${CMAKE_SOURCE_DIR}/tests/e2e/run.sh AND CHAMELEON_HAVE_NET)
    add_test(NAME e2e_browser COMMAND bash ${CMAKE_SOURCE_DIR}/tests/e2e/run.sh
             WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
    # The suite took 1407 s with two CPU-heavy processes and other builds on the 2 cores (load
    # average 13; ~270 s idle); each test has its own limit against a hang (tests/e2e/run.mjs).
    # 3000 s keeps a full scripts/test.sh on a loaded machine inside CI's 90 minutes.
    set_tests_properties(e2e_browser PROPERTIES TIMEOUT 3000
      ENVIRONMENT "CHAMELEON_BIN=$<TARGET_FILE:chameleon>;CHAMELEON_MESH_DIR=${CHAMELEON_MESH_DIR}")
  endif()
  # The source's size bounds (docs/layout.md): no function in server/ or protocol/ over 200
  # lines, no file over 1300.
  add_test(NAME source_size COMMAND python3 ${CMAKE_SOURCE_DIR}/scripts/check_size.py
           WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  set(CHAMELEON_FUZZ_SECONDS 30 CACHE STRING "Seconds per fuzz harness in the test run (0: skip)")
  if(EXISTS ${CMAKE_SOURCE_DIR}/tests/fuzz/run.sh AND CHAMELEON_FUZZ_SECONDS GREATER 0)
    add_test(NAME fuzz_sanitized COMMAND bash ${CMAKE_SOURCE_DIR}/tests/fuzz/run.sh ${CHAMELEON_FUZZ_SECONDS}
             WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
    set_tests_properties(fuzz_sanitized PROPERTIES TIMEOUT 1800)
  endif()
endif()
