// SQLite persistence of documents (see store.h and PROTOCOL.md §9.8).
#include "store.h"
#include "history_fold.h"

#include <sqlite3.h>
#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <unordered_map>
#include <unordered_set>

#include <nlohmann/json.hpp>

#include "png_codec.h"
#include "store_rows.h"

namespace chameleon::store {

namespace fs = std::filesystem;

namespace {

// Schema version 1. Ids, names and tokens are data (TEXT), never paths.
const char* kSchema = R"SQL(
CREATE TABLE documents (
  id          TEXT PRIMARY KEY,
  name        TEXT NOT NULL,
  mesh_name   TEXT NOT NULL,
  mesh_format TEXT NOT NULL,
  mesh        BLOB NOT NULL,
  options     TEXT NOT NULL,
  created     INTEGER NOT NULL,
  seq         INTEGER NOT NULL DEFAULT 0,  -- last appended delta: a log that ends early is damage
  settings    TEXT NOT NULL DEFAULT '{}'  -- how it is shown, e.g. {"up":"z"} (schema 5)
);
CREATE TABLE patches (
  doc    TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  id     INTEGER NOT NULL,
  seq    INTEGER NOT NULL,
  width  INTEGER NOT NULL,
  height INTEGER NOT NULL,
  png    BLOB NOT NULL,
  PRIMARY KEY (doc, id)
);
CREATE TABLE deltas (
  doc         TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  seq         INTEGER NOT NULL,
  user        INTEGER NOT NULL,
  op          TEXT NOT NULL,
  target_seq  INTEGER,
  new_patches BLOB,
  faces       BLOB,
  nfaces      INTEGER NOT NULL,
  folded      INTEGER NOT NULL DEFAULT 0,
  boundaries  BLOB,
  base_before INTEGER,
  base_after  INTEGER,
  total_ms    REAL,
  refinements BLOB,  -- schema 3: face refinements, applied before the faces
  gesture     INTEGER,  -- schema 4: a gesture's piece: the seq of its first piece
  targets     BLOB,     -- schema 4: undo / redo of a gesture: every seq it took (u64 each)
  faces_crc   INTEGER,  -- schema 6: CRC-32 of faces (store_rows.h)
  rest_crc    INTEGER,  -- schema 6: CRC-32 of the other columns
  PRIMARY KEY (doc, seq)
);
CREATE TABLE users (
  doc   TEXT NOT NULL REFERENCES documents(id) ON DELETE CASCADE,
  token TEXT NOT NULL,
  user  INTEGER NOT NULL,
  PRIMARY KEY (doc, token)
);
)SQL";

// RAII statement.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) { rc_ = sqlite3_prepare_v2(db, sql, -1, &s_, nullptr); }
  ~Stmt() { sqlite3_finalize(s_); }
  bool ok() const { return rc_ == SQLITE_OK && s_; }
  sqlite3_stmt* get() { return s_; }
  void bind(int i, const std::string& v) { sqlite3_bind_text(s_, i, v.data(), int(v.size()), SQLITE_TRANSIENT); }
  void bind_blob(int i, std::string_view v) {
    sqlite3_bind_blob64(s_, i, v.data(), v.size(), SQLITE_TRANSIENT);
  }
  void bind(int i, int64_t v) { sqlite3_bind_int64(s_, i, v); }
  void bind(int i, double v) { sqlite3_bind_double(s_, i, v); }
  void bind_null(int i) { sqlite3_bind_null(s_, i); }
  int step() { return sqlite3_step(s_); }
  void reset() { sqlite3_reset(s_); sqlite3_clear_bindings(s_); }
  int64_t i64(int c) { return sqlite3_column_int64(s_, c); }
  bool null(int c) { return sqlite3_column_type(s_, c) == SQLITE_NULL; }
  std::string text(int c) {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s_, c));
    return p ? std::string(p, size_t(sqlite3_column_bytes(s_, c))) : std::string();
  }
  std::string blob(int c) {
    const auto* p = static_cast<const char*>(sqlite3_column_blob(s_, c));
    return p ? std::string(p, size_t(sqlite3_column_bytes(s_, c))) : std::string();
  }

 private:
  sqlite3_stmt* s_ = nullptr;
  int rc_ = SQLITE_ERROR;
};

void put_u32(std::string& o, uint32_t v) { o.append(reinterpret_cast<const char*>(&v), 4); }
void put_u64(std::string& o, uint64_t v) { o.append(reinterpret_cast<const char*>(&v), 8); }
void put_f32(std::string& o, float v) { o.append(reinterpret_cast<const char*>(&v), 4); }

struct Reader {
  std::string_view s;
  size_t at = 0;
  bool fail = false;
  template <class T>
  T get() {
    T v{};
    if (at + sizeof(T) > s.size()) {
      fail = true;
      return v;
    }
    std::memcpy(&v, s.data() + at, sizeof(T));
    at += sizeof(T);
    return v;
  }
};

void put_entry(std::string& o, const FaceEntry& e) {
  put_u64(o, e.patch);
  for (const glm::vec2& uv : e.uv) {
    put_f32(o, uv.x);
    put_f32(o, uv.y);
  }
  for (float q : e.q) put_f32(o, q);
  put_f32(o, e.detail.xx);
  put_f32(o, e.detail.xy);
  put_f32(o, e.detail.yy);
}

// Blobs written before schema 2 have no detail (44 bytes an entry): detail is then left empty,
// and Store::load derives it from the patch the face shows (Document::replay's rule).
FaceEntry get_entry(Reader& r, bool with_detail) {
  FaceEntry e;
  e.patch = r.get<uint64_t>();
  for (glm::vec2& uv : e.uv) {
    uv.x = r.get<float>();
    uv.y = r.get<float>();
  }
  for (float& q : e.q) q = r.get<float>();
  if (with_detail) {
    e.detail.xx = r.get<float>();
    e.detail.xy = r.get<float>();
    e.detail.yy = r.get<float>();
  }
  return e;
}

uint32_t pack(Rgba8 c) { return uint32_t(c.r) | uint32_t(c.g) << 8 | uint32_t(c.b) << 16 | uint32_t(c.a) << 24; }
Rgba8 unpack(uint32_t v) { return {uint8_t(v), uint8_t(v >> 8), uint8_t(v >> 16), uint8_t(v >> 24)}; }

std::string encode_boundaries(const std::vector<BoundaryChange>& b) {
  std::string o;
  for (const BoundaryChange& c : b) {
    put_u32(o, c.a);
    put_u32(o, c.b);
    o.push_back(char(c.before));
    o.push_back(char(c.after));
  }
  return o;
}

