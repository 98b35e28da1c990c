// The shared store (PostgreSQL + a blob folder, PROTOCOL.md §9.10) against a throwaway
// PostgreSQL: it keeps what the embedded SQLite store keeps (the same session restores to the
// same state hash, renders and undo stacks from both), collection and compaction stay exact,
// and ownership is fenced: a server that lost a document writes nothing more into it.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <thread>

#include <filesystem>
#include <limits>

#include "blob_store.h"
#include "pg_server.h"
#include "serve_process.h"
#include "store.h"
#include "store_session.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;
namespace fs = std::filesystem;

namespace {

const std::string kId = "0123456789abcdef0123456789abcdef";

struct Shared {
  TempDir blobs{"chameleon-blobs-"};
  std::string uri;
  store::StoreOptions options(const std::string& owner = "test") const {
    store::StoreOptions o;
    o.blobs = blobs.str();
    o.owner = owner;
    return o;
  }
  std::unique_ptr<store::Store> open(const std::string& owner = "test") const {
    std::string err;
    auto s = store::Store::open(uri, options(owner), &err);
    EXPECT_TRUE(s) << err;
    return s;
  }
  size_t blob_files() const {
    size_t n = 0;
    for (const auto& e : fs::recursive_directory_iterator(blobs.path))
      if (e.is_regular_file()) ++n;
    return n;
  }
};

std::unique_ptr<Shared> shared_store() {
  PgServer& pg = PgServer::shared();
  if (!pg.ok()) {
    ADD_FAILURE() << pg.error();
    return nullptr;
  }
  auto s = std::make_unique<Shared>();
  s->uri = pg.fresh_database();
  if (s->uri.empty()) {
    ADD_FAILURE() << pg.error();
    return nullptr;
  }
  return s;
}

// The test document made in a fresh shared store, with one stroke painted and stored.
struct OneStroke {
  std::unique_ptr<Shared> sh;
  std::unique_ptr<store::Store> s;
  std::unique_ptr<Document> doc;
  Camera front;
  Delta first;
};
void one_stroke(OneStroke& o) {
  o.sh = shared_store();
  ASSERT_TRUE(o.sh);
  o.s = o.sh->open();
  ASSERT_TRUE(o.s);
  std::string err;
  ASSERT_TRUE(o.s->create_document(record_for(kId, kMesh), &err)) << err;
  o.doc = open_document(kMesh);
  o.front = view(*o.doc, "front", W, H);
  o.first = apply_store(*o.doc, *o.s, kId, stroke(o.front, line_points({260, 300}, {400, 300}, 30), 10, kRed), 1);
}

}  // namespace

TEST(SharedStore, RestoresTheSameDocumentAsTheEmbeddedStore) {
  auto sh = shared_store();
  ASSERT_TRUE(sh);
  TempDir dir;
  std::string err;
  auto pg = sh->open();
  auto lite = store::Store::open(dir.str(), {}, &err);
  ASSERT_TRUE(pg && lite) << err;
  EXPECT_TRUE(pg->shared());
  EXPECT_FALSE(lite->shared());
  EXPECT_EQ(pg->path().find("postgres@"), std::string::npos) << "the user name is not shown: " << pg->path();
  for (store::Store* s : {pg.get(), lite.get()}) {
    ASSERT_TRUE(s->create_document(record_for(kId, kMesh), &err)) << err;
    ASSERT_TRUE(s->put_user(kId, "token-of-alice", 1, &err)) << err;
    ASSERT_TRUE(s->put_user(kId, "token-of-bob", 2, &err)) << err;
  }
  // The same operations into both stores.
  auto doc = open_document(kMesh);
  {
    auto copy = open_document(kMesh);
    paint_session(*doc, *pg, kId);
    paint_session(*copy, *lite, kId);
    ASSERT_EQ(doc->state_hash(), copy->state_hash());
  }
  EXPECT_GT(sh->blob_files(), 0u) << "patches are objects in the blob folder";
  const Image painted = doc->render(view(*doc, "front", W, H));

  auto from_pg = pg->load(kId, &err);
  ASSERT_TRUE(from_pg) << err;
  auto from_lite = lite->load(kId, &err);
  ASSERT_TRUE(from_lite) << err;
  ASSERT_EQ(from_pg->deltas.size(), from_lite->deltas.size());
  EXPECT_EQ(from_pg->users.size(), 2u);
  EXPECT_EQ(from_pg->record.mesh_bytes, from_lite->record.mesh_bytes);
  auto a = restore_ok(*from_pg), b = restore_ok(*from_lite);
  ASSERT_TRUE(a && b);
  EXPECT_EQ(a->state_hash(), doc->state_hash());
  EXPECT_EQ(b->state_hash(), doc->state_hash());
  EXPECT_EQ(psnr_covered(a->render(view(*a, "front", W, H)), painted),
            std::numeric_limits<double>::infinity());
  // Undo goes on exactly from the restored copy.
  Delta u1 = apply_ok(*doc, UndoOp{}, 2), u2 = apply_ok(*a, UndoOp{}, 2);
  EXPECT_EQ(u1.seq, u2.seq);
  EXPECT_EQ(a->state_hash(), doc->state_hash());
}

