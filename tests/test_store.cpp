// The SQLite store: a painted document survives a fresh Store (same state hash, renders and
// undo stacks), corrupt / truncated / foreign databases are refused with a clear error, and
// collection keeps storage bounded.
#include <gtest/gtest.h>

#include <sqlite3.h>
#include <zlib.h>

#include <cstring>

#include <filesystem>
#include <fstream>
#include <random>

#include "png_codec.h"
#include "store.h"
#include "store_session.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;
namespace fs = std::filesystem;

namespace {


std::unique_ptr<store::Store> open_ok(const std::string& dir, store::StoreOptions o = {}) {
  std::string err;
  auto s = store::Store::open(dir, o, &err);
  EXPECT_TRUE(s) << err;
  return s;
}

std::string open_error(const std::string& dir) {
  std::string err;
  auto s = store::Store::open(dir, {}, &err);
  EXPECT_FALSE(s) << "opened a database that should be refused";
  return err;
}
}  // namespace

TEST(Store, CreatesTheSchemaOnce) {
  TempDir dir;
  { auto s = open_ok(dir.str()); ASSERT_TRUE(s); EXPECT_EQ(s->path(), (dir.path / "chameleon.db").string()); }
  EXPECT_TRUE(fs::exists(dir.path / "chameleon.db"));
  EXPECT_FALSE(fs::exists(dir.path / "chameleon.db.init"));
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  auto all = s->load_all(&err);
  ASSERT_TRUE(all) << err;
  EXPECT_TRUE(all->empty());
}

TEST(Store, RestoresStateHashRendersAndUndoAfterReopen) {
  TempDir dir;
  const std::string id = "0123456789abcdef0123456789abcdef";
  uint64_t hash = 0;
  Image before_front, before_back;
  std::unique_ptr<Document> doc;
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
    ASSERT_TRUE(s->put_user(id, "token-of-alice", 1, &err)) << err;
    ASSERT_TRUE(s->put_user(id, "token-of-bob", 2, &err)) << err;
    doc = open_document(kMesh);
    paint_session(*doc, *s, id);
    hash = doc->state_hash();
    before_front = doc->render(view(*doc, "front", W, H));
    before_back = doc->render(view(*doc, "back", W, H));
  }
  // A fresh Store object on the same file, as after a restart.
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  auto all = s->load_all(&err);
  ASSERT_TRUE(all) << err;
  ASSERT_EQ(all->size(), 1u);
  const store::StoredDocument& sd = (*all)[0];
  EXPECT_EQ(sd.record.id, id);
  EXPECT_EQ(sd.record.name, std::string("painted ") + kMesh);
  EXPECT_EQ(sd.deltas.size(), doc->seq());
  ASSERT_EQ(sd.users.size(), 2u);
  EXPECT_EQ(sd.users[0].token, "token-of-alice");
  EXPECT_EQ(sd.users[1].user, 2u);
  auto back = restore_ok(sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), hash);
  EXPECT_EQ(back->seq(), doc->seq());
  EXPECT_EQ(back->render(view(*back, "front", W, H)), before_front);
  EXPECT_EQ(back->render(view(*back, "back", W, H)), before_back);
  EXPECT_EQ(back->reachable_patches(), doc->reachable_patches());
  // Undo history per user came back: the same undo / redo on both gives the same state.
  for (UserId u : {2u, 1u, 2u}) {
    apply_ok(*doc, UndoOp{}, u);
    apply_ok(*back, UndoOp{}, u);
    EXPECT_EQ(back->state_hash(), doc->state_hash());
  }
  apply_ok(*doc, RedoOp{}, 1);
  apply_ok(*back, RedoOp{}, 1);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  // A single document loads by id; an unknown id is an error, not an empty document.
  EXPECT_TRUE(s->load(id, &err)) << err;
  EXPECT_FALSE(s->load("nope", &err));
  EXPECT_NE(err.find("not in the store"), std::string::npos) << err;
}