// Refinements (schema 3): per record face u32, edge u8, vertex u32, position 3 x f32,
// first_child u32, twin u32 (29 bytes, little-endian as the rest).
std::string encode_refinements(const std::vector<Refinement>& rs) {
  std::string o;
  for (const Refinement& r : rs) {
    put_u32(o, r.face);
    o.push_back(char(r.edge));
    put_u32(o, r.vertex);
    o.append(reinterpret_cast<const char*>(&r.position), 12);
    put_u32(o, r.first_child);
    put_u32(o, r.twin);
  }
  return o;
}

bool decode_refinements(std::string_view s, std::vector<Refinement>& out) {
  if (s.size() % 29) return false;
  Reader r{s};
  while (r.at < s.size()) {
    Refinement x;
    x.face = r.get<uint32_t>();
    x.edge = r.get<uint8_t>();
    x.vertex = r.get<uint32_t>();
    x.position.x = r.get<float>();
    x.position.y = r.get<float>();
    x.position.z = r.get<float>();
    x.first_child = r.get<uint32_t>();
    x.twin = r.get<uint32_t>();
    out.push_back(x);
  }
  return !r.fail;
}

bool decode_boundaries(std::string_view s, std::vector<BoundaryChange>& out) {
  if (s.size() % 10) return false;
  Reader r{s};
  while (r.at < s.size()) {
    BoundaryChange c;
    c.a = r.get<uint32_t>();
    c.b = r.get<uint32_t>();
    c.before = r.get<uint8_t>() != 0;
    c.after = r.get<uint8_t>() != 0;
    out.push_back(c);
  }
  return !r.fail;
}

std::string encode_ids(const std::vector<PatchPtr>& ps) {
  std::string o;
  for (const PatchPtr& p : ps) put_u64(o, p->id);
  return o;
}

// Reads the 100-byte header of an existing file: a clear message for "not SQLite" and for a file
// shorter than the size its header declares (truncated). Empty string: looks fine.
std::string check_header(const std::string& path) {
  std::error_code ec;
  const uint64_t size = fs::file_size(path, ec);
  if (ec) return "cannot read its size: " + ec.message();
  if (size == 0) return "the file is empty (truncated?); move it away to start a new store";
  std::ifstream f(path, std::ios::binary);
  unsigned char h[100] = {};
  f.read(reinterpret_cast<char*>(h), sizeof h);
  if (size_t(f.gcount()) < sizeof h)
    return "the file is " + std::to_string(size) + " bytes, shorter than a SQLite header (truncated or not a database)";
  if (std::memcmp(h, "SQLite format 3\0", 16) != 0) return "not a SQLite database (bad magic)";
  auto be32 = [&](int o) { return uint32_t(h[o]) << 24 | uint32_t(h[o + 1]) << 16 | uint32_t(h[o + 2]) << 8 | h[o + 3]; };
  uint32_t page = uint32_t(h[16]) << 8 | h[17];
  if (page == 1) page = 65536;
  if (page < 512 || (page & (page - 1))) return "not a SQLite database (bad page size " + std::to_string(page) + ")";
  // With a non-empty -wal beside it (a crash), the WAL is authoritative and a checkpoint may
  // have been cut short (pages are copied in ascending order, page 1 first, so the header can
  // declare more than the file holds yet): SQLite's recovery and quick_check judge it then.
  const uint64_t wal = fs::file_size(path + "-wal", ec);
  if (!ec && wal > 0) return {};
  const uint32_t pages = be32(28);
  // The in-header size is valid when "version-valid-for" equals the change counter.
  if (pages && be32(92) == be32(24)) {
    const uint64_t want = uint64_t(pages) * page;
    if (size < want)
      return "truncated: the header declares " + std::to_string(want) + " bytes (" + std::to_string(pages) +
             " pages), the file has " + std::to_string(size);
  }
  if (size % page) return "truncated: " + std::to_string(size) + " bytes is not a whole number of " + std::to_string(page) + "-byte pages";
  return {};
}


}  // namespace

// ---------------------------------------------------------------------------------------------

