// Durable documents: every document's mesh file, its patches (PNG), its operation log (deltas
// with face entries before / after) and the user tokens that own undo history. The embedded
// default is one SQLite database (WAL) under the data dir (this file's SqliteStore, store.cpp;
// PROTOCOL.md §9.8); several servers share PostgreSQL + a blob store instead (pg_store.cpp,
// blob_store.h; §9.10). What follows is said of the SQLite store; the shared one keeps the
// same rules, with patches as objects and an epoch per document (class Store below).
//
// Restoring: load() gives the mesh bytes and the deltas in seq order with their patches decoded;
// restore_document() builds a Document from the mesh and Document::replay()s each delta (nothing
// is rendered). The result has the same state_hash() and the same per-user undo / redo stacks as
// the document that produced the deltas.
//
// Durability: append() writes one delta and its new patches in ONE transaction and returns only
// after COMMIT; with synchronous=FULL (the default) the delta survives a crash or power loss
// from then on, so the caller acknowledges the operation after append() returns.
//
// Storage stays bounded (what grows, and how it is kept down):
//  - patches: collect() deletes the rows of patches that no face and no possible undo / redo
//    reaches (Document::reachable_patches()). Their ids stay listed in the delta that made them;
//    at load such a delta gets a 1x1 placeholder under that id (replay needs the id to exist;
//    nothing reachable ever shows it, and restore_document() drops placeholders again with
//    collect_garbage(), failing if one is still reachable).
//  - deltas: `before` entries are never stored (they are what the state held just before the
//    delta, rebuilt while replaying), only `after` (u32 face + 44 bytes, zlib). compact() folds
//    every delta that no user's undo / redo stack still holds (older than every user's kept undo
//    depth, DocumentOptions::max_undo_steps, or undone and then overwritten by a new
//    operation): it drops the changes of faces that a later delta sets again, except where that
//    later delta is still held (its rebuilt `before` must stay exact). What remains of all
//    folded deltas together is about one entry per face (a checkpoint of the face entries,
//    spread over the deltas that set them last), plus one small fixed row per operation (seq,
//    user, op, target, patch ids: ~50 bytes with SQLite's overhead) — that row is what still
//    grows, linearly in operations; everything else is bounded by faces + kept undo steps +
//    live texels.
//  - the mesh file is stored once, as uploaded.
//
// Safety: nothing given by a client becomes a path; document ids, names and tokens are stored as
// data. Only `data_dir/chameleon.db` (plus SQLite's -wal / -shm beside it) is a file.
//
// Threads: every method takes an internal mutex; one Store can be used from several threads.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <unordered_set>
#include <utility>
#include <variant>
#include <vector>

#include "document.h"
#include "mesh_io.h"

