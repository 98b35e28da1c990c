// The service's options and limits (the limits are told to every client in `welcome`).
#pragma once
#include <cstddef>
#include <string>

#include <nlohmann/json.hpp>

#include "document.h"
#include "ops_json.h"

namespace chameleon::service {

struct Limits {
  size_t message_bytes = protocol::kMaxMessageBytes;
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
  int workers = 2;       // PNG / Draco encoders
  int png_level = 1;     // zlib level of streamed patches
  int faces_level = 6;   // zlib level of packed FACES (PROTOCOL.md §9.3); 0: FACES go plain
  std::string data_dir;  // empty: memory only; DIR: DIR/chameleon.db; postgres://...: shared (server/store)
  std::string blobs;        // with postgres://: the blob store (a folder every server shares)
  std::string server_name;  // this server in the ownership rows (default: host name + pid)
  int lease_check_ms = 1000;  // shared store: how often owners check their documents' epochs
  size_t collect_every_ops = 500;  // per document: collect unreachable patches (+ compact the store)
  bool store_synchronous_full = true;  // false: synchronous=NORMAL (a power loss may drop the
                                       // last acknowledged operations; a process crash does not)
};

}  // namespace chameleon::service