namespace rows {

DeltaRow encode(const Delta& d) {
  DeltaRow r;
  r.seq = d.seq;
  r.user = int64_t(d.user);
  r.op = std::string(op_name(d.op));
  if (d.target_seq) r.target_seq = int64_t(*d.target_seq);
  r.new_patches = encode_ids(d.new_patches);
  // `before` of a face is what the state held just before the delta, so restore_document()
  // rebuilds it while replaying; it is stored only if a face appears twice in one delta.
  bool dup = false;
  for (size_t i = 1; i < d.faces.size() && !dup; ++i) dup = d.faces[i].face == d.faces[i - 1].face;
  r.faces = encode_faces(d.faces, dup);
  r.nfaces = int64_t(d.faces.size());
  r.boundaries = encode_boundaries(d.boundaries);
  if (d.base_before) r.base_before = int64_t(pack(*d.base_before));
  if (d.base_after) r.base_after = int64_t(pack(*d.base_after));
  r.total_ms = d.times.total;
  if (!d.refinements.empty()) r.refinements = encode_refinements(d.refinements);
  if (d.gesture) r.gesture = int64_t(d.gesture);
  if (!d.targets.empty()) {
    std::string t;
    for (uint64_t v : d.targets) t.append(reinterpret_cast<const char*>(&v), 8);
    r.targets = std::move(t);
  }
  r.faces_crc = faces_crc_of(r.faces);
  r.rest_crc = rest_crc_of(r);
  return r;
}

int64_t faces_crc_of(const std::string& faces) {
  return int64_t(crc32(0L, reinterpret_cast<const Bytef*>(faces.data()), uInt(faces.size())));
}

int64_t rest_crc_of(const DeltaRow& r) {
  uLong c = crc32(0L, nullptr, 0);
  auto add = [&](const std::string& b) {
    const uint64_t n = b.size();
    c = crc32(c, reinterpret_cast<const Bytef*>(&n), sizeof n);
    c = crc32(c, reinterpret_cast<const Bytef*>(b.data()), uInt(b.size()));
  };
  auto num = [&](const std::optional<int64_t>& v) { add(v ? std::to_string(*v) : std::string("-")); };
  add(std::to_string(r.seq));
  num(r.user);
  add(r.op);
  num(r.target_seq);
  add(r.new_patches);
  add(r.boundaries);
  num(r.base_before);
  num(r.base_after);
  add(r.refinements ? *r.refinements : std::string("-"));
  num(r.gesture);
  add(r.targets ? *r.targets : std::string("-"));
  return int64_t(c);
}

bool decode(const DeltaRow& r, const std::unordered_map<PatchId, PatchPtr>& patches, StoredDocument& out,
            std::string& error) {
  const std::string at = "delta " + std::to_string(r.seq) + ": ";
  if (r.faces_crc && *r.faces_crc != faces_crc_of(r.faces))
    return error = at + "damaged: its faces do not match their checksum", false;
  if (r.rest_crc && *r.rest_crc != rest_crc_of(r))
    return error = at + "damaged: its data does not match its checksum", false;
  Delta d;
  d.seq = r.seq;
  if (d.seq != out.deltas.size() + 1) {
    error = "the operation log jumps from seq " + std::to_string(out.deltas.size()) + " to " + std::to_string(d.seq);
    return false;
  }
  d.user = UserId(r.user);
  const auto kind = op_kind_named(r.op);
  if (!kind) return error = at + "unknown operation '" + r.op + "'", false;
  d.op = *kind;
  if (r.target_seq) d.target_seq = uint64_t(*r.target_seq);
  if (r.new_patches.size() % 8) return error = at + "bad patch list", false;
  for (size_t i = 0; i < r.new_patches.size(); i += 8) {
    PatchId id;
    std::memcpy(&id, r.new_patches.data() + i, 8);
    auto it = patches.find(id);
    if (it != patches.end()) {
      d.new_patches.push_back(it->second);
    } else {
      // Collected: no face and no possible undo / redo reaches it; a stand-in keeps the id.
      auto p = std::make_shared<Patch>();
      p->id = id;
      p->image = Image(1, 1, Rgba8{255, 0, 255, 255});
      d.new_patches.push_back(std::move(p));
      out.placeholders.push_back(id);
    }
  }
  std::string e;
  bool had_before = false, had_detail = true;
  if (!decode_faces(r.faces, d.faces, &e, &had_before, &had_detail)) return error = at + e, false;
  d.detail_stored = had_detail || r.faces.empty();
  if (!decode_boundaries(r.boundaries, d.boundaries)) return error = at + "bad boundaries", false;
  if (r.base_before) d.base_before = unpack(uint32_t(*r.base_before));
  if (r.base_after) d.base_after = unpack(uint32_t(*r.base_after));
  d.times.total = r.total_ms;
  if (r.refinements && !decode_refinements(*r.refinements, d.refinements)) return error = at + "bad refinements", false;
  if (r.gesture) d.gesture = uint64_t(*r.gesture);
  if (r.targets) {
    if (r.targets->size() % 8) return error = at + "bad targets", false;
    for (size_t i = 0; i < r.targets->size(); i += 8) {
      uint64_t v;
      std::memcpy(&v, r.targets->data() + i, 8);
      d.targets.push_back(v);
    }
  }
  out.befores_stored.push_back(had_before);
  out.deltas.push_back(std::move(d));
  return true;
}

bool check(const StoredDocument& out, uint64_t last_seq, const std::unordered_map<PatchId, uint64_t>& patch_seq,
           std::string& error) {
  if (out.deltas.size() != last_seq) {
    error = "the operation log ends at seq " + std::to_string(out.deltas.size()) + " but the document was at seq " +
            std::to_string(last_seq) + " (deltas lost)";
    return false;
  }
  // Every stored patch belongs to a delta that lists it.
  std::unordered_set<PatchId> listed;
  for (const Delta& d : out.deltas)
    for (const PatchPtr& p : d.new_patches) listed.insert(p->id);
  for (const auto& [id, seq] : patch_seq)
    if (!listed.count(id)) {
      error = "patch " + std::to_string(id) + " of seq " + std::to_string(seq) + " belongs to no stored delta";
      return false;
    }
  return true;
}

PatchPtr decode_patch(PatchId id, std::string_view png, int64_t width, int64_t height, std::string& error) {
  auto img = decode_png(png);
  if (auto* e = std::get_if<std::string>(&img)) {
    error = "patch " + std::to_string(id) + ": " + *e;
    return nullptr;
  }
  auto p = std::make_shared<Patch>();
  p->id = id;
  if (!unstack_image(std::move(std::get<Image>(img)), int(width), int(height), *p)) {
    error = "patch " + std::to_string(id) + " is not the size recorded";
    return nullptr;
  }
  return p;
}

}  // namespace rows

class SqliteStore final : public Store {
 public:
  static std::unique_ptr<Store> open(const std::string& data_dir, const StoreOptions& options, std::string* error);
  ~SqliteStore() override;
  bool create_document(const DocumentRecord& record, std::string* error) override;
  bool rename_document(const std::string& doc_id, const std::string& name, std::string* error) override;
  bool set_document_settings(const std::string& doc_id, const std::string& settings_json, std::string* error) override;
  bool remove_document(const std::string& doc_id, std::string* error) override;
  std::vector<std::string> document_ids(std::string* error) override;
  // One indexed look-up, not a listing: documents load when first asked for.
  std::optional<uint64_t> acquire(const std::string& doc_id, std::string* error) override;
  using Store::append;
  AppendResult append(const std::string& doc_id, uint64_t epoch, const Delta& delta, std::string* error,
                      const PngFor& png) override;
  bool put_user(const std::string& doc_id, const std::string& token, UserId user, std::string* error) override;
  std::optional<StoredDocument> load(const std::string& doc_id, std::string* error) override;
  PatchPtr load_patch(const std::string& doc_id, PatchId id, std::string* error) override;
  long collect(const std::string& doc_id, const std::vector<PatchId>& live, std::string* error, uint64_t epoch) override;
  using Store::compact;
  std::optional<CompactStats> compact(const std::string& doc_id, const CompactionPlan& plan, std::string* error) override;
  StoreStats stats(std::string* error) override;
  bool checkpoint(std::string* error) override;
  bool probe_write(std::string* error) override;

 private:
  SqliteStore() = default;
  bool exec(const char* sql, std::string* error);
  std::optional<StoredDocument> load_locked(const std::string& doc_id, std::string* error);
  std::string err(const std::string& what) const;  // "PATH: WHAT: sqlite message"

  sqlite3* db_ = nullptr;
  std::mutex mu_;
};