namespace chameleon::store {

// 2: face entries in delta blobs carry their detail requirement (detail.h). Version 1 files are
// read (their faces' detail is derived from the patches they show) and marked 2 on open.
constexpr int kSchemaVersion = 6;
constexpr const char* kDatabaseFile = "chameleon.db";

struct StoreOptions {
  // PostgreSQL only: where patch PNGs go (a folder every server shares), and this server's name
  // in the ownership rows (informational).
  std::string blobs;
  std::string owner;
  bool synchronous_full = true;  // false: synchronous=NORMAL (WAL: durable against process
                                 // crashes, a power loss may drop the last commits)
  int png_level = 1;             // zlib level of stored patches, clamped to 1..3
  bool full_integrity_check = false;  // integrity_check at open instead of quick_check
  // quick_check (or integrity_check) at open: it reads the whole file, so a server that loads
  // documents lazily skips it (each document is checked when it loads: SQLite reports a damaged
  // page it reads, the row checksums a changed row); the header checks always run.
  bool check_whole_file = true;
};

// A document's fixed part, written once by create_document().
struct DocumentRecord {
  std::string id;          // opaque, chosen by the server (never a path)
  std::string name;        // display name
  std::string mesh_name;   // file name as uploaded ("bunny.obj"): its extension picks the loader
  std::string mesh_format; // "obj", "ply", "glb", ... (informational)
  std::string mesh_bytes;  // the uploaded file, byte for byte
  DocumentOptions options;
  int64_t created_unix_ms = 0;
  // How the document is shown, the same for every client (schema 5, PROTOCOL.md §9.8): a JSON
  // object, today {"up":"y"|"z"} (the axis the preset views keep up).
  std::string settings = "{}";
};

struct StoredUser {
  std::string token;
  UserId user = 0;
};

struct StoredDocument {
  DocumentRecord record;
  // seq 1, 2, 3 ... with new_patches decoded. FaceChange::before is stored only where
  // befores_stored[i]; elsewhere it is left empty and restore_document() rebuilds it while
  // replaying (it is the entry the face held just before the delta).
  std::vector<Delta> deltas;
  std::vector<bool> befores_stored;
  std::vector<StoredUser> users;   // tokens and the user ids they stand for
  std::vector<PatchId> placeholders;  // collected patches given a 1x1 stand-in (see above)
};

struct StoreStats {
  uint64_t file_bytes = 0;   // chameleon.db + -wal on disk
  uint64_t used_bytes = 0;   // (page_count - freelist_count) * page_size
  uint64_t patches = 0, patch_bytes = 0;
  uint64_t deltas = 0, delta_bytes = 0;
};

struct CompactStats {
  size_t deltas_folded = 0;     // deltas rewritten this time
  size_t faces_dropped = 0;     // face changes removed from them
};

// What collect + compact need from the document, taken on the thread that owns it (cheap: no
// pixels) so that the database work can run on the store's own thread while painting goes on.
struct CompactionPlan {
  uint64_t seq = 0;                        // the document's seq when the plan was made
  uint64_t epoch = 0;                      // the owner's epoch (a stale owner compacts nothing)
  std::vector<PatchId> live;               // patches the document may still show
  std::unordered_set<uint64_t> held;       // deltas an undo / redo may still read
  std::vector<std::vector<FaceChange>> kept_of;  // by seq: the face changes a folded delta keeps
};
CompactionPlan plan_compaction(const Document& doc);

// What an append did. `fenced`: the document has another owner now (a newer epoch, another
// server opened it): nothing was written, and the caller must give the document up (its clients
// are closed with "moved", PROTOCOL.md §9.8). Only a shared store (PostgreSQL) fences.
enum class AppendResult { ok, fenced, failed };
// Makes the PNG of a delta's new patch (Store::append).
using PngFor = std::function<std::string(const Patch&)>;

// The document store: where documents, their operation logs, patches and users are kept.
// Two backends, one contract (the tests run against both where a PostgreSQL server is at hand):
//  - SQLite (the embedded default): DIR/chameleon.db, one process; every epoch is 1.
//  - PostgreSQL + a blob store (several servers, PROTOCOL.md §9.10): rows in PostgreSQL, patch
//    PNGs in the blob store (written before the delta commits, under keys that include the
//    writer's epoch), and one ownership row per document: acquire() bumps the epoch, and an
//    append commits only while the epoch and the previous seq still match (fencing).
class Store {
 public:
  // `location`: a folder (SQLite, DIR/chameleon.db) or a postgres:// / postgresql:// URI, which
  // needs options.blobs. Refuses, with an error naming the file or server and the problem, a
  // file that is not a SQLite database, a truncated or damaged one (header size check + PRAGMA
  // quick_check / integrity_check), an empty file, a database of another schema version or of
  // something else, and a PostgreSQL server that cannot be reached.
  static std::unique_ptr<Store> open(const std::string& location, const StoreOptions& options,
                                     std::string* error);
  virtual ~Store() = default;
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  const std::string& path() const { return path_; }  // the file, or the server (no password)
  const StoreOptions& options() const { return options_; }
  // Several servers share it: documents are loaded when first asked for (acquire + load), every
  // append is fenced, and owners check their epochs (epochs()) to learn they are stale.
  virtual bool shared() const { return false; }

  virtual bool create_document(const DocumentRecord& record, std::string* error = nullptr) = 0;
  virtual bool rename_document(const std::string& doc_id, const std::string& name, std::string* error = nullptr) = 0;
  virtual bool set_document_settings(const std::string& doc_id, const std::string& settings_json,
                                     std::string* error = nullptr) = 0;
  virtual bool remove_document(const std::string& doc_id, std::string* error = nullptr) = 0;
  virtual std::vector<std::string> document_ids(std::string* error = nullptr) = 0;

  // Takes the document over: its epoch goes up by one and is returned (SQLite: always 1).
  // nullopt with *error empty: no such document.
  virtual std::optional<uint64_t> acquire(const std::string& doc_id, std::string* error = nullptr);
  // The current epoch of each document asked for that still exists (a lease check).
  virtual std::optional<std::vector<std::pair<std::string, uint64_t>>> epochs(const std::vector<std::string>& doc_ids,
                                                                              std::string* error = nullptr);

