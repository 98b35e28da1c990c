// The shared document store (PROTOCOL.md §9.10): rows in PostgreSQL (libpq), patch PNGs in a
// blob store. One ownership row per document (its epoch, in `documents`): acquire() bumps it;
// append / collect / compact run in one transaction that first locks the row and goes on only
// while the epoch is the caller's (fencing), so a server that lost a document can never write
// into its log. Blobs are written (and synced) before the delta commits, under keys that include
// the writer's epoch (one object per delta, its PNGs back to back: one file sync, not one per
// patch); a fenced or failed append removes what it wrote.
#include <libpq-fe.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <unordered_set>

#include "blob_store.h"
#include "png_codec.h"
#include "store_rows.h"

namespace chameleon::store {

namespace {

constexpr int kPgSchemaVersion = 1;

const char* kPgSchema = R"SQL(
CREATE TABLE IF NOT EXISTS chameleon_schema (version BIGINT NOT NULL);
CREATE TABLE IF NOT EXISTS documents (
  id          TEXT PRIMARY KEY,
  name        TEXT NOT NULL,
  mesh_name   TEXT NOT NULL,
  mesh_format TEXT NOT NULL,
  mesh        BYTEA NOT NULL,
  options     TEXT NOT NULL,
  created     BIGINT NOT NULL,
  seq         BIGINT NOT NULL DEFAULT 0,
  settings    TEXT NOT NULL DEFAULT '{}',
  epoch       BIGINT NOT NULL DEFAULT 1,     -- the owner's epoch: bumped by every acquire
  owner       TEXT NOT NULL DEFAULT '',      -- who took it last (informational)
  owned_at    TIMESTAMPTZ NOT NULL DEFAULT now(),
  ord         BIGSERIAL
);
CREATE TABLE IF NOT EXISTS deltas (
  doc         TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  seq         BIGINT NOT NULL,
  epoch       BIGINT NOT NULL,               -- the epoch it was appended under
  user_id     BIGINT NOT NULL,
  op          TEXT NOT NULL,
  target_seq  BIGINT,
  new_patches BYTEA NOT NULL,
  faces       BYTEA NOT NULL,
  nfaces      BIGINT NOT NULL,
  folded      BOOLEAN NOT NULL DEFAULT false,
  boundaries  BYTEA NOT NULL,
  base_before BIGINT,
  base_after  BIGINT,
  total_ms    DOUBLE PRECISION NOT NULL,
  refinements BYTEA,
  gesture     BIGINT,
  targets     BYTEA,
  PRIMARY KEY (doc, seq)
);
CREATE TABLE IF NOT EXISTS patches (
  doc    TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  id     BIGINT NOT NULL,
  seq    BIGINT NOT NULL,
  epoch  BIGINT NOT NULL,
  width  BIGINT NOT NULL,
  height BIGINT NOT NULL,
  blob   TEXT NOT NULL,                      -- the object that holds its PNG (one per delta)
  at     BIGINT NOT NULL,                    -- where in the object
  bytes  BIGINT NOT NULL,
  PRIMARY KEY (doc, id)
);
CREATE TABLE IF NOT EXISTS users (
  doc     TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  token   TEXT NOT NULL,
  user_id BIGINT NOT NULL,
  PRIMARY KEY (doc, token)
);
-- Row checksums (store_rows.h), added to databases made before them; NULL in older rows.
ALTER TABLE deltas ADD COLUMN IF NOT EXISTS faces_crc BIGINT;
ALTER TABLE deltas ADD COLUMN IF NOT EXISTS rest_crc BIGINT;
)SQL";

struct ResultFree {
  void operator()(PGresult* r) const { PQclear(r); }
};
using Result = std::unique_ptr<PGresult, ResultFree>;

// One query parameter: text, or binary (BYTEA); null when absent.
struct Param {
  std::string value;
  bool binary = false;
  bool null = false;
  Param() : null(true) {}
  Param(std::string v, bool b = false) : value(std::move(v)), binary(b) {}
  Param(int64_t v) : value(std::to_string(v)) {}
  Param(uint64_t v) : value(std::to_string(v)) {}
  static Param opt(const std::optional<int64_t>& v) { return v ? Param(*v) : Param(); }
  static Param opt_blob(const std::optional<std::string>& v) { return v ? Param(*v, true) : Param(); }
};

// Binary results: integers big-endian, text raw.
int64_t be_i64(const char* p, int len) {
  uint64_t v = 0;
  for (int i = 0; i < len; ++i) v = v << 8 | uint8_t(p[i]);
  if (len == 4) return int32_t(uint32_t(v));
  return int64_t(v);
}

std::string exact(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string array_literal(const std::vector<std::string>& xs) {
  std::string s = "{";
  for (size_t i = 0; i < xs.size(); ++i) {
    if (i) s += ',';
    s += '"';
    for (char c : xs[i]) {
      if (c == '"' || c == '\\') s += '\\';
      s += c;
    }
    s += '"';
  }
  return s + "}";
}

std::string without_password(const std::string& uri) {
  const size_t scheme = uri.find("://");
  if (scheme == std::string::npos) return uri;
  const size_t at = uri.find('@', scheme + 3);
  const size_t slash = uri.find('/', scheme + 3);
  if (at == std::string::npos || (slash != std::string::npos && at > slash)) return uri;
  return uri.substr(0, scheme + 3) + uri.substr(at + 1);
}

class PgStore final : public Store {
 public:
  static std::unique_ptr<Store> open(const std::string& uri, const StoreOptions& options, std::string* error) {
    auto fail = [&](std::string why) -> std::unique_ptr<Store> {
      if (error) *error = std::move(why);
      return nullptr;
    };
    std::unique_ptr<PgStore> s(new PgStore());
    s->path_ = without_password(uri);
    s->options_ = options;
    s->options_.png_level = std::clamp(options.png_level, 1, 3);
    std::string why;
    s->blobs_ = BlobStore::open(options.blobs, &why);
    if (!s->blobs_) return fail(s->path_ + ": " + why);
    s->conn_ = PQconnectdb(uri.c_str());
    if (!s->conn_ || PQstatus(s->conn_) != CONNECTION_OK)
      return fail(s->path_ + ": cannot connect: " + (s->conn_ ? PQerrorMessage(s->conn_) : "out of memory"));
    PQsetNoticeProcessor(s->conn_, [](void*, const char*) {}, nullptr);
    // The schema, once, whichever server starts first (an advisory lock orders them).
    const std::string create = std::string("BEGIN; SELECT pg_advisory_xact_lock(7318255001);") + kPgSchema +
                               "INSERT INTO chameleon_schema SELECT " + std::to_string(kPgSchemaVersion) +
                               " WHERE NOT EXISTS (SELECT 1 FROM chameleon_schema); COMMIT;";
    if (!s->simple(create, &why)) return fail(s->path_ + ": cannot create the schema: " + why);
    Result r = s->query("SELECT version FROM chameleon_schema", {}, &why);
    if (!r || PQntuples(r.get()) != 1) return fail(s->path_ + ": cannot read the schema version: " + why);
    const int64_t v = s->i64(r, 0, 0);
    if (v != kPgSchemaVersion)
      return fail(s->path_ + ": schema version " + std::to_string(v) + ", this server reads version " +
                  std::to_string(kPgSchemaVersion));
    // The columns this version uses (a database made by another version says so here).
    for (const char* probe : {"SELECT id, name, mesh_name, mesh_format, mesh, options, created, seq, settings, epoch, owner, ord "
                              "FROM documents LIMIT 0",
                              "SELECT doc, seq, epoch, user_id, op, target_seq, new_patches, faces, nfaces, folded, "
                              "boundaries, base_before, base_after, total_ms, refinements, gesture, targets, faces_crc, rest_crc "
                              "FROM deltas LIMIT 0",
                              "SELECT doc, id, seq, epoch, width, height, blob, at, bytes FROM patches LIMIT 0",
                              "SELECT doc, token, user_id FROM users LIMIT 0"})
      if (!s->query(probe, {}, &why)) return fail(s->path_ + ": wrong schema: " + why);
    return s;
  }

  ~PgStore() override {
    if (conn_) PQfinish(conn_);
  }

  bool shared() const override { return true; }

  bool probe_write(std::string* error) override {
    std::lock_guard lock(mu_);
    // A transaction that writes and is rolled back: PostgreSQL is reachable and takes writes.
    if (simple("BEGIN; CREATE TEMP TABLE IF NOT EXISTS write_probe (b BYTEA); INSERT INTO write_probe VALUES "
               "('x'); ROLLBACK",
               error))
      return true;
    simple("ROLLBACK", nullptr);
    return false;
  }

  bool create_document(const DocumentRecord& r, std::string* error) override {
    std::lock_guard lock(mu_);
    return command("INSERT INTO documents(id, name, mesh_name, mesh_format, mesh, options, created, settings, owner) "
                   "VALUES ($1,$2,$3,$4,$5,$6,$7,$8,$9)",
                   {r.id, r.name, r.mesh_name, r.mesh_format, Param(r.mesh_bytes, true), options_to_json(r.options),
                    int64_t(r.created_unix_ms), r.settings, options_.owner},
                   error, "cannot store document " + r.id);
  }

  bool rename_document(const std::string& doc_id, const std::string& name, std::string* error) override {
    std::lock_guard lock(mu_);
    return command("UPDATE documents SET name = $2 WHERE id = $1", {doc_id, name}, error, "cannot rename " + doc_id);
  }

  bool set_document_settings(const std::string& doc_id, const std::string& settings, std::string* error) override {
    std::lock_guard lock(mu_);
    return command("UPDATE documents SET settings = $2 WHERE id = $1", {doc_id, settings}, error,
                   "cannot change the settings of " + doc_id);
  }

  bool remove_document(const std::string& doc_id, std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    auto bad = [&](const std::string& what) {
      simple("ROLLBACK", nullptr);
      return fail(error, "cannot remove " + doc_id + ": " + what);
    };
    if (!simple("BEGIN", &why)) return bad(why);
    Result r = query("WITH gone AS (DELETE FROM patches WHERE doc = $1 RETURNING blob) SELECT DISTINCT blob FROM gone", {doc_id}, &why);
    if (!r) return bad(why);
    std::vector<std::string> keys;
    for (int i = 0; i < PQntuples(r.get()); ++i) keys.push_back(text(r, i, 0));
    if (!query("DELETE FROM documents WHERE id = $1", {doc_id}, &why) || !simple("COMMIT", &why)) return bad(why);
    blobs_->remove(keys, nullptr);  // after the commit: an object nothing names is only litter
    return true;
  }

  std::vector<std::string> document_ids(std::string* error) override {
    std::lock_guard lock(mu_);
    std::vector<std::string> ids;
    std::string why;
    Result r = query("SELECT id FROM documents ORDER BY ord", {}, &why);
    if (!r) {
      fail(error, "cannot list documents: " + why);
      return ids;
    }
    for (int i = 0; i < PQntuples(r.get()); ++i) ids.push_back(text(r, i, 0));
    return ids;
  }

  std::optional<uint64_t> acquire(const std::string& doc_id, std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    Result r = query("UPDATE documents SET epoch = epoch + 1, owner = $2, owned_at = now() WHERE id = $1 RETURNING epoch",
                     {doc_id, options_.owner}, &why);
    if (!r) return fail(error, "cannot take " + doc_id + " over: " + why), std::nullopt;
    if (PQntuples(r.get()) == 0) {
      if (error) error->clear();
      return std::nullopt;
    }
    return uint64_t(i64(r, 0, 0));
  }

  std::optional<std::vector<std::pair<std::string, uint64_t>>> epochs(const std::vector<std::string>& doc_ids,
                                                                      std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    Result r = query("SELECT id, epoch FROM documents WHERE id = ANY($1::text[])", {array_literal(doc_ids)}, &why);
    if (!r) return fail(error, "cannot read epochs: " + why), std::nullopt;
    std::vector<std::pair<std::string, uint64_t>> out;
    for (int i = 0; i < PQntuples(r.get()); ++i) out.emplace_back(text(r, i, 0), uint64_t(i64(r, i, 1)));
    return out;
  }

  using Store::append;
  AppendResult append(const std::string& doc_id, uint64_t epoch, const Delta& d, std::string* error,
                      const PngFor& png_for) override {
    const rows::DeltaRow row = rows::encode(d);
    // The delta's patches as one object (PNGs back to back): one file and one sync per delta.
    std::string object;
    std::vector<std::pair<uint64_t, uint64_t>> spans;  // (at, bytes) of each patch
    for (const PatchPtr& p : d.new_patches) {
      const std::string png = png_for ? png_for(*p) : encode_patch_png(*p, options_.png_level);
      spans.emplace_back(object.size(), png.size());
      object += png;
    }
    std::lock_guard lock(mu_);
    std::string why;
    uint64_t key_epoch = epoch;
    if (key_epoch == 0) {
      Result r = query("SELECT epoch FROM documents WHERE id = $1", {doc_id}, &why);
      if (!r || PQntuples(r.get()) != 1) return fail(error, "no document " + doc_id + " to append to " + why), AppendResult::failed;
      key_epoch = uint64_t(i64(r, 0, 0));
    }
    std::vector<std::string> keys;
    if (!spans.empty()) keys.push_back(blob_key(doc_id, key_epoch, d.seq));
    // The object first: once the delta commits, every patch it names is there.
    if (!keys.empty() && !blobs_->put({{keys[0], object}}, &why))
      return fail(error, blobs_->describe() + ": " + why), AppendResult::failed;
    auto undo = [&](AppendResult res, const std::string& what) {
      simple("ROLLBACK", nullptr);
      // The objects written for nothing go, except any a committed row names (the same seq
      // appended twice writes the same keys).
      std::string e;
      std::vector<std::string> unnamed = keys;
      if (Result named = query("SELECT blob FROM patches WHERE doc = $1 AND blob = ANY($2::text[])",
                               {doc_id, array_literal(keys)}, &e)) {
        std::unordered_set<std::string> keep;
        for (int i = 0; i < PQntuples(named.get()); ++i) keep.insert(text(named, i, 0));
        unnamed.erase(std::remove_if(unnamed.begin(), unnamed.end(), [&](const std::string& k) { return keep.count(k) > 0; }),
                      unnamed.end());
        blobs_->remove(unnamed, nullptr);
      }
      if (res == AppendResult::failed) fail(error, what);
      else if (error) *error = what;  // fenced: not an error of this server
      return res;
    };
    if (!simple("BEGIN", &why)) return undo(AppendResult::failed, "begin: " + why);
    Result own = query("SELECT epoch, seq FROM documents WHERE id = $1 FOR UPDATE", {doc_id}, &why);
    if (!own) return undo(AppendResult::failed, "append to " + doc_id + ": " + why);
    if (PQntuples(own.get()) != 1) return undo(AppendResult::failed, "no document " + doc_id + " to append to");
    const uint64_t now_epoch = uint64_t(i64(own, 0, 0)), now_seq = uint64_t(i64(own, 0, 1));
    if (epoch != 0 && now_epoch != epoch)
      return undo(AppendResult::fenced, doc_id + " is owned at epoch " + std::to_string(now_epoch) + ", not " +
                                            std::to_string(epoch));
    if (now_seq + 1 != d.seq)
      return undo(epoch != 0 ? AppendResult::fenced : AppendResult::failed,
                  doc_id + ": seq " + std::to_string(d.seq) + " does not follow the stored " + std::to_string(now_seq));
    if (!command("INSERT INTO deltas(doc, seq, epoch, user_id, op, target_seq, new_patches, faces, nfaces, boundaries, "
                 "base_before, base_after, total_ms, refinements, gesture, targets, faces_crc, rest_crc) "
                 "VALUES ($1,$2,$3,$4,$5,$6,$7,$8,$9,$10,$11,$12,$13,$14,$15,$16,$17,$18)",
                 {doc_id, row.seq, key_epoch, row.user, row.op, Param::opt(row.target_seq), Param(row.new_patches, true),
                  Param(row.faces, true), row.nfaces, Param(row.boundaries, true), Param::opt(row.base_before),
                  Param::opt(row.base_after), Param(exact(row.total_ms)), Param::opt_blob(row.refinements),
                  Param::opt(row.gesture), Param::opt_blob(row.targets), Param::opt(row.faces_crc),
                  Param::opt(row.rest_crc)},
                 &why, "cannot store delta " + std::to_string(d.seq)))
      return undo(AppendResult::failed, why);
    for (size_t i = 0; i < d.new_patches.size(); ++i) {
      const Patch& p = *d.new_patches[i];
      if (!command("INSERT INTO patches(doc, id, seq, epoch, width, height, blob, at, bytes) "
                   "VALUES ($1,$2,$3,$4,$5,$6,$7,$8,$9)",
                   {doc_id, uint64_t(p.id), d.seq, key_epoch, int64_t(p.image.width), int64_t(p.image.height), keys[0],
                    spans[i].first, spans[i].second},
                   &why, "cannot store patch " + std::to_string(p.id)))
        return undo(AppendResult::failed, why);
    }
    if (!command("UPDATE documents SET seq = $2 WHERE id = $1", {doc_id, d.seq}, &why, "seq"))
      return undo(AppendResult::failed, why);
    if (!simple("COMMIT", &why)) return undo(AppendResult::failed, "commit: " + why);
    return AppendResult::ok;
  }

  bool put_user(const std::string& doc_id, const std::string& token, UserId user, std::string* error) override {
    std::lock_guard lock(mu_);
    return command("INSERT INTO users(doc, token, user_id) VALUES ($1,$2,$3) "
                   "ON CONFLICT (doc, token) DO UPDATE SET user_id = excluded.user_id",
                   {doc_id, token, int64_t(user)}, error, "cannot store a user of " + doc_id);
  }

  std::optional<StoredDocument> load(const std::string& doc_id, std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    if (!simple("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY", &why)) return fail(error, why), std::nullopt;
    auto r = load_locked(doc_id, error);
    simple("COMMIT", nullptr);
    return r;
  }

  PatchPtr load_patch(const std::string& doc_id, PatchId id, std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    Result r = query("SELECT width, height, blob, at, bytes FROM patches WHERE doc = $1 AND id = $2",
                     {doc_id, uint64_t(id)}, &why);
    if (!r || PQntuples(r.get()) != 1) return fail(error, "patch " + std::to_string(id) + " is not in the store " + why), nullptr;
    auto object = blobs_->get(text(r, 0, 2), &why);
    auto png = object ? slice(*object, i64(r, 0, 3), i64(r, 0, 4), &why) : std::nullopt;
    if (!png) return fail(error, "patch " + std::to_string(id) + ": " + why), nullptr;
    std::string e;
    PatchPtr p = rows::decode_patch(id, *png, i64(r, 0, 0), i64(r, 0, 1), e);
    if (!p && error) *error = e;
    return p;
  }

  long collect(const std::string& doc_id, const std::vector<PatchId>& live, std::string* error, uint64_t epoch) override {
    std::unordered_set<PatchId> keep(live.begin(), live.end());
    std::lock_guard lock(mu_);
    std::string why;
    auto bad = [&](const std::string& what) {
      simple("ROLLBACK", nullptr);
      fail(error, "collect " + doc_id + ": " + what);
      return -1L;
    };
    if (!simple("BEGIN", &why)) return bad(why);
    if (!owned(doc_id, epoch, &why)) {
      simple("ROLLBACK", nullptr);
      return why.empty() ? 0L : bad(why);  // a stale owner collects nothing
    }
    Result r = query("SELECT id FROM patches WHERE doc = $1", {doc_id}, &why);
    if (!r) return bad(why);
    std::string dead = "{";
    long n = 0;
    for (int i = 0; i < PQntuples(r.get()); ++i)
      if (!keep.count(PatchId(i64(r, i, 0)))) dead += (n++ ? "," : "") + std::to_string(i64(r, i, 0));
    dead += "}";
    std::vector<std::string> gone;  // objects none of whose patches is left
    if (n) {
      Result g = query("WITH d AS (DELETE FROM patches WHERE doc = $1 AND id = ANY($2::bigint[]) RETURNING blob) "
                       "SELECT DISTINCT blob FROM d WHERE NOT EXISTS "
                       "(SELECT 1 FROM patches p WHERE p.doc = $1 AND p.blob = d.blob AND NOT p.id = ANY($2::bigint[]))",
                       {doc_id, dead}, &why);
      if (!g) return bad(why);
      for (int i = 0; i < PQntuples(g.get()); ++i) gone.push_back(text(g, i, 0));
    }
    if (!simple("COMMIT", &why)) return bad(why);
    blobs_->remove(gone, nullptr);
    return n;
  }

  using Store::compact;
  std::optional<CompactStats> compact(const std::string& doc_id, const CompactionPlan& plan, std::string* error) override {
    std::lock_guard lock(mu_);
    std::string why;
    auto bad = [&](const std::string& what) -> std::optional<CompactStats> {
      simple("ROLLBACK", nullptr);
      fail(error, "compact " + doc_id + ": " + what);
      return std::nullopt;
    };
    if (!simple("BEGIN", &why)) return bad(why);
    if (!owned(doc_id, plan.epoch, &why)) {
      simple("ROLLBACK", nullptr);
      return why.empty() ? std::optional<CompactStats>(CompactStats{}) : bad(why);
    }
    Result r = query("SELECT seq, nfaces, folded FROM deltas WHERE doc = $1 AND seq <= $2", {doc_id, plan.seq}, &why);
    if (!r) return bad(why);
    CompactStats stats;
    for (int i = 0; i < PQntuples(r.get()); ++i) {
      const uint64_t seq = uint64_t(i64(r, i, 0));
      const int64_t nfaces = i64(r, i, 1);
      const bool folded = PQgetvalue(r.get(), i, 2)[0] != 0;
      if (plan.held.count(seq) || seq == 0 || seq >= plan.kept_of.size()) continue;
      const std::vector<FaceChange>& kept = plan.kept_of[seq];
      if (folded && int64_t(kept.size()) == nfaces) continue;
      const std::string faces = kept.empty() ? std::string() : encode_faces(kept, false);
      if (!command("UPDATE deltas SET faces = $3, nfaces = $4, folded = true, faces_crc = $5 WHERE doc = $1 AND seq = $2",
                   {doc_id, seq, Param(faces, true), int64_t(kept.size()), rows::faces_crc_of(faces)},
                   &why, "fold"))
        return bad(why);
      ++stats.deltas_folded;
      stats.faces_dropped += size_t(std::max<int64_t>(0, nfaces - int64_t(kept.size())));
    }
    if (!simple("COMMIT", &why)) return bad(why);
    return stats;
  }

  StoreStats stats(std::string* error) override {
    std::lock_guard lock(mu_);
    StoreStats s;
    std::string why;
    Result r = query("SELECT pg_database_size(current_database()), (SELECT count(*) FROM patches), "
                     "(SELECT coalesce(sum(bytes), 0)::bigint FROM patches), (SELECT count(*) FROM deltas), "
                     "(SELECT coalesce(sum(length(faces) + length(new_patches) + length(boundaries) + 40), 0)::bigint FROM deltas)",
                     {}, &why);
    if (!r || PQntuples(r.get()) != 1) {
      fail(error, why);
      return s;
    }
    s.file_bytes = s.used_bytes = uint64_t(i64(r, 0, 0));
    s.patches = uint64_t(i64(r, 0, 1));
    s.patch_bytes = uint64_t(i64(r, 0, 2));
    s.deltas = uint64_t(i64(r, 0, 3));
    s.delta_bytes = uint64_t(i64(r, 0, 4));
    return s;
  }

 private:
  PgStore() = default;

  // The object of one delta's patches: DOC/EPOCH-SEQ.pngs (PNGs back to back).
  static std::string blob_key(const std::string& doc_id, uint64_t epoch, uint64_t seq) {
    return doc_id + "/" + std::to_string(epoch) + "-" + std::to_string(seq) + ".pngs";
  }

  // One patch's PNG out of its object; nullopt + *why when the object is short or missing.
  static std::optional<std::string_view> slice(const std::string& object, int64_t at, int64_t bytes, std::string* why) {
    if (at < 0 || bytes < 0 || uint64_t(at) + uint64_t(bytes) > object.size()) {
      *why = "the object is shorter than the patch recorded in it";
      return std::nullopt;
    }
    return std::string_view(object).substr(size_t(at), size_t(bytes));
  }

  bool fail(std::string* error, const std::string& why) const {
    if (error) *error = why.rfind(path_ + ": ", 0) == 0 ? why : path_ + ": " + why;
    return false;
  }

  // Locks the document's row; true when `epoch` (0: any) still owns it. *why empty when it is
  // only stale or gone.
  bool owned(const std::string& doc_id, uint64_t epoch, std::string* why) {
    why->clear();
    Result r = query("SELECT epoch FROM documents WHERE id = $1 FOR UPDATE", {doc_id}, why);
    if (!r) return false;
    return PQntuples(r.get()) == 1 && (epoch == 0 || uint64_t(i64(r, 0, 0)) == epoch);
  }

  // A connection PostgreSQL dropped (a restart, a failover) is made again before a statement
  // that is not inside a transaction; inside one the transaction is lost and the caller fails.
  void reconnect_if_lost() {
    if (in_tx_ || PQstatus(conn_) == CONNECTION_OK) return;
    PQreset(conn_);
    if (PQstatus(conn_) == CONNECTION_OK) PQsetNoticeProcessor(conn_, [](void*, const char*) {}, nullptr);
  }

  // A statement outside a transaction that failed because the connection was found dead only
  // now (PostgreSQL restarted since the last one) is sent once more on a new connection, so
  // that the first request after a restart succeeds.
  bool lost_just_now(PGresult* r) {
    const auto st = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
    if (in_tx_ || st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK || PQstatus(conn_) == CONNECTION_OK) return false;
    reconnect_if_lost();
    return PQstatus(conn_) == CONNECTION_OK;
  }

  bool simple(const std::string& sql, std::string* why) {
    reconnect_if_lost();
    Result r(PQexec(conn_, sql.c_str()));
    if (lost_just_now(r.get())) r.reset(PQexec(conn_, sql.c_str()));
    const auto st = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
    const bool ok = st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK;
    const bool begin = sql.rfind("BEGIN", 0) == 0 && sql.find("COMMIT") == std::string::npos;
    if (begin) in_tx_ = ok;
    if (sql == "COMMIT" || sql == "ROLLBACK") in_tx_ = false;
    if (ok) return true;
    if (why) *why = PQerrorMessage(conn_);
    return false;
  }

  Result query(const std::string& sql, const std::vector<Param>& params, std::string* why) {
    reconnect_if_lost();
    std::vector<const char*> values(params.size());
    std::vector<int> lengths(params.size()), formats(params.size());
    for (size_t i = 0; i < params.size(); ++i) {
      values[i] = params[i].null ? nullptr : params[i].value.data();
      lengths[i] = int(params[i].value.size());
      formats[i] = params[i].binary ? 1 : 0;
    }
    Result r(PQexecParams(conn_, sql.c_str(), int(params.size()), nullptr, values.data(), lengths.data(),
                          formats.data(), 1));
    if (lost_just_now(r.get()))
      r.reset(PQexecParams(conn_, sql.c_str(), int(params.size()), nullptr, values.data(), lengths.data(),
                           formats.data(), 1));
    const auto st = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
    if (st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK) return r;
    if (why) *why = PQerrorMessage(conn_);
    return nullptr;
  }

  bool command(const std::string& sql, const std::vector<Param>& params, std::string* error, const std::string& what) {
    std::string why;
    if (query(sql, params, &why)) return true;
    return fail(error, what + ": " + why);
  }

  static bool null(const Result& r, int row, int col) { return PQgetisnull(r.get(), row, col) != 0; }
  static int64_t i64(const Result& r, int row, int col) {
    return be_i64(PQgetvalue(r.get(), row, col), PQgetlength(r.get(), row, col));
  }
  static std::string text(const Result& r, int row, int col) {
    return std::string(PQgetvalue(r.get(), row, col), size_t(PQgetlength(r.get(), row, col)));
  }
  static double f64(const Result& r, int row, int col) {
    const uint64_t bits = uint64_t(be_i64(PQgetvalue(r.get(), row, col), 8));
    double v;
    std::memcpy(&v, &bits, 8);
    return v;
  }

  std::optional<StoredDocument> load_locked(const std::string& doc_id, std::string* error) {
    auto bad = [&](const std::string& why) -> std::optional<StoredDocument> {
      fail(error, "document " + doc_id + ": " + why);
      return std::nullopt;
    };
    std::string why;
    StoredDocument out;
    uint64_t last_seq = 0;
    {
      Result r = query("SELECT id, name, mesh_name, mesh_format, mesh, options, created, seq, settings FROM documents "
                       "WHERE id = $1", {doc_id}, &why);
      if (!r) return bad(why);
      if (PQntuples(r.get()) != 1) return bad("not in the store");
      DocumentRecord& rec = out.record;
      rec.id = text(r, 0, 0);
      rec.name = text(r, 0, 1);
      rec.mesh_name = text(r, 0, 2);
      rec.mesh_format = text(r, 0, 3);
      rec.mesh_bytes = text(r, 0, 4);
      rec.created_unix_ms = i64(r, 0, 6);
      last_seq = uint64_t(i64(r, 0, 7));
      rec.settings = text(r, 0, 8);
      std::string e;
      if (!options_from_json(text(r, 0, 5), rec.options, &e)) return bad(e);
    }
    std::unordered_map<PatchId, PatchPtr> patches;
    std::unordered_map<PatchId, uint64_t> patch_seq;
    {
      Result r = query("SELECT id, width, height, blob, seq, at, bytes FROM patches WHERE doc = $1 ORDER BY blob", {doc_id}, &why);
      if (!r) return bad(why);
      std::string key, object;  // the object read last (rows come grouped by object)
      for (int i = 0; i < PQntuples(r.get()); ++i) {
        const PatchId id = PatchId(i64(r, i, 0));
        if (text(r, i, 3) != key) {
          key = text(r, i, 3);
          auto got = blobs_->get(key, &why);
          if (!got) return bad("patch " + std::to_string(id) + ": " + why);
          object = std::move(*got);
        }
        auto png = slice(object, i64(r, i, 5), i64(r, i, 6), &why);
        if (!png) return bad("patch " + std::to_string(id) + ": " + key + ": " + why);
        std::string e;
        PatchPtr p = rows::decode_patch(id, *png, i64(r, i, 1), i64(r, i, 2), e);
        if (!p) return bad(e);
        patches.emplace(id, std::move(p));
        patch_seq[id] = uint64_t(i64(r, i, 4));
      }
    }
    {
      Result r = query("SELECT seq, user_id, op, target_seq, new_patches, faces, boundaries, base_before, base_after, "
                       "total_ms, refinements, gesture, targets, faces_crc, rest_crc FROM deltas WHERE doc = $1 ORDER BY seq", {doc_id}, &why);
      if (!r) return bad(why);
      for (int i = 0; i < PQntuples(r.get()); ++i) {
        rows::DeltaRow row;
        row.seq = uint64_t(i64(r, i, 0));
        row.user = i64(r, i, 1);
        row.op = text(r, i, 2);
        if (!null(r, i, 3)) row.target_seq = i64(r, i, 3);
        row.new_patches = text(r, i, 4);
        row.faces = text(r, i, 5);
        row.boundaries = text(r, i, 6);
        if (!null(r, i, 7)) row.base_before = i64(r, i, 7);
        if (!null(r, i, 8)) row.base_after = i64(r, i, 8);
        row.total_ms = f64(r, i, 9);
        if (!null(r, i, 10)) row.refinements = text(r, i, 10);
        if (!null(r, i, 11)) row.gesture = i64(r, i, 11);
        if (!null(r, i, 12)) row.targets = text(r, i, 12);
        if (!null(r, i, 13)) row.faces_crc = i64(r, i, 13);
        if (!null(r, i, 14)) row.rest_crc = i64(r, i, 14);
        std::string e;
        if (!rows::decode(row, patches, out, e)) return bad(e);
      }
    }
    {
      std::string e;
      if (!rows::check(out, last_seq, patch_seq, e)) return bad(e);
    }
    {
      Result r = query("SELECT token, user_id FROM users WHERE doc = $1 ORDER BY user_id", {doc_id}, &why);
      if (!r) return bad(why);
      for (int i = 0; i < PQntuples(r.get()); ++i) out.users.push_back({text(r, i, 0), UserId(i64(r, i, 1))});
    }
    return out;
  }

  PGconn* conn_ = nullptr;
  bool in_tx_ = false;  // between BEGIN and COMMIT / ROLLBACK
  std::unique_ptr<BlobStore> blobs_;
  std::mutex mu_;
};

}  // namespace

namespace rows {
std::unique_ptr<Store> open_postgres(const std::string& uri, const StoreOptions& options, std::string* error) {
  return PgStore::open(uri, options, error);
}
}  // namespace rows

}  // namespace chameleon::store