std::string encode_faces(const std::vector<FaceChange>& faces, bool with_before) {
  std::string raw;
  raw.reserve(faces.size() * (with_before ? 116 : 60) + 8);
  // Flags: bit 0 befores stored, bit 1 entries carry their detail (schema 2).
  raw.push_back(char((with_before ? 1 : 0) | 2));
  put_u32(raw, uint32_t(faces.size()));
  for (const FaceChange& c : faces) {
    put_u32(raw, c.face);
    if (with_before) put_entry(raw, c.before);
    put_entry(raw, c.after);
  }
  uLongf cap = compressBound(uLong(raw.size()));
  std::string out(8 + cap, '\0');
  const uint64_t n = raw.size();
  std::memcpy(out.data(), &n, 8);
  if (compress2(reinterpret_cast<Bytef*>(out.data() + 8), &cap, reinterpret_cast<const Bytef*>(raw.data()),
                uLong(raw.size()), 1) != Z_OK)
    return {};
  out.resize(8 + cap);
  return out;
}

bool decode_faces(std::string_view blob, std::vector<FaceChange>& out, std::string* error, bool* had_before,
                  bool* had_detail) {
  auto fail = [&](const char* why) {
    if (error) *error = why;
    return false;
  };
  if (blob.empty()) return true;
  if (blob.size() < 8) return fail("face blob too short");
  uint64_t n = 0;
  std::memcpy(&n, blob.data(), 8);
  if (n > (1ull << 32)) return fail("face blob declares an absurd size");
  std::string raw(n, '\0');
  uLongf len = uLongf(n);
  if (uncompress(reinterpret_cast<Bytef*>(raw.data()), &len, reinterpret_cast<const Bytef*>(blob.data() + 8),
                 uLong(blob.size() - 8)) != Z_OK ||
      len != n)
    return fail("face blob does not decompress");
  Reader r{raw};
  const uint8_t flags = r.get<uint8_t>();
  if (flags > 3) return fail("face blob has unknown flags");
  const bool with_before = flags & 1, with_detail = flags & 2;
  if (had_before) *had_before = with_before;
  if (had_detail) *had_detail = with_detail;
  const uint32_t count = r.get<uint32_t>();
  const uint64_t entry = with_detail ? 56 : 44;
  if (r.fail || uint64_t(count) * (4 + entry * (with_before ? 2 : 1)) + 5 != n) return fail("face blob has the wrong length");
  out.resize(count);
  for (FaceChange& c : out) {
    c.face = r.get<uint32_t>();
    if (with_before) c.before = get_entry(r, with_detail);
    c.after = get_entry(r, with_detail);
  }
  return !r.fail || fail("face blob cut short");
}

std::string options_to_json(const DocumentOptions& o) {
  return nlohmann::json{{"group_boundaries", o.topology.group_boundaries},
                        {"uv_seam_boundaries", o.topology.uv_seam_boundaries},
                        {"fill_tolerance", o.fill_tolerance},
                        {"max_patch_size", o.max_patch_size},
                        {"gutter", o.gutter},
                        {"max_undo_steps", o.max_undo_steps}}
      .dump();
}

bool options_from_json(const std::string& s, DocumentOptions& o, std::string* error) {
  auto j = nlohmann::json::parse(s, nullptr, false);
  if (!j.is_object()) {
    if (error) *error = "document options are not a JSON object";
    return false;
  }
  try {
    o.topology.group_boundaries = j.value("group_boundaries", o.topology.group_boundaries);
    o.topology.uv_seam_boundaries = j.value("uv_seam_boundaries", o.topology.uv_seam_boundaries);
    o.fill_tolerance = j.value("fill_tolerance", o.fill_tolerance);
    o.max_patch_size = j.value("max_patch_size", o.max_patch_size);
    o.gutter = j.value("gutter", o.gutter);
    o.max_undo_steps = j.value("max_undo_steps", o.max_undo_steps);
  } catch (const std::exception& e) {
    if (error) *error = std::string("document options: ") + e.what();
    return false;
  }
  return true;
}

// ---------------------------------------------------------------------------------------------

std::string SqliteStore::err(const std::string& what) const {
  return path_ + ": " + what + (db_ ? std::string(": ") + sqlite3_errmsg(db_) : std::string());
}

bool SqliteStore::exec(const char* sql, std::string* error) {
  char* msg = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &msg) != SQLITE_OK) {
    if (error) *error = path_ + ": " + (msg ? msg : "error") + " (in: " + std::string(sql).substr(0, 60) + ")";
    sqlite3_free(msg);
    return false;
  }
  return true;
}