TEST(Store, CollectAndCompactKeepRestoreExact) {
  TempDir dir;
  const std::string id = "doc-gc";
  DocumentOptions o;
  o.max_undo_steps = 3;  // older steps fold and their patches go
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  ASSERT_TRUE(s->create_document(record_for(id, kMesh, o), &err)) << err;
  auto doc = open_document(kMesh, o);
  const Camera front = view(*doc, "front", W, H);
  // The same small area painted over and over: without collection storage grows per stroke.
  for (int i = 0; i < 30; ++i) {
    const float y = 280 + float(i % 3) * 6;
    apply_store(*doc, *s, id, stroke(front, line_points({270, y}, {390, y + 10}, 30), 16, {uint8_t(i * 8), 0, 200, 255}), 1 + i % 2);
    if (i % 7 == 6) apply_store(*doc, *s, id, UndoOp{}, 1 + i % 2);
  }
  const store::StoreStats no_gc = s->stats();
  EXPECT_EQ(no_gc.deltas, doc->seq());
  ASSERT_TRUE(s->collect_and_compact(id, *doc, &err)) << err;
  doc->collect_garbage();
  const store::StoreStats gc = s->stats();
  EXPECT_LT(gc.patches, no_gc.patches);
  EXPECT_LT(gc.patch_bytes + gc.delta_bytes, (no_gc.patch_bytes + no_gc.delta_bytes) / 2)
      << "gc " << gc.patch_bytes << "+" << gc.delta_bytes << " vs " << no_gc.patch_bytes << "+" << no_gc.delta_bytes;
  // Restore after collection: same hash, and the kept undo steps still work.
  auto sd = s->load(id, &err);
  ASSERT_TRUE(sd) << err;
  EXPECT_FALSE(sd->placeholders.empty());
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  EXPECT_EQ(back->reachable_patches(), doc->reachable_patches());
  for (UserId u : {1u, 2u, 1u}) {
    apply_store(*doc, *s, id, UndoOp{}, u);
    apply_ok(*back, UndoOp{}, u);
    EXPECT_EQ(back->state_hash(), doc->state_hash());
  }
  // Storage stays bounded: 60 more strokes with collection every 10 add about nothing to patches.
  for (int i = 0; i < 60; ++i) {
    const float y = 280 + float(i % 3) * 6;
    apply_store(*doc, *s, id, stroke(front, line_points({270, y}, {390, y + 10}, 30), 16, {0, uint8_t(i * 4), 100, 255}), 1);
    if (i % 10 == 9) {
      ASSERT_TRUE(s->collect_and_compact(id, *doc, &err)) << err;
      doc->collect_garbage();
    }
  }
  const store::StoreStats later = s->stats();
  EXPECT_LT(later.patch_bytes, gc.patch_bytes * 3 + 20000) << later.patch_bytes << " vs " << gc.patch_bytes;
  auto sd2 = s->load(id, &err);
  ASSERT_TRUE(sd2) << err;
  auto back2 = restore_ok(*sd2);
  ASSERT_TRUE(back2);
  EXPECT_EQ(back2->state_hash(), doc->state_hash());
}

TEST(Store, FaceBlobRoundTrips) {
  std::vector<FaceChange> f(3);
  for (uint32_t i = 0; i < 3; ++i) {
    f[i].face = i * 7;
    f[i].before.patch = 1;
    f[i].after.patch = 100 + i;
    f[i].after.uv = {glm::vec2(0.1f * i, 0.2f), glm::vec2(0.3f, 0.4f), glm::vec2(0.5f, 0.6f)};
    f[i].after.q = {1.0f, 0.9f, 1.1f};
    f[i].after.detail = {4.0f + float(i), 0.5f, 9.0f};
  }
  std::vector<FaceChange> g;
  std::string err;
  ASSERT_TRUE(store::decode_faces(store::encode_faces(f, true), g, &err)) << err;
  ASSERT_EQ(g.size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(g[i].face, f[i].face);
    EXPECT_EQ(g[i].before, f[i].before);
    EXPECT_EQ(g[i].after, f[i].after);
  }
  std::string blob = store::encode_faces(f, false);
  g.clear();
  ASSERT_TRUE(store::decode_faces(blob, g, &err)) << err;
  EXPECT_EQ(g[2].after, f[2].after);
  EXPECT_EQ(g[2].before, FaceEntry{});
  blob[blob.size() / 2] ^= 0x5a;
  g.clear();
  EXPECT_FALSE(store::decode_faces(blob, g, &err));
}

