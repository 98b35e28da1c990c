#include "raycast.h"

#include <embree3/rtcore.h>

#include <cstring>
#include <stdexcept>

namespace chameleon {

struct RayCaster::Impl {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  ~Impl() {
    if (scene) rtcReleaseScene(scene);
    if (device) rtcReleaseDevice(device);
  }
};

namespace {
// One Embree device for the process, shared by every document's scene (Embree objects may be
// used from several threads): a device per document cost a few MB and, past about a thousand
// documents, could not be made at all.
RTCDevice shared_device() {
  static RTCDevice device = rtcNewDevice("threads=1");
  return device;
}
}  // namespace

RayCaster::RayCaster(const Mesh& mesh) : impl_(std::make_unique<Impl>()) {
  impl_->device = shared_device();
  if (!impl_->device) throw std::runtime_error("Embree: rtcNewDevice failed");
  rtcRetainDevice(impl_->device);
  impl_->scene = rtcNewScene(impl_->device);
  rtcSetSceneFlags(impl_->scene, RTC_SCENE_FLAG_ROBUST);
  RTCGeometry geom = rtcNewGeometry(impl_->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0,
                                                        RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                        mesh.positions.size()));
  std::memcpy(v, mesh.positions.data(), mesh.positions.size() * sizeof(glm::vec3));
  auto* idx = static_cast<uint32_t*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0,
                                                             RTC_FORMAT_UINT3, 3 * sizeof(uint32_t),
                                                             mesh.faces.size()));
  std::memcpy(idx, mesh.faces.data(), mesh.faces.size() * sizeof(glm::uvec3));
  rtcCommitGeometry(geom);
  rtcAttachGeometry(impl_->scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(impl_->scene);
}

RayCaster::~RayCaster() = default;

namespace {
bool intersect(RTCScene scene, const Ray& ray, float tnear, RayCaster::Hit& out) {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  rh.ray.org_x = ray.origin.x;
  rh.ray.org_y = ray.origin.y;
  rh.ray.org_z = ray.origin.z;
  rh.ray.dir_x = ray.dir.x;
  rh.ray.dir_y = ray.dir.y;
  rh.ray.dir_z = ray.dir.z;
  rh.ray.tnear = tnear;
  rh.ray.tfar = 1.0f;
  rh.ray.mask = 0xffffffffu;
  rh.ray.flags = 0;
  rh.ray.time = 0.0f;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene, &ctx, &rh);
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return false;
  out.face = rh.hit.primID;
  out.t = rh.ray.tfar;
  out.bary = {1.0f - rh.hit.u - rh.hit.v, rh.hit.u, rh.hit.v};
  return true;
}
}  // namespace

std::optional<RayCaster::Hit> RayCaster::first_hit(const Ray& ray) const {
  Hit h;
  if (!intersect(impl_->scene, ray, 0.0f, h)) return std::nullopt;
  return h;
}

std::vector<RayCaster::Hit> RayCaster::all_hits(const Ray& ray, size_t max_hits) const {
  std::vector<Hit> hits;
  float tnear = 0.0f;
  Hit h;
  while (hits.size() < max_hits && intersect(impl_->scene, ray, tnear, h)) {
    hits.push_back(h);
    // Step past this surface; a relative epsilon keeps coincident layers apart without looping.
    tnear = h.t + std::max(1e-6f, h.t * 1e-5f);
  }
  return hits;
}

}  // namespace chameleon
