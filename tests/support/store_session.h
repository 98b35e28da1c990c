// A painted session for the store tests (both backends): a document record from a real mesh,
// operations applied and appended one by one, and a two-user session that uses every kind of
// operation (strokes, laser, fill, undo / redo, boundary, dunk + undo).
#pragma once
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "png_codec.h"
#include "store.h"
#include "test_support.h"

namespace chameleon::test {

constexpr int W = 640, H = 480;
inline const char* kMesh = "bunny-npm-lowres.obj";

inline std::string read_all(const std::string& path) {
  std::string out;
  EXPECT_TRUE(read_file(path, out));
  return out;
}

inline store::DocumentRecord record_for(const std::string& id, const std::string& mesh_file, DocumentOptions o = {}) {
  store::DocumentRecord r;
  r.id = id;
  r.name = "painted " + mesh_file;
  r.mesh_name = mesh_file;
  r.mesh_format = std::filesystem::path(mesh_file).extension().string().substr(1);
  r.mesh_bytes = read_all(mesh_path(mesh_file));
  r.options = o;
  r.created_unix_ms = 1234;
  return r;
}

// Applies op as user and appends the delta; returns it.
inline Delta apply_store(Document& doc, store::Store& s, const std::string& id, const Operation& op, UserId user) {
  Delta d = apply_ok(doc, op, user);
  std::string err;
  EXPECT_TRUE(s.append(id, d, &err)) << err;
  return d;
}

// Two users: strokes, laser, fill, undo / redo, boundary, dunk + undo.
inline void paint_session(Document& doc, store::Store& s, const std::string& id) {
  const Camera front = view(doc, "front", W, H), back = view(doc, "back", W, H);
  apply_store(doc, s, id, stroke(front, line_points({260, 300}, {400, 300}, 50), 10, kRed), 1);
  apply_store(doc, s, id, stroke(back, line_points({250, 250}, {390, 260}, 50), 12, kBlue, true), 2);
  FillOp fill;
  fill.camera = front;
  fill.point = {330, 300};
  fill.color = kGreen;
  apply_store(doc, s, id, fill, 2);
  apply_store(doc, s, id, stroke(front, line_points({280, 200}, {360, 340}, 30), 8, kBlue), 1);
  apply_store(doc, s, id, UndoOp{}, 1);
  apply_store(doc, s, id, UndoOp{}, 1);
  apply_store(doc, s, id, RedoOp{}, 1);
  BoundaryOp b;
  b.edges = {{doc.mesh().faces[10][0], doc.mesh().faces[10][1]}};
  apply_store(doc, s, id, b, 1);
  DunkOp dunk;
  dunk.color = {10, 20, 30, 255};
  apply_store(doc, s, id, dunk, 2);
  apply_store(doc, s, id, UndoOp{}, 2);
  apply_store(doc, s, id, stroke(front, line_points({300, 250}, {330, 330}, 20), 14, {200, 100, 0, 255}, false, 0.6f), 2);
}

// Rebuilds a stored document; fails the test (returning null) if it cannot be.
inline std::unique_ptr<Document> restore_ok(const store::StoredDocument& sd) {
  auto r = store::restore_document(sd, renderer());
  if (auto* e = std::get_if<std::string>(&r)) {
    ADD_FAILURE() << *e;
    return nullptr;
  }
  return std::move(std::get<std::unique_ptr<Document>>(r));
}

}  // namespace chameleon::test