TEST(SharedStore, CollectAndCompactKeepTheRestoreExactAndDropTheObjects) {
  auto sh = shared_store();
  ASSERT_TRUE(sh);
  auto s = sh->open();
  ASSERT_TRUE(s);
  std::string err;
  DocumentOptions o;
  o.max_undo_steps = 4;  // most of the log folds
  ASSERT_TRUE(s->create_document(record_for(kId, kMesh, o), &err)) << err;
  auto doc = open_document(kMesh, o);
  const Camera front = view(*doc, "front", W, H);
  for (int i = 0; i < 24; ++i) {
    const float y = 220.0f + float(i % 8) * 15.0f;
    apply_store(*doc, *s, kId, stroke(front, line_points({250, y}, {410, y + 10}, 20), 12,
                                      Rgba8{uint8_t(40 * i), 90, uint8_t(255 - 9 * i), 255}), 1);
  }
  const size_t before = sh->blob_files();
  doc->collect_garbage();
  ASSERT_TRUE(s->collect_and_compact(kId, *doc, &err)) << err;
  const size_t after = sh->blob_files();
  EXPECT_LT(after, before) << "collected patches leave the blob folder";
  EXPECT_GT(after, 0u);
  EXPECT_LE(after, s->stats(&err).patches) << "one object per delta, holding its patches";
  auto sd = s->load(kId, &err);
  ASSERT_TRUE(sd) << err;
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
}

TEST(SharedStore, AStaleOwnerIsFencedAndWritesNothing) {
  auto sh = shared_store();
  ASSERT_TRUE(sh);
  auto a = sh->open("server-a"), b = sh->open("server-b");
  ASSERT_TRUE(a && b);
  std::string err;
  ASSERT_TRUE(a->create_document(record_for(kId, kMesh), &err)) << err;
  EXPECT_FALSE(a->acquire("no-such-document", &err));
  EXPECT_TRUE(err.empty()) << err;

  auto ea = a->acquire(kId, &err);
  ASSERT_TRUE(ea) << err;
  auto doc = open_document(kMesh);
  const Camera front = view(*doc, "front", W, H);
  Delta d1 = apply_ok(*doc, stroke(front, line_points({260, 300}, {400, 300}, 30), 10, kRed), 1);
  ASSERT_EQ(a->append(kId, *ea, d1, &err), store::AppendResult::ok) << err;

  // Server b takes the document over: a is stale from here on.
  auto eb = b->acquire(kId, &err);
  ASSERT_TRUE(eb) << err;
  EXPECT_GT(*eb, *ea);
  auto ep = a->epochs({kId, "gone"}, &err);
  ASSERT_TRUE(ep) << err;
  ASSERT_EQ(ep->size(), 1u);
  EXPECT_EQ(ep->front().second, *eb) << "the lease check sees the new epoch";

  const size_t objects = sh->blob_files();
  Delta d2a = apply_ok(*doc, stroke(front, line_points({260, 250}, {400, 250}, 30), 10, kBlue), 1);
  EXPECT_EQ(a->append(kId, *ea, d2a, &err), store::AppendResult::fenced);
  EXPECT_EQ(sh->blob_files(), objects) << "a fenced append leaves no objects behind";
  EXPECT_EQ(a->collect(kId, {}, &err, *ea), 0) << "a stale owner collects nothing";

  // b replays what a committed and goes on from there.
  auto sd = b->load(kId, &err);
  ASSERT_TRUE(sd) << err;
  ASSERT_EQ(sd->deltas.size(), 1u);
  auto docb = restore_ok(*sd);
  ASSERT_TRUE(docb);
  Delta d2b = apply_ok(*docb, stroke(front, line_points({260, 320}, {400, 330}, 30), 9, kGreen), 2);
  EXPECT_EQ(d2b.seq, 2u);
  ASSERT_EQ(b->append(kId, *eb, d2b, &err), store::AppendResult::ok) << err;
  // The same seq again (a second writer that did not acquire) is refused, not doubled.
  EXPECT_NE(b->append(kId, *eb, d2b, &err), store::AppendResult::ok);
  auto end = a->load(kId, &err);
  ASSERT_TRUE(end) << err;
  ASSERT_EQ(end->deltas.size(), 2u);
  EXPECT_EQ(end->deltas[1].user, 2u) << "seq 2 is b's operation, not a's fenced one";
  auto again = restore_ok(*end);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->state_hash(), docb->state_hash());
}