// A face blob written by schema 1 (entries without detail) still reads: the detail is left empty
// and the delta says so (Document::replay derives it).
TEST(Store, FaceBlobOfSchemaOneReads) {
  std::string raw;
  auto put = [&](const void* p, size_t n) { raw.append(static_cast<const char*>(p), n); };
  const uint8_t flags = 0;  // no befores, no detail
  const uint32_t count = 1, face = 5;
  const uint64_t patch = 42;
  const float uvq[9] = {0.1f, 0.2f, 0.3f, 0.4f, 0.5f, 0.6f, 1.0f, 1.0f, 1.0f};
  put(&flags, 1), put(&count, 4), put(&face, 4), put(&patch, 8), put(uvq, sizeof uvq);
  uLongf cap = compressBound(uLong(raw.size()));
  std::string blob(8 + cap, '\0');
  const uint64_t n = raw.size();
  std::memcpy(blob.data(), &n, 8);
  ASSERT_EQ(compress2(reinterpret_cast<Bytef*>(blob.data() + 8), &cap, reinterpret_cast<const Bytef*>(raw.data()),
                      uLong(raw.size()), 1), Z_OK);
  blob.resize(8 + cap);
  std::vector<FaceChange> g;
  std::string err;
  bool had_before = true, had_detail = true;
  ASSERT_TRUE(store::decode_faces(blob, g, &err, &had_before, &had_detail)) << err;
  EXPECT_FALSE(had_before);
  EXPECT_FALSE(had_detail);
  ASSERT_EQ(g.size(), 1u);
  EXPECT_EQ(g[0].face, 5u);
  EXPECT_EQ(g[0].after.patch, 42u);
  EXPECT_EQ(g[0].after.uv[2], glm::vec2(0.5f, 0.6f));
  EXPECT_TRUE(g[0].after.detail.empty());
}

TEST(Store, RefusesAFileThatIsNotADatabase) {
  TempDir dir;
  {
    std::ofstream f(dir.path / "chameleon.db", std::ios::binary);
    std::mt19937 rng(7);
    for (int i = 0; i < 8192; ++i) f.put(char(rng()));
  }
  const std::string err = open_error(dir.str());
  std::printf("  refused: %s\n", err.c_str());
  EXPECT_NE(err.find("chameleon.db"), std::string::npos) << err;
  EXPECT_NE(err.find("not a SQLite database"), std::string::npos) << err;
}

TEST(Store, RefusesAnEmptyFile) {
  TempDir dir;
  { std::ofstream f(dir.path / "chameleon.db", std::ios::binary); }
  const std::string err = open_error(dir.str());
  std::printf("  refused: %s\n", err.c_str());
  EXPECT_NE(err.find("chameleon.db"), std::string::npos) << err;
  EXPECT_NE(err.find("empty"), std::string::npos) << err;
}

TEST(Store, RefusesATruncatedDatabase) {
  TempDir dir;
  const std::string id = "doc-trunc";
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
    auto doc = open_document(kMesh);
    paint_session(*doc, *s, id);
    ASSERT_TRUE(s->checkpoint(&err)) << err;
  }
  const fs::path db = dir.path / "chameleon.db";
  ASSERT_FALSE(fs::exists(dir.path / "chameleon.db-wal") && fs::file_size(dir.path / "chameleon.db-wal") > 0);
  const auto size = fs::file_size(db);
  ASSERT_GT(size, 8192u);
  fs::resize_file(db, size / 2);
  const std::string err = open_error(dir.str());
  std::printf("  refused: %s\n", err.c_str());
  EXPECT_NE(err.find("chameleon.db"), std::string::npos) << err;
  EXPECT_NE(err.find("truncated"), std::string::npos) << err;
}

TEST(Store, RefusesADamagedDatabase) {
  TempDir dir;
  const std::string id = "doc-damaged";
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
    auto doc = open_document(kMesh);
    paint_session(*doc, *s, id);
    ASSERT_TRUE(s->checkpoint(&err)) << err;
  }
  // Garbage over pages in the middle (same length): only the integrity check can tell.
  const fs::path db = dir.path / "chameleon.db";
  std::string bytes = read_all(db.string());
  std::mt19937 rng(11);
  for (size_t i = 4096; i < bytes.size() && i < 4096 * 5; ++i) bytes[i] = char(rng());
  ASSERT_TRUE(write_file(db.string(), bytes));
  const std::string err = open_error(dir.str());
  std::printf("  refused: %s\n", err.c_str());
  EXPECT_NE(err.find("chameleon.db"), std::string::npos) << err;
  EXPECT_TRUE(err.find("damaged") != std::string::npos || err.find("malformed") != std::string::npos) << err;
}

