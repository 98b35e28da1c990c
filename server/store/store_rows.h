// What both store backends share (not part of the store's interface): a delta as the columns of
// its row, decoded back with the checks a load makes, and the PostgreSQL backend's constructor.
#pragma once
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <unordered_map>

#include "store.h"

namespace chameleon::store::rows {

struct DeltaRow {
  uint64_t seq = 0;
  int64_t user = 0;
  std::string op;
  std::optional<int64_t> target_seq;
  std::string new_patches;  // u64 ids
  std::string faces;        // encode_faces
  int64_t nfaces = 0;
  std::string boundaries;
  std::optional<int64_t> base_before, base_after;  // packed RGBA
  double total_ms = 0;
  std::optional<std::string> refinements, targets;
  std::optional<int64_t> gesture;
  // Checksums (CRC-32; schema 6): of the faces blob (rewritten by compaction, which rewrites
  // this with it), and of every other column that says what the delta did. A row whose data no
  // longer matches is refused when the document loads ("damaged"), never replayed into another
  // picture. Rows written before schema 6 have none.
  std::optional<int64_t> faces_crc, rest_crc;
};

int64_t faces_crc_of(const std::string& faces);
int64_t rest_crc_of(const DeltaRow& r);

// The row of a delta (PNG encoding of its patches is the caller's).
DeltaRow encode(const Delta& d);
// Appends the delta of `r` to out.deltas (and befores_stored); patches found in `patches` are
// attached, the others get a 1x1 placeholder (collected) listed in out.placeholders. The rows
// must come in seq order from 1.
bool decode(const DeltaRow& r, const std::unordered_map<PatchId, PatchPtr>& patches, StoredDocument& out,
            std::string& error);
// The checks after every row is read: the log ends at `last_seq`, every stored patch is listed
// by a delta.
bool check(const StoredDocument& out, uint64_t last_seq, const std::unordered_map<PatchId, uint64_t>& patch_seq,
           std::string& error);
// A stored patch from its PNG; null + error when it does not decode or is not the size recorded.
PatchPtr decode_patch(PatchId id, std::string_view png, int64_t width, int64_t height, std::string& error);

std::unique_ptr<Store> open_postgres(const std::string& uri, const StoreOptions& options, std::string* error);

}  // namespace chameleon::store::rows
