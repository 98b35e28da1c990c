// Wire framing of the session protocol (protocol/PROTOCOL.md §9.3): the 16-byte binary header and
// the MESH (Draco bytes from server/codec/draco_codec.h), PATCH (PNG) and FACES (face entries)
// messages. No sockets here, no Beast.
//
// Encoders assert on misuse only; the decoders (parse_header, decode_*) are safe on untrusted
// input: they return nullopt / an error string and never read out of bounds.
#pragma once
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <glm/glm.hpp>

#include "document.h"
#include "mesh.h"
#include "render_api.h"

namespace chameleon::protocol {

constexpr int kSessionVersion = 3;     // "v" of the welcome message
constexpr uint8_t kBinaryVersion = 1;  // byte 2 of every binary header
constexpr size_t kHeaderBytes = 16;
constexpr size_t kFaceBytes = 44;  // per face in FACES: u32 face, u32 patch, 6 f32 uv, 3 f32 q

enum class Kind : uint8_t { Mesh = 1, Patch = 2, Faces = 3, Edges = 4, Look = 5 };

// One outgoing WebSocket message, shared immutable between every connection it goes to.
struct Frame {
  std::string bytes;
  bool binary = false;
};
using FramePtr = std::shared_ptr<const Frame>;
inline FramePtr text_frame(std::string s) { return std::make_shared<const Frame>(Frame{std::move(s), false}); }
inline FramePtr binary_frame(std::string s) { return std::make_shared<const Frame>(Frame{std::move(s), true}); }

struct Header {
  Kind kind = Kind::Mesh;
  uint32_t seq = 0, a = 0, b = 0;
};

void put_header(std::string& out, const Header& h);  // appends 16 bytes
std::optional<Header> parse_header(std::string_view bytes);

// MESH message: header (seq, faces, points) + the cached Draco bytes.
std::string mesh_message(uint32_t seq, uint32_t faces, uint32_t points, const std::string& draco);
// LOOK message: header (seq, material count, 0) + the materials' GLB (codec/wire_mesh.h).
std::string look_message(uint32_t seq, uint32_t materials, const std::string& glb);
// PATCH message: header (seq of the operation that made it, id, width | height << 16) + PNG.
std::string patch_message(const Patch& patch, uint32_t seq, int png_level);
// The same with the patch's PNG already encoded.
std::string patch_message(const Patch& patch, uint32_t seq, const std::string& png);
// FACES message for the listed faces (ascending) with their entries taken from `entries`.
std::string faces_message(uint32_t seq, bool snapshot, const std::vector<uint32_t>& faces,
                          const std::vector<FaceEntry>& entries);
std::string faces_message(uint32_t seq, const std::vector<FaceChange>& changes);
// The same message packed (flag bit 1, §9.3: the same bytes rearranged and deflated at zlib
// `level`) when it has at least `min_faces` faces and packing makes it smaller; else as it is.
// decode_faces() reads both.
std::string pack_faces_message(std::string message, int level, size_t min_faces = 256);

// EDGES message (session 2): `a` = face count, `b` = 2 (deflated); then a zlib stream of one byte
// per face (faces 0..a-1, retired ones included), bit k set when edge k is a boundary edge, bit
// 3 + k when a user marked it.
std::string edges_message(uint32_t seq, const std::vector<uint8_t>& masks);

// Decoders, for tests, benchmarks and tools.

// The per-face boundary masks of an EDGES message; nullopt when it is not one or is malformed.
std::optional<std::vector<uint8_t>> decode_edges(std::string_view message);

struct DecodedFaces {
  uint32_t seq = 0;
  bool snapshot = false;
  std::vector<uint32_t> faces;
  std::vector<FaceEntry> entries;  // parallel to faces
};
std::optional<DecodedFaces> decode_faces(std::string_view message);

// A refinement record as a client receives it (PROTOCOL.md §9.9).
struct RefineRecord {
  uint32_t face = 0, edge = 0, vertex = 0;
  glm::vec3 position{0.0f};
};
// State hash of PROTOCOL.md §9.4 (equal to Document::state_hash) over client-side state: the
// refinement records so far, the entries of faces not retired (retired[f] != 0), the patches.
uint64_t state_hash(const std::vector<FaceEntry>& entries,
                    const std::vector<std::pair<PatchId, const Image*>>& used_patches_sorted,
                    const std::vector<RefineRecord>& records = {}, const std::vector<uint8_t>& retired = {});
std::string hash_hex(uint64_t h);

}  // namespace chameleon::protocol
