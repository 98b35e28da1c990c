// Bulk jobs: uploads (parse, validate, Draco-encode a mesh) and exports (pack, encode). They run
// on a thread of their own, at most kMaxJobs queued, so that a stream of them (the sample's
// export is public) never delays anyone's deltas.
#pragma once
#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <variant>

#include "errors.h"
#include "mesh.h"
#include "mesh_io.h"
#include "task_queue.h"
#include "wire_mesh.h"

namespace chameleon {
struct ExportInput;
}

namespace chameleon::service {

class BulkJobs {
 public:
  static constexpr int kMaxJobs = 8;
  BulkJobs();
  ~BulkJobs();  // runs what is queued, then stops
  // Takes a place in the queue; false when kMaxJobs are queued already.
  bool reserve();
  // Runs a job on the bulk thread in a place reserved before; the place is freed after it.
  void run(std::function<void()> job);
  // Frees a reserved place whose job will not run.
  void release() { jobs_.fetch_sub(1); }

 private:
  TaskQueue queue_;
  std::thread thread_;
  std::atomic<int> jobs_{0};
};

// An upload, parsed: the mesh and its Draco bitstream for the MESH message.
struct ParsedUpload {
  Mesh mesh;
  WireMesh wire;  // MESH and LOOK
};
// `filename`'s extension names the format. A broken file is refused with the reason
// (bad_mesh), one over a limit of `limits` with the limit (too_large).
std::variant<ParsedUpload, ServiceError> parse_upload(const std::string& bytes, const std::string& filename,
                                                      const LoadOptions& limits);

// The painted model packed into one atlas: "glb", or "zip" (OBJ + MTL + PNG).
bool export_available();
// What an export asks for besides its format (PROTOCOL.md §9.1): `?max_size=N` (0: the default)
// and `?uv=paintable` (every face gets texture area: ExportOptions::paintable_uvs).
struct ExportRequest {
  int max_size = 0;
  bool paintable_uvs = false;
};
std::variant<std::string, ServiceError> export_package(const ExportInput& in, const std::string& format, ExportRequest req);

}  // namespace chameleon::service