TEST(Store, RefusesAnotherSchemaVersionOrAForeignDatabase) {
  TempDir dir;
  { auto s = open_ok(dir.str()); ASSERT_TRUE(s); }
  const std::string path = (dir.path / "chameleon.db").string();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "PRAGMA user_version=99", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  std::string err = open_error(dir.str());
  std::printf("  refused: %s\n", err.c_str());
  EXPECT_NE(err.find("chameleon.db"), std::string::npos) << err;
  EXPECT_NE(err.find("schema version 99"), std::string::npos) << err;

  TempDir other;
  const std::string p2 = (other.path / "chameleon.db").string();
  ASSERT_EQ(sqlite3_open(p2.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "CREATE TABLE t(x); INSERT INTO t VALUES (1);", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  err = open_error(other.str());
  EXPECT_NE(err.find("schema version 0"), std::string::npos) << err;
}

TEST(Store, IdsAreDataNotPaths) {
  TempDir dir;
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  const std::string id = "../../etc/passwd\n'; DROP TABLE documents; --";
  ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
  ASSERT_TRUE(s->put_user(id, "../x", 1, &err)) << err;
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir.path)) names.push_back(e.path().filename().string());
  for (const std::string& n : names) EXPECT_EQ(n.rfind("chameleon.db", 0), 0u) << n;
  auto ids = s->document_ids(&err);
  ASSERT_EQ(ids.size(), 1u);
  EXPECT_EQ(ids[0], id);
  EXPECT_TRUE(s->remove_document(id, &err)) << err;
  EXPECT_TRUE(s->document_ids(&err).empty());
}

TEST(Store, NormalSynchronousAlsoRestores) {
  TempDir dir;
  store::StoreOptions o;
  o.synchronous_full = false;
  o.png_level = 3;
  uint64_t hash;
  {
    auto s = open_ok(dir.str(), o);
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for("n", kMesh), &err)) << err;
    auto doc = open_document(kMesh);
    paint_session(*doc, *s, "n");
    hash = doc->state_hash();
  }
  auto s = open_ok(dir.str(), o);
  ASSERT_TRUE(s);
  auto sd = s->load("n");
  ASSERT_TRUE(sd);
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), hash);
}

// Random sessions (3 users, strokes / fills / undo / redo / dunk, a short undo depth) with
// collection + compaction at random points: a document restored from the store at any point
// behaves exactly like the original from then on (same hash after every further operation).
TEST(Store, RandomSessionsWithCompactionRestoreExactly) {
  for (uint32_t seed : {1u, 2u, 3u}) {
    TempDir dir;
    const std::string id = "rand" + std::to_string(seed);
    DocumentOptions o;
    o.max_undo_steps = 4;
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, kMesh, o), &err)) << err;
    auto doc = open_document(kMesh, o);
    const Camera front = view(*doc, "front", W, H), side = view(*doc, "left", W, H);
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> x(240, 400), y(200, 330);
    auto random_op = [&]() -> Operation {
      const int k = int(rng() % 10);
      if (k < 5) {
        const glm::vec2 a(x(rng), y(rng)), b(x(rng), y(rng));
        return stroke(k == 4 ? side : front, line_points(a, b, 10), 5.0f + float(rng() % 20),
                      {uint8_t(rng()), uint8_t(rng()), uint8_t(rng()), 255}, k == 3);
      }
      if (k == 5) {
        FillOp f;
        f.camera = front;
        f.point = {x(rng), y(rng)};
        f.color = {uint8_t(rng()), 40, 40, 255};
        return f;
      }
      if (k == 6 && rng() % 4 == 0) return DunkOp{{uint8_t(rng()), 200, 10, 255}};
      if (k <= 7) return UndoOp{};
      return RedoOp{};
    };
    for (int i = 0; i < 100; ++i) {
      const Operation op = random_op();
      const UserId u = 1 + rng() % 3;
      auto r = doc->apply(op, u);
      if (auto* d = std::get_if<Delta>(&r)) {
        ASSERT_TRUE(s->append(id, *d, &err)) << err;
      }
      if (rng() % 6 == 0) {
        ASSERT_TRUE(s->collect_and_compact(id, *doc, &err)) << err;
        doc->collect_garbage();
      }
      if (i % 20 == 19) {
        // Restore now and run the same 15 operations on both: same hash after each.
        auto sd = s->load(id, &err);
        ASSERT_TRUE(sd) << err;
        auto back = restore_ok(*sd);
        ASSERT_TRUE(back);
        ASSERT_EQ(back->state_hash(), doc->state_hash()) << "seed " << seed << " op " << i;
        ASSERT_EQ(back->reachable_patches(), doc->reachable_patches()) << "seed " << seed << " op " << i;
        for (size_t f = 0; f < doc->entries().size(); ++f)
          ASSERT_EQ(back->entries()[f], doc->entries()[f]) << "face " << f << " seed " << seed << " op " << i;
        std::mt19937 rng2(seed * 1000 + uint32_t(i));
        for (int k = 0; k < 15; ++k) {
          std::swap(rng, rng2);
          const Operation op2 = random_op();
          const UserId u2 = 1 + rng() % 3;
          std::swap(rng, rng2);
          auto ra = doc->apply(op2, u2);
          auto rb = back->apply(op2, u2);
          ASSERT_EQ(ra.index(), rb.index()) << "seed " << seed << " op " << i << "+" << k;
          if (auto* d = std::get_if<Delta>(&ra)) {
            ASSERT_TRUE(s->append(id, *d, &err)) << err;
          }
          ASSERT_EQ(back->state_hash(), doc->state_hash()) << "seed " << seed << " op " << i << "+" << k;
        }
      }
    }
    auto sd = s->load(id, &err);
    ASSERT_TRUE(sd) << err;
    auto back = restore_ok(*sd);
    ASSERT_TRUE(back);
    EXPECT_EQ(back->state_hash(), doc->state_hash());
    size_t undos = 0, redos = 0;
    for (const Delta& d : doc->history()) undos += d.op == OpKind::undo, redos += d.op == OpKind::redo;
    std::printf("  seed %u: %llu operations (%zu undo, %zu redo), %zu collected patches restored as stand-ins\n",
                seed, (unsigned long long)doc->seq(), undos, redos, sd->placeholders.size());
    EXPECT_GT(undos, 5u);
    EXPECT_GT(redos, 2u);
    EXPECT_FALSE(sd->placeholders.empty());
  }
}

