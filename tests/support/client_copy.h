// What a client holds of one document, kept from the server's messages (PROTOCOL.md §9): the
// mesh, face entries, patches, refinement records and boundary masks, and the state hash of that
// copy (§9.4), which must equal the server's. Shared by the network tests and benchmarks; it
// reports protocol violations in `problems` rather than failing itself.
#pragma once
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "draco_codec.h"
#include "wire.h"
#include "ws_client.h"

namespace chameleon::test {

struct ClientCopy {
  std::optional<DecodedMesh> mesh;
  std::vector<FaceEntry> entries;
  std::map<PatchId, Image> patches;
  size_t jpeg_patches = 0;  // PATCH messages that carried a JPEG (an imported JPEG texture)
  size_t looks = 0;  // LOOK messages (a glTF document's materials)
  std::vector<protocol::RefineRecord> records;  // refinements so far (§9.9)
  std::vector<uint8_t> retired;                 // 1: a refined face (its halves show it)
  std::vector<uint8_t> edges;                   // the latest EDGES masks
  std::optional<protocol::DecodedFaces> pending_faces;  // a delta's FACES, until its delta
  uint64_t seq = 0;
  bool have_snapshot = false;
  std::vector<uint64_t> delta_seqs;  // every delta applied, in order
  std::vector<std::string> problems;

  // Applies one message; returns it parsed when it is text (null for binary or unparsable).
  nlohmann::json take(const net::WsClient::Message& m);
  // The state hash of this copy as 16 hex digits ("missing patch N" when one was never sent).
  std::string hash() const;
};

}  // namespace chameleon::test