  // One transaction: the delta row and its new patches (PNG). Returns after COMMIT. `epoch` 0
  // appends whoever owns the document (single-process use, tests); else the append is fenced.
  // `png`, when given, makes each new patch's PNG (a server shares the one it streams);
  // otherwise the store encodes at its own level.
  virtual AppendResult append(const std::string& doc_id, uint64_t epoch, const Delta& delta,
                              std::string* error = nullptr, const PngFor& png = {}) = 0;
  bool append(const std::string& doc_id, const Delta& delta, std::string* error = nullptr) {
    return append(doc_id, 0, delta, error) == AppendResult::ok;
  }
  // Records that `token` stands for `user` in the document (idempotent).
  virtual bool put_user(const std::string& doc_id, const std::string& token, UserId user,
                        std::string* error = nullptr) = 0;

  // Every document, ordered by creation; nullopt + *error on a read or decode failure.
  std::optional<std::vector<StoredDocument>> load_all(std::string* error = nullptr);
  virtual std::optional<StoredDocument> load(const std::string& doc_id, std::string* error = nullptr) = 0;
  // One committed patch (PNG decoded); null + *error if it is not there or does not decode.
  virtual PatchPtr load_patch(const std::string& doc_id, PatchId id, std::string* error = nullptr) = 0;

  // Deletes the document's patch rows whose ids are not in `live` (sorted or not). Returns how
  // many were deleted, or -1 on error. `epoch` as for append (a stale owner deletes nothing).
  virtual long collect(const std::string& doc_id, const std::vector<PatchId>& live, std::string* error = nullptr,
                       uint64_t epoch = 0) = 0;
  // Folds deltas no undo / redo can reach any more (see the header comment); `doc` is the
  // document the deltas were appended from, at its current seq.
  std::optional<CompactStats> compact(const std::string& doc_id, const Document& doc, std::string* error = nullptr);
  virtual std::optional<CompactStats> compact(const std::string& doc_id, const CompactionPlan& plan,
                                              std::string* error = nullptr) = 0;
  // collect() of Document::reachable_patches() and of both sides of every delta still on an
  // undo / redo stack (a little more than reachable_patches(): see the .cpp), then compact().
  bool collect_and_compact(const std::string& doc_id, const Document& doc, std::string* error = nullptr);
  // The same from a plan made earlier (plan_compaction), after the appends up to plan.seq.
  bool collect_and_compact(const std::string& doc_id, const CompactionPlan& plan, std::string* error = nullptr);

  virtual StoreStats stats(std::string* error = nullptr) = 0;
  // SQLite: moves the WAL into the database file (PRAGMA wal_checkpoint(TRUNCATE)).
  virtual bool checkpoint(std::string* /*error*/ = nullptr) { return true; }
  // A small real write (and its removal) in one transaction: whether the store takes writes
  // now (after a full disk or a lost database connection). Changes nothing that is stored.
  virtual bool probe_write(std::string* error = nullptr) = 0;

 protected:
  Store() = default;
  std::string path_;
  StoreOptions options_;
};

// Builds the document from a stored one: parses the mesh bytes (load_mesh_bytes, no external
// files), replays every delta, drops placeholder patches. Error strings name the document.
std::variant<std::unique_ptr<Document>, std::string> restore_document(const StoredDocument& stored,
                                                                      Renderer& renderer,
                                                                      const LoadOptions& load = {});

// The compact binary form of face changes (exposed for tests): per face u32 face, then the
// entries (u64 patch, 6 x f32 uv, 3 x f32 q, 3 x f32 detail since schema 2) before (unless
// folded) and after, row by row,
// zlib-compressed (level 1). Exact: floats keep their bits. (Row-major beats a column-major,
// byte-plane split layout here by ~1.5x: neighbouring faces share corner UVs bit for bit, which
// zlib finds as repeats.)
std::string encode_faces(const std::vector<FaceChange>& faces, bool with_before);
bool decode_faces(std::string_view blob, std::vector<FaceChange>& out, std::string* error,
                  bool* had_before = nullptr, bool* had_detail = nullptr);

std::string options_to_json(const DocumentOptions& o);
bool options_from_json(const std::string& s, DocumentOptions& o, std::string* error);

}  // namespace chameleon::store