// One history fold (history_fold.h): what the store's compaction plan keeps of each delta is what
// the document keeps when it trims its own history, over a random session of three users with
// undo, redo, fills and dunks, and the restored document equals the live one after both folded.
TEST(Store, CompactionPlanAndTrimmedHistoryAgree) {
  for (uint32_t seed : {4u, 5u}) {
    DocumentOptions o;
    o.max_undo_steps = 3;
    auto doc = open_document(kMesh, o);
    const Camera front = view(*doc, "front", W, H), side = view(*doc, "left", W, H);
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> x(240, 400), y(200, 330);
    size_t folded = 0, checked = 0;
    for (int i = 0; i < 120; ++i) {
      const int k = int(rng() % 10);
      Operation op = UndoOp{};
      if (k < 5) {
        op = stroke(k == 4 ? side : front, line_points({x(rng), y(rng)}, {x(rng), y(rng)}, 10), 5.0f + float(rng() % 20),
                    {uint8_t(rng()), uint8_t(rng()), uint8_t(rng()), 255}, k == 3);
      } else if (k == 5) {
        FillOp f;
        f.camera = front;
        f.point = {x(rng), y(rng)};
        f.color = {uint8_t(rng()), 40, 40, 255};
        op = f;
      } else if (k == 6) {
        op = DunkOp{{uint8_t(rng()), 200, 10, 255}};
      } else if (k == 8) {
        op = RedoOp{};
      }
      (void)doc->apply(op, 1 + rng() % 3);
      if (i % 15 != 14) continue;
      const store::CompactionPlan plan = store::plan_compaction(*doc);
      const std::vector<Delta> before = doc->history();
      doc->trim_history();
      const std::vector<Delta>& after = doc->history();
      ASSERT_EQ(after.size(), before.size());
      for (size_t j = 0; j < after.size(); ++j) {
        const uint64_t seq = after[j].seq;
        if (plan.held.count(seq)) {
          EXPECT_EQ(after[j].faces.size(), before[j].faces.size()) << "a held delta lost changes: seq " << seq;
          continue;
        }
        ASSERT_LT(seq, plan.kept_of.size());
        const std::vector<FaceChange>& kept = plan.kept_of[seq];
        ASSERT_EQ(after[j].faces.size(), kept.size()) << "seed " << seed << " seq " << seq;
        for (size_t c = 0; c < kept.size(); ++c) {
          EXPECT_EQ(after[j].faces[c].face, kept[c].face);
          EXPECT_EQ(after[j].faces[c].before, kept[c].before);
          EXPECT_EQ(after[j].faces[c].after, kept[c].after);
        }
        folded += before[j].faces.size() - kept.size();
        ++checked;
      }
    }
    // The session folds something, or the comparison proves nothing.
    EXPECT_GT(folded, 0u) << "seed " << seed;
    EXPECT_GT(checked, 0u) << "seed " << seed;
  }
}