std::unique_ptr<Store> SqliteStore::open(const std::string& data_dir, const StoreOptions& options, std::string* error) {
  auto fail = [&](std::string why) -> std::unique_ptr<Store> {
    if (error) *error = std::move(why);
    return nullptr;
  };
  std::error_code ec;
  fs::create_directories(data_dir, ec);
  const std::string path = (fs::path(data_dir) / kDatabaseFile).string();
  const bool exists = fs::exists(path, ec);

  std::unique_ptr<SqliteStore> s(new SqliteStore());
  s->options_ = options;
  s->options_.png_level = std::clamp(options.png_level, 1, 3);

  if (!exists) {
    // Created under a temporary name and renamed once the schema is in, so that a chameleon.db
    // that exists is always a complete store (an empty one is a truncation, refused below).
    const std::string tmp = path + ".init";
    fs::remove(tmp, ec);
    fs::remove(tmp + "-wal", ec);
    fs::remove(tmp + "-shm", ec);
    sqlite3* db = nullptr;
    if (sqlite3_open_v2(tmp.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr) !=
        SQLITE_OK) {
      std::string m = db ? sqlite3_errmsg(db) : "out of memory";
      sqlite3_close(db);
      return fail(path + ": cannot create the database: " + m);
    }
    s->db_ = db;
    s->path_ = tmp;
    std::string e;
    const std::string create = std::string("PRAGMA journal_mode=DELETE; BEGIN;") + kSchema +
                               "PRAGMA user_version=" + std::to_string(kSchemaVersion) + "; COMMIT;";
    if (!s->exec(create.c_str(), &e)) return fail(path + ": cannot create the schema: " + e);
    sqlite3_close(s->db_);
    s->db_ = nullptr;
    fs::rename(tmp, path, ec);
    if (ec) return fail(path + ": cannot move the new database into place: " + ec.message());
  } else {
    std::string h = check_header(path);
    if (!h.empty()) return fail(path + ": " + h);
  }

  s->path_ = path;
  if (sqlite3_open_v2(path.c_str(), &s->db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX, nullptr) != SQLITE_OK)
    return fail(s->err("cannot open the database"));
  sqlite3_busy_timeout(s->db_, 5000);
  sqlite3_extended_result_codes(s->db_, 1);

  std::string e;
  // journal_mode is the first statement that reads the file: "file is not a database" shows here.
  {
    Stmt st(s->db_, "PRAGMA journal_mode=WAL");
    if (!st.ok() || st.step() != SQLITE_ROW) return fail(s->err("not a usable SQLite database"));
    if (st.text(0) != "wal") return fail(path + ": cannot switch to WAL mode (got " + st.text(0) + ")");
  }
  if (options.check_whole_file) {
    Stmt st(s->db_, options.full_integrity_check ? "PRAGMA integrity_check" : "PRAGMA quick_check");
    if (!st.ok()) return fail(s->err("integrity check failed"));
    std::string problems;
    int rc;
    while ((rc = st.step()) == SQLITE_ROW) {
      const std::string line = st.text(0);
      if (line == "ok") continue;
      if (problems.size() < 400) problems += (problems.empty() ? "" : "; ") + line;
    }
    if (rc != SQLITE_DONE) return fail(s->err("damaged database (integrity check could not run)"));
    if (!problems.empty()) return fail(path + ": damaged database: " + problems);
  }
  {
    Stmt st(s->db_, "PRAGMA user_version");
    if (!st.ok() || st.step() != SQLITE_ROW) return fail(s->err("cannot read the schema version"));
    const int64_t v = st.i64(0);
    if (v < 1 || v > kSchemaVersion)
      return fail(path + ": schema version " + std::to_string(v) + ", this server reads versions 1.." +
                  std::to_string(kSchemaVersion) + (v == 0 ? " (not a chameleon store?)" : ""));
    st.reset();
    // Version 1 differs only inside face blobs, which say which form they are in (decode_faces);
    // versions 1 and 2 lack the refinements column (none of their deltas refine).
    if (v < 3 && !s->exec("BEGIN; ALTER TABLE deltas ADD COLUMN refinements BLOB; COMMIT;", &e)) return fail(e);
    // version 3 lacks the gesture columns (none of its strokes is a gesture's piece).
    if (v < 4 && !s->exec("BEGIN; ALTER TABLE deltas ADD COLUMN gesture INTEGER; ALTER TABLE deltas ADD COLUMN targets BLOB; COMMIT;", &e))
      return fail(e);
    // version 4 lacks the document settings (every document shows Y up).
    if (v < 5 && !s->exec("BEGIN; ALTER TABLE documents ADD COLUMN settings TEXT NOT NULL DEFAULT '{}'; COMMIT;", &e))
      return fail(e);
    // version 5 lacks the row checksums (its rows are read unchecked).
    if (v < 6) {
      bool have = false;
      {
        Stmt cols(s->db_, "SELECT 1 FROM pragma_table_info('deltas') WHERE name = 'faces_crc'");
        have = cols.ok() && cols.step() == SQLITE_ROW;
      }
      if (!have && !s->exec("BEGIN; ALTER TABLE deltas ADD COLUMN faces_crc INTEGER; "
                            "ALTER TABLE deltas ADD COLUMN rest_crc INTEGER; COMMIT;", &e))
        return fail(e);
    }
    if (v < kSchemaVersion && !s->exec(("PRAGMA user_version=" + std::to_string(kSchemaVersion)).c_str(), &e)) return fail(e);
  }
  {
    // The tables this version needs, with the columns it uses.
    Stmt st(s->db_, "SELECT doc, seq, user, op, target_seq, new_patches, faces, nfaces, folded, boundaries, "
                    "base_before, base_after, total_ms, refinements, gesture, targets, faces_crc, rest_crc FROM deltas LIMIT 0");
    Stmt st2(s->db_, "SELECT doc, id, seq, width, height, png FROM patches LIMIT 0");
    Stmt st3(s->db_, "SELECT id, name, mesh_name, mesh_format, mesh, options, created, seq, settings FROM documents LIMIT 0");
    Stmt st4(s->db_, "SELECT doc, token, user FROM users LIMIT 0");
    if (!st.ok() || !st2.ok() || !st3.ok() || !st4.ok()) return fail(s->err("wrong schema"));
  }
  const std::string pragmas = std::string("PRAGMA foreign_keys=ON; PRAGMA synchronous=") +
                              (options.synchronous_full ? "FULL" : "NORMAL") + ";";
  if (!s->exec(pragmas.c_str(), &e)) return fail(e);
  return s;
}

SqliteStore::~SqliteStore() {
  if (db_) sqlite3_close(db_);
}

bool SqliteStore::create_document(const DocumentRecord& r, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "INSERT INTO documents(id, name, mesh_name, mesh_format, mesh, options, created, settings) VALUES (?,?,?,?,?,?,?,?)");
  if (!st.ok()) return error && (*error = err("prepare"), false);
  st.bind(1, r.id);
  st.bind(2, r.name);
  st.bind(3, r.mesh_name);
  st.bind(4, r.mesh_format);
  st.bind_blob(5, r.mesh_bytes);
  st.bind(6, options_to_json(r.options));
  st.bind(7, int64_t(r.created_unix_ms));
  st.bind(8, r.settings);
  if (st.step() != SQLITE_DONE) {
    if (error) *error = err("cannot store document " + r.id);
    return false;
  }
  return true;
}

bool SqliteStore::rename_document(const std::string& doc_id, const std::string& name, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "UPDATE documents SET name = ? WHERE id = ?");
  st.bind(1, name);
  st.bind(2, doc_id);
  if (!st.ok() || st.step() != SQLITE_DONE) {
    if (error) *error = err("cannot rename document " + doc_id);
    return false;
  }
  return true;
}

bool SqliteStore::set_document_settings(const std::string& doc_id, const std::string& settings_json, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "UPDATE documents SET settings = ? WHERE id = ?");
  st.bind(1, settings_json);
  st.bind(2, doc_id);
  if (!st.ok() || st.step() != SQLITE_DONE) {
    if (error) *error = err("cannot change the settings of document " + doc_id);
    return false;
  }
  return true;
}

bool SqliteStore::remove_document(const std::string& doc_id, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "DELETE FROM documents WHERE id = ?");  // cascades to patches, deltas, users
  st.bind(1, doc_id);
  if (!st.ok() || st.step() != SQLITE_DONE) {
    if (error) *error = err("cannot remove document " + doc_id);
    return false;
  }
  return true;
}

std::vector<std::string> SqliteStore::document_ids(std::string* error) {
  std::lock_guard lock(mu_);
  std::vector<std::string> ids;
  Stmt st(db_, "SELECT id FROM documents ORDER BY created, rowid");
  if (!st.ok()) {
    if (error) *error = err("cannot list documents");
    return ids;
  }
  while (st.step() == SQLITE_ROW) ids.push_back(st.text(0));
  return ids;
}

