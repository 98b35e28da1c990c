// The service: the documents, and the threads everything runs on (PROTOCOL.md §9). No sockets
// and no GL here: a connection is a Peer (peer.h), and the renderer comes from a factory the
// caller gives (EGL in `chameleon serve`).
//
// Rooms (server/service):
//   outbox       - a document's clients and its messages in document order
//   host         - one document: its GL-thread tasks (snapshot, operations, picks, ...)
//   persistence  - the store and its thread: durable appends, compaction, restore
//   bulk         - uploads and exports, on a thread of their own
//   hub (here)   - the registry of documents, the threads, the entry points
// Threads:
//  - GL workers (HubOptions::gl_threads), each with a renderer of its own (its EGL context is
//    bound to it). Every document lives on one worker, which runs all its Document calls
//    (operations, snapshots, destruction; uploads are built on the bulk thread and handed over);
//    documents sharing a worker take turns (FairQueue), so no document's queue holds another's.
//  - a small encoder pool makes PNG patches; the store thread writes; the bulk thread parses
//    uploads and packs exports.
//  - callers (the Asio threads) only enqueue.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <variant>

#include "bulk.h"
#include "errors.h"
#include "ops.h"
#include "ops_json.h"
#include "options.h"
#include "peer.h"
#include "render_api.h"
#include "session.h"
#include "session_out.h"

namespace chameleon::service {

// A document as the HTTP API describes it (protocol::encode writes its body).
using DocInfo = protocol::DocumentInfo;

class Hub;
class DocHost;

// One connection's membership in one document. Thread-safe; every reply goes to the peer.
class Channel {
 public:
  ~Channel();  // leaves the document
  uint32_t client() const { return client_; }
  uint32_t user() const { return user_; }
  const std::string& doc_id() const;
  void op(protocol::RequestId id, Operation op);
  void pick(protocol::RequestId id, protocol::PickQuery q);
  void hash(protocol::RequestId id);
  void rename(protocol::RequestId id, std::string name);
  // Document settings (PROTOCOL.md §9.4): stored, then told to every client.
  void set_settings(protocol::RequestId id, protocol::SettingsMessage change);
  // Forwards this client's presence (already validated and merged by the caller) to the others.
  void presence(const protocol::PresenceState& state);
  void leave();

 private:
  friend class Hub;
  Channel(std::shared_ptr<DocHost> doc, Hub* hub, uint32_t client, uint32_t user);
  void refuse(const protocol::RequestId& id, Error e);  // an error reply, now (no document event)
  std::shared_ptr<DocHost> doc_;
  Hub* hub_;
  uint32_t client_, user_;
  bool left_ = false;
};

class Hub {
 public:
  // Starts the GL workers (each making its renderer with `renderer`), the encoders, the bulk
  // thread and, with a data folder, the store (documents load when first asked for; with
  // HubOptions::restore_at_start every one is rebuilt now); null + *error when no renderer can
  // be made or the store cannot be read.
  static std::unique_ptr<Hub> create(HubOptions options, RendererFactory renderer, std::string* error);
  ~Hub();  // closes every client (going_away), finishes the queues, destroys documents on the GL thread
  Hub(const Hub&) = delete;
  Hub& operator=(const Hub&) = delete;

  const HubOptions& options() const { return options_; }
  std::string gl_renderer() const;

  using CreateDone = std::function<void(std::variant<DocInfo, ServiceError>)>;
  // Parses `bytes` (format from the extension of `filename`) on the bulk thread, builds the
  // document on the GL thread and calls `done` (on some service thread). `id` empty: a fresh
  // random id.
  // uv_seams: the imported UV layout's seams are boundary edges (Topology::Options).
  void create_document(std::string bytes, std::string filename, std::string name, std::string id, CreateDone done,
                       bool uv_seams = false);
  // The same, blocking; for the sample, the store and tests.
  std::variant<DocInfo, ServiceError> create_document_from_file(const std::string& path, std::string id = {},
                                                                std::string name = {});

  // nullopt: no such document, or (with *error set) it cannot be loaded now (unavailable: the
  // store or the memory budget; internal: the stored document is damaged, with the reason).
  std::optional<DocInfo> info(const std::string& id, std::optional<ServiceError>* error = nullptr);
  // Memory the network holds for the service's budget (send queues, upload bodies): any thread.
  void charge_memory(size_t bytes);
  void release_memory(size_t bytes);
  // Acknowledged means stored: `done` is called (on some service thread) once the new name is
  // committed, with the document's info; or with not_found, forbidden (the sample), or
  // unavailable (the store takes no writes: nothing changed).
  using RenameDone = std::function<void(std::variant<DocInfo, ServiceError>)>;
  void rename(const std::string& id, std::string name, RenameDone done);
  // nullopt once the removal is committed (the document never comes back); else not_found,
  // forbidden (the sample) or unavailable (nothing was removed).
  using RemoveDone = std::function<void(std::optional<ServiceError>)>;
  void remove(const std::string& id, RemoveDone done);
  // The same, blocking (tests; never from a service thread).
  std::optional<ServiceError> remove(const std::string& id);

  // Export: format "glb" or "zip". Calls done with the bytes or an error (on some service thread).
  using ExportDone = std::function<void(std::variant<std::string, ServiceError>)>;
  void export_document(const std::string& id, const std::string& format, ExportDone done, ExportRequest req = {});
  static bool export_available();

  // Joins document `id` as a new client; the snapshot (welcome, mesh, patches, faces, snapshot,
  // others' presence) is sent to `peer` in order, then every later delta. Null when the document
  // is unknown, or (*error set, as info() says) when it cannot be loaded now. `user_token`
  // empty: a user of its own.
  std::shared_ptr<Channel> join(const std::string& id, const std::string& user_token, PeerPtr peer,
                                std::optional<ServiceError>* error = nullptr);

  // Documents held in memory now (the sample included): tests and benchmarks.
  size_t documents_in_memory();

  // Blocks until every task queued so far on the GL thread has run and the outboxes have been
  // delivered that far (tests, benchmarks).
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

}  // namespace chameleon::service