// A crash image (the database and its WAL copied while the store is open, as SIGKILL leaves
// them) restores everything committed; the same image with the main file cut in half is refused.
TEST(Store, CrashImageWithWalRestoresAndATruncatedOneIsRefused) {
  TempDir dir, image, cut;
  const std::string id = "doc-wal";
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
  auto doc = open_document(kMesh);
  paint_session(*doc, *s, id);
  ASSERT_TRUE(s->checkpoint(&err)) << err;
  paint_session(*doc, *s, id);  // these commits are in the WAL only
  ASSERT_TRUE(fs::exists(dir.path / "chameleon.db-wal"));
  ASSERT_GT(fs::file_size(dir.path / "chameleon.db-wal"), 0u);
  for (const char* f : {"chameleon.db", "chameleon.db-wal"}) {
    fs::copy_file(dir.path / f, image.path / f);
    fs::copy_file(dir.path / f, cut.path / f);
  }
  {
    auto s2 = open_ok(image.str());
    ASSERT_TRUE(s2);
    auto sd = s2->load(id, &err);
    ASSERT_TRUE(sd) << err;
    EXPECT_EQ(sd->deltas.size(), doc->seq());
    auto back = restore_ok(*sd);
    ASSERT_TRUE(back);
    EXPECT_EQ(back->state_hash(), doc->state_hash());
  }
  fs::resize_file(cut.path / "chameleon.db", fs::file_size(cut.path / "chameleon.db") / 2);
  std::string e;
  auto s3 = store::Store::open(cut.str(), {}, &e);
  if (s3) {
    // SQLite may take the pages it needs from the WAL; then loading must still not be silent.
    auto sd = s3->load(id, &e);
    EXPECT_FALSE(sd && restore_ok(*sd)) << "a truncated crash image loaded as if complete";
  }
  std::printf("  refused: %s\n", e.c_str());
  EXPECT_NE(e.find("chameleon.db"), std::string::npos) << e;
}

// Rows lost from a sound database (a delta in the middle, the last delta, a patch in use) are
// reported when loading, never a silently shorter document.
TEST(Store, LostRowsAreReportedAtLoad) {
  TempDir dir;
  const std::string id = "doc-lost";
  uint64_t seq = 0;
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
    auto doc = open_document(kMesh);
    paint_session(*doc, *s, id);
    seq = doc->seq();
  }
  const std::string path = (dir.path / "chameleon.db").string();
  const std::string good = read_all(path);
  auto try_with = [&](const std::string& sql, const std::string& expect) {
    ASSERT_TRUE(write_file(path, good));
    fs::remove(dir.path / "chameleon.db-wal");
    fs::remove(dir.path / "chameleon.db-shm");
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(db);
    sqlite3_close(db);
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    auto sd = s->load(id, &err);
    if (sd) {
      auto r = store::restore_document(*sd, renderer());
      ASSERT_TRUE(std::holds_alternative<std::string>(r)) << sql << ": restored as if complete";
      err = std::get<std::string>(r);
    }
    std::printf("  %s -> %s\n", sql.c_str(), err.c_str());
    EXPECT_NE(err.find(expect), std::string::npos) << err;
    EXPECT_NE(err.find(id), std::string::npos) << err;
  };
  try_with("DELETE FROM deltas WHERE seq = 3", "jumps");
  try_with("DELETE FROM deltas WHERE seq = " + std::to_string(seq), "deltas lost");
  try_with("DELETE FROM patches WHERE id IN (SELECT max(id) FROM patches)", "patch");
}

