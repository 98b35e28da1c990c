// Memory and start-up against the number of stored documents (docs/deploy.md "On a network"):
// start-up time of a Hub over a SQLite store holding 1 and N documents, lazily (the default) and
// rebuilding every one (--check-at-start); resident memory per open document, and the service's
// estimate of it (DocHost::memory_bytes). Prints one JSON object.
//
//   bench_memory [--documents N] [--mesh-dir DIR]
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <variant>
#include <vector>

#include <nlohmann/json.hpp>

#include "egl_renderer.h"
#include "hub.h"

using namespace chameleon;
using namespace chameleon::service;
using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

namespace {

size_t rss_bytes() {
  std::ifstream f("/proc/self/statm");
  size_t pages = 0, resident = 0;
  f >> pages >> resident;
  return resident * size_t(sysconf(_SC_PAGESIZE));
}

double ms(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

std::unique_ptr<Hub> open(const fs::path& dir, bool check_all, double* took) {
  HubOptions o;
  o.data_dir = dir.string();
  o.restore_at_start = check_all;
  std::string err;
  const auto t0 = Clock::now();
  auto hub = Hub::create(o, EglRenderer::factory(), &err);
  *took = ms(t0);
  if (!hub) {
    std::fprintf(stderr, "bench_memory: %s\n", err.c_str());
    std::exit(1);
  }
  return hub;
}

// A store with `n` copies of `mesh`; their ids.
std::vector<std::string> fill(const fs::path& dir, const std::string& mesh, int n) {
  double took;
  auto hub = open(dir, false, &took);
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i) {
    auto r = hub->create_document_from_file(mesh);
    if (auto* e = std::get_if<ServiceError>(&r)) {
      std::fprintf(stderr, "bench_memory: %s\n", e->reason.c_str());
      std::exit(1);
    }
    ids.push_back(std::get<DocInfo>(r).id);
  }
  return ids;
}

}  // namespace

int main(int argc, char** argv) {
  int n = 200;
  std::string mesh_dir = CHAMELEON_MESH_DIR;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--documents") && i + 1 < argc) n = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--mesh-dir") && i + 1 < argc) mesh_dir = argv[++i];
    else {
      std::fprintf(stderr, "usage: bench_memory [--documents N] [--mesh-dir DIR]\n");
      return 2;
    }
  }
  const fs::path root = fs::temp_directory_path() / ("chameleon-bench-memory-" + std::to_string(getpid()));
  fs::remove_all(root);
  json out;
  out["mesh_for_startup"] = "bunny-npm-lowres.obj";
  // Memory first, in a process that has not yet freed anything (freed heap is reused and hides growth).
  // Resident memory per open document: K stored copies opened one after the other.
  json per = json::array();
  for (const char* mesh : {"armadillo-50k.obj", "gltf/DamagedHelmet.glb"}) {
    const int k = 6;
    const fs::path dir = root / (std::string("rss-") + fs::path(mesh).stem().string());
    fs::create_directories(dir);
    auto ids = fill(dir, mesh_dir + "/" + mesh, k);
    double took;
    auto hub = open(dir, false, &took);
    hub->info(ids[0]);  // the first open pays for GL shaders and caches: not counted
    hub->drain();
    const size_t before = rss_bytes();
    for (int i = 1; i < k; ++i) hub->info(ids[size_t(i)]);
    hub->drain();
    const size_t after = rss_bytes();
    per.push_back({{"mesh", mesh},
                   {"rss_per_open_document_mib", double(after - before) / double(k - 1) / double(1 << 20)},
                   {"documents_in_memory", hub->documents_in_memory()}});
  }
  out["rss"] = per;
  json startup = json::array();
  for (int count : {1, n}) {
    const fs::path dir = root / ("store" + std::to_string(count));
    fs::create_directories(dir);
    fill(dir, mesh_dir + "/bunny-npm-lowres.obj", count);
    double lazy = 0, all = 0;
    open(dir, false, &lazy).reset();
    open(dir, true, &all).reset();
    startup.push_back({{"stored_documents", count}, {"startup_ms", lazy}, {"startup_check_at_start_ms", all}});
  }
  out["startup"] = startup;
  fs::remove_all(root);
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}
