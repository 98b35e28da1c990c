// The server's documents and the order of everything that happens to them (PROTOCOL.md §9).
// No sockets and no Beast here: a connection is a Peer, and the hub only ever calls Peer::send
// and Peer::close, which never block.
//
// Threads:
//  - ONE GL thread owns the EglRenderer and runs every Document call (apply, pick, hash,
//    snapshot copies, construction and destruction): the EGL context is bound to it.
//  - a small worker pool encodes PNG patches, Draco meshes, exports and parses uploads.
//  - callers (the Asio threads) only enqueue.
// Order: each document has an outbox of slots, appended by the GL thread in the order it applies
// operations. Workers fill a slot's frames in any order; a slot goes out only when it and every
// slot before it are complete, so clients see deltas in document order although PNG encoding
// runs in parallel.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <variant>

#include <nlohmann/json.hpp>

#include "document.h"
#include "ops.h"
#include "ops_json.h"
#include "wire.h"

namespace chameleon::net {

// A connection as the hub sees it. Both calls are thread-safe and must not block.
class Peer {
 public:
  virtual ~Peer() = default;
  virtual void send(FramePtr frame) = 0;
  // Sends what is queued, then closes the WebSocket with `code`.
  virtual void close(uint16_t code, std::string reason) = 0;
};
using PeerPtr = std::shared_ptr<Peer>;

struct Limits {
  size_t message_bytes = 4u << 20;
  size_t stroke_points = kMaxStrokePoints;
  double ops_per_second = 60;
  size_t queue_bytes = 64u << 20;
  size_t upload_bytes = 256u << 20;
  double presence_per_second = 20;
  size_t pending_ops_per_document = 512;  // GL queue depth per document, then "busy"
  nlohmann::json to_json() const;
};

struct HubOptions {
  Limits limits;
  DocumentOptions document;
  int workers = 2;       // PNG / Draco / export pool
  int png_level = 1;     // zlib level of streamed patches
  std::string data_dir;  // empty: memory only; else DIR/chameleon.db (server/store)
  size_t collect_every_ops = 500;  // per document: collect unreachable patches (+ compact the store)
  bool store_synchronous_full = true;  // false: synchronous=NORMAL (a power loss may drop the
                                       // last acknowledged operations; a process crash does not)
};

struct DocInfo {
  std::string id, name;
  size_t faces = 0, vertices = 0, patches = 0, clients = 0;
  uint64_t seq = 0;
  nlohmann::json to_json() const;
};

struct HubError {
  int http_status = 400;
  std::string code, reason;
};

class Hub;

// One connection's membership in one document. Thread-safe; every reply goes to the peer.
class Channel {
 public:
  ~Channel();  // leaves the document
  uint32_t client() const { return client_; }
  uint32_t user() const { return user_; }
  const std::string& doc_id() const;
  void op(nlohmann::json id, Operation op);
  void pick(nlohmann::json id, protocol::PickQuery q);
  void hash(nlohmann::json id);
  void rename(nlohmann::json id, std::string name);
  // Forwards this client's presence (already validated and merged by the caller) to the others.
  void presence(nlohmann::json state);
  void leave();

 private:
  friend class Hub;
  struct Doc;
  Channel(std::shared_ptr<Doc> doc, Hub* hub, uint32_t client, uint32_t user);
  std::shared_ptr<Doc> doc_;
  Hub* hub_;
  uint32_t client_, user_;
  bool left_ = false;
};

class Hub {
 public:
  // Starts the GL thread (creating the EglRenderer there) and the workers; null + *error when no
  // GL context can be made.
  static std::unique_ptr<Hub> create(HubOptions options, std::string* error);
  ~Hub();  // closes every client (1001), finishes the GL queue, destroys documents on the GL thread
  Hub(const Hub&) = delete;
  Hub& operator=(const Hub&) = delete;

  const HubOptions& options() const { return options_; }
  std::string gl_renderer() const;

  using CreateDone = std::function<void(std::variant<DocInfo, HubError>)>;
  // Parses `bytes` (format from the extension of `filename`) on a worker, builds the document on
  // the GL thread and calls `done` (on some hub thread). `id` empty: a fresh random id.
  void create_document(std::string bytes, std::string filename, std::string name, std::string id,
                       CreateDone done);
  // The same, blocking; for the sample, the store and tests.
  std::variant<DocInfo, HubError> create_document_from_file(const std::string& path, std::string id = {},
                                                            std::string name = {});

  std::optional<DocInfo> info(const std::string& id);
  std::optional<DocInfo> rename(const std::string& id, std::string name);
  // 0 ok, 404 unknown, 403 the sample.
  int remove(const std::string& id);

  // Export: format "glb" or "zip". Calls done with the bytes or an error (on some hub thread).
  using ExportDone = std::function<void(std::variant<std::string, HubError>)>;
  void export_document(const std::string& id, const std::string& format, ExportDone done);
  static bool export_available();

  // Joins document `id` as a new client; the snapshot (welcome, mesh, patches, faces, snapshot,
  // others' presence) is sent to `peer` in order, then every later delta. Null when the document
  // is unknown. `user_token` empty: a user of its own.
  std::shared_ptr<Channel> join(const std::string& id, const std::string& user_token, PeerPtr peer);

  // Blocks until every task queued so far on the GL thread has run and the outboxes have been
  // flushed that far (tests, benchmarks).
  void drain();

  // A random 128-bit id as 32 hex digits (std::random_device).
  static std::string random_id();

 private:
  friend class Channel;
  struct Impl;
  explicit Hub(HubOptions options);
  HubOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace chameleon::net