// Redo puts an operation back on the undo stack; undoing it again brings back its `before`
// patches. Document::reachable_patches() does not count those for redo-stack entries, so the
// store keeps them itself: the log still restores (and the patch is really there).
TEST(Store, KeepsBeforePatchesOfRedoableOperations) {
  TempDir dir;
  const std::string id = "doc-redo";
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  ASSERT_TRUE(s->create_document(record_for(id, kMesh), &err)) << err;
  auto doc = open_document(kMesh);
  const Camera front = view(*doc, "front", W, H);
  auto st = [&](Rgba8 c) { return stroke(front, line_points({280, 280}, {380, 300}, 20), 12, c); };
  apply_store(*doc, *s, id, st(kRed), 2);    // s: base -> P
  apply_store(*doc, *s, id, st(kBlue), 1);   // t: P -> Q
  apply_store(*doc, *s, id, st(kGreen), 3);  // u: Q -> R
  apply_store(*doc, *s, id, UndoOp{}, 1);    // undo t: no face (they are R); t is redoable
  apply_store(*doc, *s, id, UndoOp{}, 3);    // undo u: R -> Q
  ASSERT_TRUE(s->collect_and_compact(id, *doc, &err)) << err;
  apply_store(*doc, *s, id, RedoOp{}, 1);    // redo t: no face (they are Q, not P)
  apply_store(*doc, *s, id, UndoOp{}, 1);    // undo t: Q -> P, which must still exist
  auto sd = s->load(id, &err);
  ASSERT_TRUE(sd) << err;
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
}

// A refined document (strokes on the big faces of a 12-face box, close up) comes back from the
// store with the same mesh, state and undo: refinements are stored with their delta (schema 3).
TEST(Store, RefinedDocumentRestores) {
  TempDir dir;
  const std::string id = "fedcba9876543210fedcba9876543210";
  const std::string file = "gltf/Box-draco.glb";
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  ASSERT_TRUE(s->create_document(record_for(id, file), &err)) << err;
  auto doc = open_document(file);
  const Bounds bb = mesh_bounds(doc->mesh());
  const glm::vec3 mid = bb.centre(), size = bb.hi - bb.lo;
  const Camera close = look_at_camera(mid + glm::vec3(0.03f, 0.02f, 1.2f * size.z), mid + glm::vec3(0.03f, 0.02f, 0.0f),
                                      {0, 1, 0}, 30.0f, W, H, 0.01f, 100.0f);
  apply_store(*doc, *s, id, DunkOp{Rgba8{200, 200, 200, 255}}, 1);
  const Delta d = apply_store(*doc, *s, id, stroke(close, {glm::vec2(W / 2.0f, H / 2.0f)}, 4, kRed), 1);
  ASSERT_FALSE(d.refinements.empty());
  apply_store(*doc, *s, id, stroke(close, line_points({100, 100}, {500, 380}, 30), 3, kBlue), 2);
  apply_store(*doc, *s, id, UndoOp{}, 1);
  s.reset();
  auto s2 = open_ok(dir.str());
  ASSERT_TRUE(s2);
  auto all = s2->load_all(&err);
  ASSERT_TRUE(all) << err;
  ASSERT_EQ(all->size(), 1u);
  auto back = restore_ok((*all)[0]);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->mesh().faces.size(), doc->mesh().faces.size());
  EXPECT_EQ(back->refinements(), doc->refinements());
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  EXPECT_EQ(back->render(close), doc->render(close));
  apply_ok(*doc, UndoOp{}, 2);
  apply_ok(*back, UndoOp{}, 2);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
}

// A gesture's pieces and an undo of the whole gesture survive a restart: the restored document
// undoes and redoes the same groups (schema 4: deltas carry their gesture and targets).
TEST(Store, GesturesRestoreAsGestures) {
  TempDir dir;
  const std::string id = "0123456789abcdef0123456789abcdef";
  const std::string file = "bunny-npm-lowres.obj";
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  ASSERT_TRUE(s->create_document(record_for(id, file), &err)) << err;
  auto doc = open_document(file);
  const Camera front = view(*doc, "front", W, H);
  auto piece = [&](glm::vec2 a, glm::vec2 b, bool end) {
    StrokeOp op = stroke(front, line_points(a, b, 10), 8, kRed);
    op.gesture = 5;
    op.gesture_end = end;
    return op;
  };
  apply_store(*doc, *s, id, piece({250, 240}, {300, 250}, false), 1);
  apply_store(*doc, *s, id, piece({300, 250}, {350, 240}, false), 1);
  apply_store(*doc, *s, id, piece({350, 240}, {390, 250}, true), 1);
  const uint64_t painted = doc->state_hash();
  const Delta u = apply_store(*doc, *s, id, UndoOp{}, 1);
  ASSERT_EQ(u.targets.size(), 3u);
  s.reset();
  auto s2 = open_ok(dir.str());
  ASSERT_TRUE(s2);
  auto all = s2->load_all(&err);
  ASSERT_TRUE(all) << err;
  auto back = restore_ok((*all)[0]);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  const Delta r = apply_ok(*back, RedoOp{}, 1);
  EXPECT_EQ(r.targets.size(), 3u);
  EXPECT_EQ(back->state_hash(), painted);
}