std::optional<uint64_t> SqliteStore::acquire(const std::string& doc_id, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "SELECT 1 FROM documents WHERE id = ?");
  st.bind(1, doc_id);
  if (!st.ok()) {
    if (error) *error = err("cannot look the document up");
    return std::nullopt;
  }
  const int rc = st.step();
  if (rc == SQLITE_ROW) return 1;
  if (error) *error = rc == SQLITE_DONE ? std::string() : err("cannot look the document up");
  return std::nullopt;
}

AppendResult SqliteStore::append(const std::string& doc_id, uint64_t, const Delta& d, std::string* error,
                                 const PngFor& png) {
  // Encoding happens outside the lock and before BEGIN: the transaction only writes.
  std::vector<std::string> pngs;
  pngs.reserve(d.new_patches.size());
  for (const PatchPtr& p : d.new_patches) pngs.push_back(png ? png(*p) : encode_patch_png(*p, options_.png_level));
  const rows::DeltaRow row = rows::encode(d);

  std::lock_guard lock(mu_);
  auto fail = [&](const std::string& what) {
    if (error) *error = err(what);
    sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    return AppendResult::failed;
  };
  if (sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("begin");
  {
    Stmt st(db_, "INSERT INTO deltas(doc, seq, user, op, target_seq, new_patches, faces, nfaces, boundaries, "
                 "base_before, base_after, total_ms, refinements, gesture, targets, faces_crc, rest_crc) "
                 "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
    if (!st.ok()) return fail("prepare delta");
    auto bind_opt = [&](int i, const std::optional<int64_t>& v) { if (v) st.bind(i, *v); else st.bind_null(i); };
    auto bind_opt_blob = [&](int i, const std::optional<std::string>& v) { if (v) st.bind_blob(i, *v); else st.bind_null(i); };
    st.bind(1, doc_id);
    st.bind(2, int64_t(row.seq));
    st.bind(3, row.user);
    st.bind(4, row.op);
    bind_opt(5, row.target_seq);
    st.bind_blob(6, row.new_patches);
    st.bind_blob(7, row.faces);
    st.bind(8, row.nfaces);
    st.bind_blob(9, row.boundaries);
    bind_opt(10, row.base_before);
    bind_opt(11, row.base_after);
    st.bind(12, row.total_ms);
    bind_opt_blob(13, row.refinements);
    bind_opt(14, row.gesture);
    bind_opt_blob(15, row.targets);
    bind_opt(16, row.faces_crc);
    bind_opt(17, row.rest_crc);
    if (st.step() != SQLITE_DONE) return fail("cannot store delta " + std::to_string(d.seq) + " of " + doc_id);
  }
  {
    Stmt st(db_, "UPDATE documents SET seq = ? WHERE id = ?");
    if (!st.ok()) return fail("prepare seq");
    st.bind(1, int64_t(d.seq));
    st.bind(2, doc_id);
    if (st.step() != SQLITE_DONE || sqlite3_changes(db_) != 1) return fail("no document " + doc_id + " to append to");
  }
  if (!d.new_patches.empty()) {
    Stmt st(db_, "INSERT INTO patches(doc, id, seq, width, height, png) VALUES (?,?,?,?,?,?)");
    if (!st.ok()) return fail("prepare patch");
    for (size_t i = 0; i < d.new_patches.size(); ++i) {
      const Patch& p = *d.new_patches[i];
      st.reset();
      st.bind(1, doc_id);
      st.bind(2, int64_t(p.id));
      st.bind(3, int64_t(d.seq));
      st.bind(4, int64_t(p.image.width));
      st.bind(5, int64_t(p.image.height));
      st.bind_blob(6, pngs[i]);
      if (st.step() != SQLITE_DONE) return fail("cannot store patch " + std::to_string(p.id) + " of " + doc_id);
    }
  }
  if (sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("commit");
  return AppendResult::ok;
}

bool SqliteStore::put_user(const std::string& doc_id, const std::string& token, UserId user, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "INSERT INTO users(doc, token, user) VALUES (?,?,?) ON CONFLICT(doc, token) DO UPDATE SET user = excluded.user");
  st.bind(1, doc_id);
  st.bind(2, token);
  st.bind(3, int64_t(user));
  if (!st.ok() || st.step() != SQLITE_DONE) {
    if (error) *error = err("cannot store a user of " + doc_id);
    return false;
  }
  return true;
}

std::optional<StoredDocument> SqliteStore::load_locked(const std::string& doc_id, std::string* error) {
  auto fail = [&](const std::string& why) -> std::optional<StoredDocument> {
    if (error) *error = path_ + ": document " + doc_id + ": " + why;
    return std::nullopt;
  };
  StoredDocument out;
  uint64_t last_seq = 0;
  {
    Stmt st(db_, "SELECT id, name, mesh_name, mesh_format, mesh, options, created, seq, settings FROM documents WHERE id = ?");
    st.bind(1, doc_id);
    if (!st.ok()) return fail(sqlite3_errmsg(db_));
    const int rc = st.step();
    if (rc != SQLITE_ROW) return fail(rc == SQLITE_DONE ? "not in the store" : sqlite3_errmsg(db_));
    DocumentRecord& r = out.record;
    r.id = st.text(0);
    r.name = st.text(1);
    r.mesh_name = st.text(2);
    r.mesh_format = st.text(3);
    r.mesh_bytes = st.blob(4);
    r.created_unix_ms = st.i64(6);
    last_seq = uint64_t(st.i64(7));
    r.settings = st.text(8);
    std::string e;
    if (!options_from_json(st.text(5), r.options, &e)) return fail(e);
  }
  // Patches, decoded, by id.
  std::unordered_map<PatchId, PatchPtr> patches;
  std::unordered_map<PatchId, uint64_t> patch_seq;
  {
    Stmt st(db_, "SELECT id, width, height, png, seq FROM patches WHERE doc = ?");
    st.bind(1, doc_id);
    if (!st.ok()) return fail(sqlite3_errmsg(db_));
    int rc;
    while ((rc = st.step()) == SQLITE_ROW) {
      const PatchId id = PatchId(st.i64(0));
      std::string e;
      PatchPtr p = rows::decode_patch(id, st.blob(3), st.i64(1), st.i64(2), e);
      if (!p) return fail(e);
      patches.emplace(id, std::move(p));
      patch_seq[id] = uint64_t(st.i64(4));
    }
    if (rc != SQLITE_DONE) return fail(std::string("reading patches: ") + sqlite3_errmsg(db_));
  }
  {
    Stmt st(db_, "SELECT seq, user, op, target_seq, new_patches, faces, boundaries, base_before, base_after, total_ms, "
                 "refinements, gesture, targets, faces_crc, rest_crc FROM deltas WHERE doc = ? ORDER BY seq");
    st.bind(1, doc_id);
    if (!st.ok()) return fail(sqlite3_errmsg(db_));
    int rc;
    while ((rc = st.step()) == SQLITE_ROW) {
      rows::DeltaRow r;
      r.seq = uint64_t(st.i64(0));
      r.user = st.i64(1);
      r.op = st.text(2);
      if (!st.null(3)) r.target_seq = st.i64(3);
      r.new_patches = st.blob(4);
      r.faces = st.blob(5);
      r.boundaries = st.blob(6);
      if (!st.null(7)) r.base_before = st.i64(7);
      if (!st.null(8)) r.base_after = st.i64(8);
      r.total_ms = sqlite3_column_double(st.get(), 9);
      if (!st.null(10)) r.refinements = st.blob(10);
      if (!st.null(11)) r.gesture = st.i64(11);
      if (!st.null(12)) r.targets = st.blob(12);
      if (!st.null(13)) r.faces_crc = st.i64(13);
      if (!st.null(14)) r.rest_crc = st.i64(14);
      std::string e;
      if (!rows::decode(r, patches, out, e)) return fail(e);
    }
    if (rc != SQLITE_DONE) return fail(std::string("reading the operation log: ") + sqlite3_errmsg(db_));
  }
  {
    std::string e;
    if (!rows::check(out, last_seq, patch_seq, e)) return fail(e);
  }
  {
    Stmt st(db_, "SELECT token, user FROM users WHERE doc = ? ORDER BY user");
    st.bind(1, doc_id);
    if (!st.ok()) return fail(sqlite3_errmsg(db_));
    while (st.step() == SQLITE_ROW) out.users.push_back({st.text(0), UserId(st.i64(1))});
  }
  return out;
}

std::optional<StoredDocument> SqliteStore::load(const std::string& doc_id, std::string* error) {
  std::lock_guard lock(mu_);
  sqlite3_exec(db_, "BEGIN", nullptr, nullptr, nullptr);  // one consistent snapshot
  auto r = load_locked(doc_id, error);
  sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr);
  return r;
}

std::unique_ptr<Store> Store::open(const std::string& location, const StoreOptions& options, std::string* error) {
  if (location.rfind("postgres://", 0) == 0 || location.rfind("postgresql://", 0) == 0)
    return rows::open_postgres(location, options, error);
  return SqliteStore::open(location, options, error);
}

std::optional<uint64_t> Store::acquire(const std::string& doc_id, std::string* error) {
  std::string e;
  const auto ids = document_ids(&e);
  if (!e.empty()) {
    if (error) *error = e;
    return std::nullopt;
  }
  if (std::find(ids.begin(), ids.end(), doc_id) == ids.end()) {
    if (error) error->clear();
    return std::nullopt;
  }
  return 1;
}

std::optional<std::vector<std::pair<std::string, uint64_t>>> Store::epochs(const std::vector<std::string>& doc_ids,
                                                                           std::string* error) {
  std::string e;
  const auto ids = document_ids(&e);
  if (!e.empty()) {
    if (error) *error = e;
    return std::nullopt;
  }
  const std::unordered_set<std::string> have(ids.begin(), ids.end());
  std::vector<std::pair<std::string, uint64_t>> out;
  for (const std::string& id : doc_ids)
    if (have.count(id)) out.emplace_back(id, 1);
  return out;
}

std::optional<std::vector<StoredDocument>> Store::load_all(std::string* error) {
  std::string e;
  const std::vector<std::string> ids = document_ids(&e);
  if (!e.empty()) {
    if (error) *error = e;
    return std::nullopt;
  }
  std::vector<StoredDocument> out;
  for (const std::string& id : ids) {
    auto d = load(id, error);
    if (!d) return std::nullopt;
    out.push_back(std::move(*d));
  }
  return out;
}

long SqliteStore::collect(const std::string& doc_id, const std::vector<PatchId>& live, std::string* error, uint64_t) {
  std::unordered_set<PatchId> keep(live.begin(), live.end());
  std::lock_guard lock(mu_);
  auto fail = [&](const std::string& what) {
    if (error) *error = err(what);
    sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    return -1L;
  };
  if (sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("begin");
  std::vector<int64_t> dead;
  {
    Stmt st(db_, "SELECT id FROM patches WHERE doc = ?");
    st.bind(1, doc_id);
    if (!st.ok()) return fail("collect");
    while (st.step() == SQLITE_ROW)
      if (!keep.count(PatchId(st.i64(0)))) dead.push_back(st.i64(0));
  }
  {
    Stmt st(db_, "DELETE FROM patches WHERE doc = ? AND id = ?");
    if (!st.ok()) return fail("collect");
    for (int64_t id : dead) {
      st.reset();
      st.bind(1, doc_id);
      st.bind(2, id);
      if (st.step() != SQLITE_DONE) return fail("collect");
    }
  }
  if (sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("commit");
  return long(dead.size());
}

PatchPtr SqliteStore::load_patch(const std::string& doc_id, PatchId id, std::string* error) {
  std::lock_guard lock(mu_);
  Stmt st(db_, "SELECT width, height, png FROM patches WHERE doc = ? AND id = ?");
  st.bind(1, doc_id);
  st.bind(2, int64_t(id));
  if (!st.ok() || st.step() != SQLITE_ROW) {
    if (error) *error = err("patch " + std::to_string(id) + " is not in the store");
    return nullptr;
  }
  std::string e;
  PatchPtr p = rows::decode_patch(id, st.blob(2), st.i64(0), st.i64(1), e);
  if (!p && error) *error = e;
  return p;
}

CompactionPlan plan_compaction(const Document& doc) {
  CompactionPlan plan;
  plan.seq = doc.seq();
  plan.live = doc.reachable_patches();
  // Which deltas an undo / redo may still read, and what each other one keeps: the document's
  // own fold (history_fold.h), so a restored document's history is the one it trimmed.
  const std::vector<uint64_t> held = doc.held_seqs();
  plan.held.insert(held.begin(), held.end());
  const auto& hist = doc.history();
  const std::vector<std::vector<uint32_t>> kept = fold_history(hist, held, doc.entries().size());
  plan.kept_of.resize(hist.size() + 1);
  for (size_t i = 0; i < hist.size(); ++i) {
    if (hist[i].seq >= plan.kept_of.size() || plan.held.count(hist[i].seq)) continue;
    std::vector<FaceChange>& out = plan.kept_of[hist[i].seq];
    out.reserve(kept[i].size());
    for (uint32_t r : kept[i]) out.push_back(hist[i].faces[r]);
  }
  return plan;
}

std::optional<CompactStats> Store::compact(const std::string& doc_id, const Document& doc, std::string* error) {
  return compact(doc_id, plan_compaction(doc), error);
}

std::optional<CompactStats> SqliteStore::compact(const std::string& doc_id, const CompactionPlan& plan, std::string* error) {
  const std::unordered_set<uint64_t>& held = plan.held;
  const std::vector<std::vector<FaceChange>>& kept_of = plan.kept_of;
  std::lock_guard lock(mu_);
  auto fail = [&](const std::string& what) -> std::optional<CompactStats> {
    if (error) *error = err(what);
    sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
    return std::nullopt;
  };
  if (sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("begin");
  struct Row { uint64_t seq; int64_t nfaces; bool folded; };
  std::vector<Row> rows;
  {
    Stmt st(db_, "SELECT seq, nfaces, folded FROM deltas WHERE doc = ? AND seq <= ?");
    st.bind(1, doc_id);
    st.bind(2, int64_t(plan.seq));
    if (!st.ok()) return fail("compact");
    while (st.step() == SQLITE_ROW) rows.push_back({uint64_t(st.i64(0)), st.i64(1), st.i64(2) != 0});
  }
  CompactStats stats;
  Stmt up(db_, "UPDATE deltas SET faces = ?, nfaces = ?, folded = 1, faces_crc = ? WHERE doc = ? AND seq = ?");
  if (!up.ok()) return fail("compact");
  for (const Row& r : rows) {
    if (held.count(r.seq) || r.seq == 0 || r.seq >= kept_of.size()) continue;
    const std::vector<FaceChange>& kept = kept_of[r.seq];
    if (r.folded && int64_t(kept.size()) == r.nfaces) continue;
    up.reset();
    const std::string faces = kept.empty() ? std::string() : encode_faces(kept, false);
    up.bind_blob(1, faces);
    up.bind(2, int64_t(kept.size()));
    up.bind(3, rows::faces_crc_of(faces));
    up.bind(4, doc_id);
    up.bind(5, int64_t(r.seq));
    if (up.step() != SQLITE_DONE) return fail("compact");
    ++stats.deltas_folded;
    stats.faces_dropped += size_t(std::max<int64_t>(0, r.nfaces - int64_t(kept.size())));
  }
  if (sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr) != SQLITE_OK) return fail("commit");
  return stats;
}

bool Store::collect_and_compact(const std::string& doc_id, const Document& doc, std::string* error) {
  return collect_and_compact(doc_id, plan_compaction(doc), error);
}

bool Store::collect_and_compact(const std::string& doc_id, const CompactionPlan& plan, std::string* error) {
  // reachable_patches() counts both sides of every operation an undo / redo stack holds.
  if (collect(doc_id, plan.live, error, plan.epoch) < 0) return false;
  return compact(doc_id, plan, error).has_value();
}

StoreStats SqliteStore::stats(std::string* error) {
  std::lock_guard lock(mu_);
  StoreStats s;
  std::error_code ec;
  s.file_bytes = fs::file_size(path_, ec);
  if (ec) s.file_bytes = 0;
  const uint64_t wal = fs::file_size(path_ + "-wal", ec);
  if (!ec) s.file_bytes += wal;
  auto one = [&](const char* sql) -> int64_t {
    Stmt st(db_, sql);
    return st.ok() && st.step() == SQLITE_ROW ? st.i64(0) : 0;
  };
  s.used_bytes = uint64_t(one("PRAGMA page_count") - one("PRAGMA freelist_count")) * uint64_t(one("PRAGMA page_size"));
  s.patches = uint64_t(one("SELECT count(*) FROM patches"));
  s.patch_bytes = uint64_t(one("SELECT coalesce(sum(length(png)), 0) FROM patches"));
  s.deltas = uint64_t(one("SELECT count(*) FROM deltas"));
  s.delta_bytes = uint64_t(one("SELECT coalesce(sum(length(faces) + length(new_patches) + length(boundaries) + 40), 0) FROM deltas"));
  return s;
}

bool SqliteStore::probe_write(std::string* error) {
  std::lock_guard lock(mu_);
  // 64 KiB, so that a disk with a few pages free does not pass for one with room for a stroke.
  if (exec("BEGIN IMMEDIATE; CREATE TABLE IF NOT EXISTS write_probe (b BLOB);"
           "INSERT INTO write_probe VALUES (zeroblob(65536)); DELETE FROM write_probe; COMMIT;",
           error))
    return true;
  exec("ROLLBACK", nullptr);
  return false;
}

bool SqliteStore::checkpoint(std::string* error) {
  std::lock_guard lock(mu_);
  return exec("PRAGMA wal_checkpoint(TRUNCATE)", error);
}

// ---------------------------------------------------------------------------------------------

std::variant<std::unique_ptr<Document>, std::string> restore_document(const StoredDocument& s, Renderer& renderer,
                                                                      const LoadOptions& load) {
  const std::string who = "document " + s.record.id;
  LoadResult r = load_mesh_bytes(s.record.mesh_bytes, s.record.mesh_name, std::string(), load);
  if (auto* e = std::get_if<MeshError>(&r)) return who + ": stored mesh: " + e->message();
  auto doc = std::make_unique<Document>(std::move(std::get<Mesh>(r)), s.record.options, renderer);
  for (size_t i = 0; i < s.deltas.size(); ++i) {
    const Delta& stored = s.deltas[i];
    std::optional<OpError> e;
    // Befores not stored are what each face holds when its delta is replayed (after the
    // delta's refinements, for the halves they make).
    e = doc->replay(stored, i < s.befores_stored.size() && !s.befores_stored[i]);
    if (e) return who + ": cannot replay seq " + std::to_string(stored.seq) + ": " + e->reason;
  }
  if (!s.placeholders.empty()) {
    // A stand-in for a collected patch must not be on any face (else the store lost a live
    // patch). One an undo / redo stack still names is kept (1x1; it can never be shown, see
    // Document's undo / redo rules); the others go.
    const std::unordered_set<PatchId> stand_ins(s.placeholders.begin(), s.placeholders.end());
    for (const FaceEntry& fe : doc->entries())
      if (stand_ins.count(fe.patch))
        return who + ": patch " + std::to_string(fe.patch) + " is missing from the store but still on a face";
    doc->collect_garbage();
  }
  return doc;
}

}  // namespace chameleon::store