TEST(SharedStore, RemovingADocumentRemovesItsObjectsAndAMissingObjectIsNamed) {
  OneStroke o;
  ASSERT_NO_FATAL_FAILURE(one_stroke(o));
  auto& [sh, s, doc, front, d] = o;
  std::string err;
  ASSERT_FALSE(d.new_patches.empty());
  ASSERT_TRUE(s->load_patch(kId, d.new_patches[0]->id, &err)) << err;
  // An object lost from the blob folder: loading says which patch and which file.
  std::vector<fs::path> files;
  for (const auto& e : fs::recursive_directory_iterator(sh->blobs.path))
    if (e.is_regular_file()) files.push_back(e.path());
  ASSERT_FALSE(files.empty());
  fs::remove(files[0]);
  EXPECT_FALSE(s->load(kId, &err));
  EXPECT_NE(err.find("patch"), std::string::npos) << err;
  EXPECT_NE(err.find(files[0].filename().string()), std::string::npos) << err;

  ASSERT_TRUE(s->remove_document(kId, &err)) << err;
  EXPECT_EQ(sh->blob_files(), 0u);
  EXPECT_TRUE(s->document_ids(&err).empty());
  EXPECT_FALSE(store::BlobStore::valid_key("../x.png"));
  EXPECT_FALSE(store::BlobStore::valid_key("/etc/passwd"));
  EXPECT_TRUE(store::BlobStore::valid_key("0123abcd/2-17.png"));
}

// PostgreSQL restarts under an open store: the next call outside a transaction connects again.
TEST(SharedStore, KeepsWorkingAfterPostgresRestarts) {
  OneStroke o;
  ASSERT_NO_FATAL_FAILURE(one_stroke(o));
  auto& [sh, s, doc, front, first] = o;
  std::string err;
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.stop());
  EXPECT_FALSE(s->acquire(kId, &err)) << "PostgreSQL is down";
  EXPECT_FALSE(err.empty()) << "a store that cannot answer says so (it is not \"no such document\")";
  ASSERT_TRUE(pg.start());
  auto epoch = s->acquire(kId, &err);
  ASSERT_TRUE(epoch) << err;
  Delta d = apply_ok(*doc, stroke(front, line_points({260, 250}, {400, 260}, 30), 8, kBlue), 1);
  EXPECT_EQ(s->append(kId, *epoch, d, &err), store::AppendResult::ok) << err;
  auto sd = s->load(kId, &err);
  ASSERT_TRUE(sd) << err;
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
}

TEST(SharedStore, AServerThatCannotReachPostgresSaysSo) {
  std::string err;
  store::StoreOptions o;
  TempDir blobs;
  o.blobs = blobs.str();
  EXPECT_FALSE(store::Store::open("postgresql://nobody:secret@127.0.0.1:1/none", o, &err));
  EXPECT_NE(err.find("cannot connect"), std::string::npos) << err;
  EXPECT_EQ(err.find("secret"), std::string::npos) << "no password in the message: " << err;
  o.blobs.clear();
  EXPECT_FALSE(store::Store::open("postgresql://127.0.0.1:1/none", o, &err));
  EXPECT_NE(err.find("--blobs"), std::string::npos) << err;
}