// A schema-3 file (before gestures) is read and upgraded in place: its strokes are no gesture's
// pieces, and the document restores as it was.
TEST(Store, UpgradesASchema3File) {
  TempDir dir;
  const std::string id = "00112233445566778899aabbccddeeff";
  const std::string file = "bunny-npm-lowres.obj";
  auto doc = open_document(file);
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, file), &err)) << err;
    const Camera front = view(*doc, "front", W, H);
    apply_store(*doc, *s, id, stroke(front, line_points({250, 240}, {390, 250}, 10), 8, kRed), 1);
    apply_store(*doc, *s, id, UndoOp{}, 1);
  }
  const std::string path = (dir.path / "chameleon.db").string();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "ALTER TABLE deltas DROP COLUMN gesture; ALTER TABLE deltas DROP COLUMN targets; "
                         "ALTER TABLE documents DROP COLUMN settings; PRAGMA user_version=3",
                         nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  auto all = s->load_all(&err);
  ASSERT_TRUE(all) << err;
  auto back = restore_ok((*all)[0]);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  for (const Delta& d : back->history()) EXPECT_EQ(d.gesture, 0u);
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  int version = 0;
  sqlite3_exec(db, "PRAGMA user_version", [](void* v, int, char** row, char**) { *static_cast<int*>(v) = std::atoi(row[0]); return 0; },
               &version, nullptr);
  sqlite3_close(db);
  EXPECT_EQ(version, store::kSchemaVersion);
}

// Document settings (schema 5): kept with the document, and a version-4 file (no settings column)
// opens with the defaults and is upgraded.
TEST(Store, KeepsDocumentSettingsAndUpgradesASchema4File) {
  TempDir dir;
  const std::string id = "00112233445566778899aabbccddeef0";
  const std::string file = "bunny-npm-lowres.obj";
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, file), &err)) << err;
    ASSERT_TRUE(s->set_document_settings(id, R"({"up":"z"})", &err)) << err;
  }
  {
    auto s = open_ok(dir.str());
    std::string err;
    auto all = s->load_all(&err);
    ASSERT_TRUE(all) << err;
    ASSERT_EQ(all->size(), 1u);
    EXPECT_EQ((*all)[0].record.settings, R"({"up":"z"})");
  }
  const std::string path = (dir.path / "chameleon.db").string();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "ALTER TABLE documents DROP COLUMN settings; PRAGMA user_version=4", nullptr, nullptr, nullptr),
            SQLITE_OK);
  sqlite3_close(db);
  auto s = open_ok(dir.str());
  ASSERT_TRUE(s);
  std::string err;
  auto all = s->load_all(&err);
  ASSERT_TRUE(all) << err;
  EXPECT_EQ((*all)[0].record.settings, "{}") << "a version-4 document shows Y up";
  EXPECT_TRUE(s->set_document_settings(id, R"({"up":"y"})", &err)) << err;
}

// A document uploaded with its UV seams as boundary edges (?seams=1) keeps them after a restart.
TEST(Store, KeepsTheUvSeamOption) {
  TempDir dir;
  const std::string id = "00112233445566778899aabbccddeef1";
  DocumentOptions o;
  o.topology.uv_seam_boundaries = true;
  {
    auto s = open_ok(dir.str());
    ASSERT_TRUE(s);
    std::string err;
    ASSERT_TRUE(s->create_document(record_for(id, "spot/spot_triangulated.obj", o), &err)) << err;
  }
  auto s = open_ok(dir.str());
  std::string err;
  auto all = s->load_all(&err);
  ASSERT_TRUE(all) << err;
  ASSERT_EQ(all->size(), 1u);
  EXPECT_TRUE((*all)[0].record.options.topology.uv_seam_boundaries);
  auto doc = restore_ok((*all)[0]);
  ASSERT_TRUE(doc);
  size_t seams = 0;
  for (uint32_t f = 0; f < doc->mesh().faces.size(); ++f)
    for (int k = 0; k < 3; ++k) seams += doc->topology().is_boundary(f, k) && doc->topology().raw_neighbour(f, k) != kNoFace;
  std::printf("spot with its UV seams as boundaries: %zu seam half-edges\n", seams);
  EXPECT_GT(seams, 100u) << "spot's UV layout has islands";
}
