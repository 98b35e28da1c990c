// Ray queries against the mesh through an Embree BVH (built once per document, O(log n) per
// ray), so finding the face under a point never scans every face.
#pragma once
#include <memory>
#include <optional>
#include <vector>

#include <glm/glm.hpp>

#include "camera.h"
#include "mesh.h"

namespace chameleon {

class RayCaster {
 public:
  explicit RayCaster(const Mesh& mesh);
  ~RayCaster();
  RayCaster(const RayCaster&) = delete;
  RayCaster& operator=(const RayCaster&) = delete;

  struct Hit {
    uint32_t face = kNoFace;
    float t = 0.0f;          // along Ray::dir, 0 at the near plane, 1 at the far plane
    glm::vec3 bary{1, 0, 0}; // weights of the face's corners 0, 1, 2
  };
  // Nearest hit between the near and far planes.
  std::optional<Hit> first_hit(const Ray& ray) const;
  // Every surface the ray crosses, nearest first (at most max_hits).
  std::vector<Hit> all_hits(const Ray& ray, size_t max_hits = 64) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace chameleon