namespace {

// s3rver (npm, an S3 look-alike) in a child process on a free loopback port.
struct S3rver {
  pid_t pid = -1;
  uint16_t port = 0;
  TempDir dir{"chameleon-s3-"};
  S3rver() {
    const std::string bin = std::string(CHAMELEON_SOURCE_DIR) + "/node_modules/.bin/s3rver";
    if (!fs::exists(bin)) return;
    port = free_loopback_port();
    pid = ::fork();
    if (pid == 0) {
      const std::string p = std::to_string(port), d = dir.str();
      ::execl(bin.c_str(), bin.c_str(), "-d", d.c_str(), "-a", "127.0.0.1", "-p", p.c_str(), "--configure-bucket",
              "chameleon", "--silent", static_cast<char*>(nullptr));
      std::_Exit(127);
    }
  }
  ~S3rver() {
    if (pid > 0) {
      ::kill(pid, SIGTERM);
      ::waitpid(pid, nullptr, 0);
    }
  }
  std::string location() const {
    return "s3://chameleon/docs?endpoint=http://127.0.0.1:" + std::to_string(port) + "&region=us-east-1";
  }
};

}  // namespace

// The same store with its objects on S3 (signed with SigV4 by libcurl), against s3rver.
TEST(SharedStore, ObjectsOnS3RestoreAndFenceTheSame) {
  S3rver s3;
  ASSERT_GT(s3.pid, 0) << "node_modules/.bin/s3rver is missing (scripts/setup.sh runs npm install)";
  ::setenv("AWS_ACCESS_KEY_ID", "S3RVER", 1);
  ::setenv("AWS_SECRET_ACCESS_KEY", "S3RVER", 1);
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string uri = pg.fresh_database("s3");
  store::StoreOptions o;
  o.blobs = s3.location();
  std::string err;
  std::unique_ptr<store::Store> s;
  for (int i = 0; i < 100 && !s; ++i) {  // s3rver takes a moment to listen
    s = store::Store::open(uri, o, &err);
    if (!s) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_TRUE(s) << err;
  ASSERT_TRUE(s->create_document(record_for(kId, kMesh), &err)) << err;
  auto doc = open_document(kMesh);
  paint_session(*doc, *s, kId);
  size_t objects = 0;
  for (const auto& e : fs::recursive_directory_iterator(s3.dir.path)) objects += e.is_regular_file();
  EXPECT_GT(objects, 0u) << "the patches went to the object store";
  auto sd = s->load(kId, &err);
  ASSERT_TRUE(sd) << err;
  auto back = restore_ok(*sd);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->state_hash(), doc->state_hash());
  // Fencing is the database's: the same with objects on S3.
  auto other = store::Store::open(uri, o, &err);
  ASSERT_TRUE(other) << err;
  ASSERT_TRUE(other->acquire(kId, &err)) << err;
  Delta late = apply_ok(*doc, stroke(view(*doc, "front", W, H), line_points({260, 240}, {400, 250}, 20), 9, kBlue), 1);
  EXPECT_EQ(s->append(kId, 1, late, &err), store::AppendResult::fenced);
  // Credentials the store does not know are refused with the reason (s3rver checks the key id,
  // not the signature), and so is a missing endpoint.
  ::setenv("AWS_ACCESS_KEY_ID", "NOBODY", 1);
  {
    auto bad = store::BlobStore::open(s3.location(), &err);
    EXPECT_FALSE(bad && bad->put({{"x/1-1.pngs", "bytes"}}, &err)) << "a write with unknown credentials went through";
    EXPECT_NE(err.find("403"), std::string::npos) << err;
  }
  ::setenv("AWS_ACCESS_KEY_ID", "S3RVER", 1);
  ::unsetenv("AWS_ENDPOINT_URL");
  ::unsetenv("AWS_ENDPOINT_URL_S3");
  EXPECT_FALSE(store::BlobStore::open("s3://chameleon", &err));
  EXPECT_NE(err.find("endpoint"), std::string::npos) << err;
  // The address where AWS tools look for it works as well as one in the URI.
  ::setenv("AWS_ENDPOINT_URL", ("http://127.0.0.1:" + std::to_string(s3.port)).c_str(), 1);
  EXPECT_TRUE(store::BlobStore::open("s3://chameleon/docs", &err)) << err;
  ::unsetenv("AWS_ENDPOINT_URL");
}
