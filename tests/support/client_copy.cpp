#include "client_copy.h"

#include "mesh_io_detail.h"

#include <algorithm>
#include <string_view>
#include <variant>

#include "png_codec.h"

namespace chameleon::test {

using nlohmann::json;
using namespace chameleon::protocol;

json ClientCopy::take(const net::WsClient::Message& m) {
  if (m.binary) {
    auto h = parse_header(m.data);
    if (!h) {
      problems.push_back("a binary message without a valid header");
      return nullptr;
    }
    std::string err;
    if (h->kind == Kind::Mesh) {
      mesh = decode_draco(std::string_view(m.data).substr(kHeaderBytes), &err);
      if (!mesh) problems.push_back("MESH does not decode: " + err);
      else if (mesh->faces.size() != h->a) problems.push_back("MESH holds another face count than its header says");
    } else if (h->kind == Kind::Patch) {
      // A PNG, or a JPEG for an imported JPEG texture (PROTOCOL.md §9.3).
      const std::string_view bytes = std::string_view(m.data).substr(kHeaderBytes);
      std::variant<Image, std::string> img = std::string("not an image");
      if (bytes.size() > 2 && uint8_t(bytes[0]) == 0xFF && uint8_t(bytes[1]) == 0xD8) {
        Image jpeg;
        std::string why;
        if (meshio_detail::decode_image(bytes, jpeg, why, uint64_t(1) << 28, "patch")) img = std::move(jpeg);
        ++jpeg_patches;
      } else {
        img = decode_png(bytes);
      }
      if (auto* i = std::get_if<Image>(&img)) {
        // A patch with material channels is its colour stacked over them: three times as tall.
        const uint32_t hh = h->b >> 16;
        if (uint32_t(i->width) != (h->b & 0xffff) || (uint32_t(i->height) != hh && uint32_t(i->height) != 3 * hh))
          problems.push_back("PATCH " + std::to_string(h->a) + " has another size than its header says");
        patches[h->a] = std::move(*i);
      } else {
        problems.push_back("PATCH " + std::to_string(h->a) + " does not decode");
      }
    } else if (h->kind == Kind::Look) {
      ++looks;  // a glTF's materials (the browser's lit view)
    } else if (h->kind == Kind::Edges) {
      auto e = decode_edges(m.data);
      if (e) edges = std::move(*e);
      else problems.push_back("EDGES does not decode");
    } else if (h->kind == Kind::Faces) {
      auto f = decode_faces(m.data);
      if (!f) {
        problems.push_back("FACES does not decode");
      } else if (f->snapshot) {
        uint32_t n = 0;
        for (uint32_t face : f->faces) n = std::max(n, face + 1);
        entries.assign(n, FaceEntry{});
        retired.resize(std::max(retired.size(), size_t(n)));
        for (size_t i = 0; i < f->faces.size(); ++i) entries[f->faces[i]] = f->entries[i];
        seq = f->seq;
      } else {
        pending_faces = std::move(f);
      }
    }
    return nullptr;
  }
  json j = json::parse(m.data, nullptr, false);
  if (!j.is_object()) {
    problems.push_back("a text message that is not a JSON object: " + m.data.substr(0, 200));
    return nullptr;
  }
  const std::string type = j.value("type", "");
  if (type == "snapshot") have_snapshot = true;
  if (type == "refine" && j.contains("records") && j["records"].is_array()) {
    // Before the snapshot's FACES the entries come later; live, the halves show their face's.
    for (const json& r : j["records"]) {
      RefineRecord rr{r[0].get<uint32_t>(), r[1].get<uint32_t>(), r[2].get<uint32_t>(),
                      {r[3].get<float>(), r[4].get<float>(), r[5].get<float>()}};
      records.push_back(rr);
      if (rr.face < entries.size()) {
        const FaceEntry parent = entries[rr.face];
        entries.push_back(refined_half(parent, int(rr.edge), 0));
        entries.push_back(refined_half(parent, int(rr.edge), 1));
      }
      retired.resize(std::max(retired.size(), std::max(size_t(rr.face) + 1, entries.size())));
      retired[rr.face] = 1;
    }
  }
  if (type == "delta") {
    const uint64_t s = j.value("seq", uint64_t(0));
    if (!pending_faces) problems.push_back("delta " + std::to_string(s) + " without FACES");
    if (s != seq + 1) problems.push_back("delta " + std::to_string(s) + " after " + std::to_string(seq));
    if (pending_faces) {
      if (pending_faces->seq != s) problems.push_back("FACES of another seq before delta " + std::to_string(s));
      for (size_t i = 0; i < pending_faces->faces.size(); ++i) {
        const uint32_t f = pending_faces->faces[i];
        if (f < entries.size()) entries[f] = pending_faces->entries[i];
        else problems.push_back("FACES names face " + std::to_string(f) + " past the mesh");
        if (!patches.count(pending_faces->entries[i].patch))
          problems.push_back("face " + std::to_string(f) + " points at patch " +
                             std::to_string(pending_faces->entries[i].patch) + " never sent");
      }
      pending_faces.reset();
    }
    seq = s;
    delta_seqs.push_back(seq);
  }
  return j;
}

std::string ClientCopy::hash() const {
  std::vector<PatchId> used;
  for (size_t f = 0; f < entries.size(); ++f)
    if (f >= retired.size() || !retired[f]) used.push_back(entries[f].patch);
  std::sort(used.begin(), used.end());
  used.erase(std::unique(used.begin(), used.end()), used.end());
  std::vector<std::pair<PatchId, const Image*>> u;
  for (PatchId id : used) {
    auto it = patches.find(id);
    if (it == patches.end()) return "missing patch " + std::to_string(id);
    u.emplace_back(id, &it->second);
  }
  return hash_hex(state_hash(entries, u, records, retired));
}

}  // namespace chameleon::test
