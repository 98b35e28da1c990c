#include "bulk.h"

#include "mesh_io.h"
#include "log.h"
#include "wire_mesh.h"
#include "session_out.h"
#include "wire.h"

#if __has_include("export.h")
#include "export.h"
#define CHAMELEON_SERVICE_EXPORT 1
#endif

namespace chameleon::service {

BulkJobs::BulkJobs() : thread_([this] { queue_.run(); }) {}

BulkJobs::~BulkJobs() {
  queue_.stop();
  if (thread_.joinable()) thread_.join();
}

bool BulkJobs::reserve() {
  if (jobs_.fetch_add(1) >= kMaxJobs) {
    jobs_.fetch_sub(1);
    return false;
  }
  return true;
}

void BulkJobs::run(std::function<void()> job) {
  queue_.push([this, job = std::move(job)] {
    job();
    jobs_.fetch_sub(1);
  });
}

std::variant<ParsedUpload, ServiceError> parse_upload(const std::string& bytes, const std::string& filename,
                                                      const LoadOptions& limits) {
  LoadResult loaded = load_mesh_bytes(bytes, filename, "", limits);
  if (auto* e = std::get_if<MeshError>(&loaded))
    return ServiceError{e->over_limit() ? ErrorCode::too_large : ErrorCode::bad_mesh, e->message()};
  ParsedUpload up;
  up.mesh = std::move(std::get<Mesh>(loaded));
  if (std::string why = validate_mesh(up.mesh); !why.empty()) return ServiceError{ErrorCode::bad_mesh, filename + ": " + why};
  if (up.mesh.faces.empty()) return ServiceError{ErrorCode::bad_mesh, filename + ": the mesh has no faces"};
  std::string err;
  up.wire = encode_wire_mesh(up.mesh, &err, limits.max_texture_pixels);
  if (up.wire.draco->empty()) return ServiceError{ErrorCode::internal, err};
  if (!err.empty()) log::warn(log::Doc{filename}, "%s", err.c_str());
  return up;
}

bool export_available() {
#ifdef CHAMELEON_SERVICE_EXPORT
  return true;
#else
  return false;
#endif
}

std::variant<std::string, ServiceError> export_package(const ExportInput& in, const std::string& format, ExportRequest req) {
#ifdef CHAMELEON_SERVICE_EXPORT
  try {
    ExportOptions eo;
    if (req.max_size > 0) eo.max_size = req.max_size;
    eo.paintable_uvs = req.paintable_uvs;
    eo.layout_only = format == "atlas";
    if (format == "glb" && in.mesh && in.mesh->gltf) {
      Result<std::string> glb = encode_scene_glb(in, eo);
      if (!glb) return ServiceError{ErrorCode::export_failed, glb.error().reason};
      return std::move(*glb);
    }
    const Result<Atlas> atlas = build_atlas(in, eo);
    if (!atlas) return ServiceError{ErrorCode::export_failed, atlas.error().reason};
    const Atlas& a = *atlas;
    if (format == "glb") return encode_glb(in, a, eo);
    if (format == "atlas")  // what an export at this size gets (PROTOCOL.md §9.1)
      return protocol::encode(protocol::AtlasInfo{a.width, a.height, eo.max_size, a.scale, a.patch_count, a.efficiency});
    ObjFiles files = encode_obj(in, a, "model", eo);
    return encode_obj_zip(files, "model");
  } catch (const std::exception& e) {
    return ServiceError{ErrorCode::export_failed, e.what()};
  }
#else
  (void)in;
  (void)format;
  (void)req;
  return ServiceError{ErrorCode::not_implemented, "this build has no exporter"};
#endif
}

}  // namespace chameleon::service
