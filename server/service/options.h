// The service's options and limits (the limits are told to every client in `welcome`).
#pragma once
#include <cstddef>
#include <string>

#include "document.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "session_out.h"

namespace chameleon::service {

struct Limits {
  size_t message_bytes = protocol::kMaxMessageBytes;
  size_t stroke_points = kMaxStrokePoints;
  double ops_per_second = 60;
  size_t queue_bytes = 64u << 20;
  size_t upload_bytes = 256u << 20;
  double presence_per_second = 20;
  size_t pending_ops_per_document = 512;  // GL queue depth per document, then "busy"
  // What one uploaded file may cost (LoadOptions): refused with 413 past any of them.
  size_t max_faces = LoadOptions{}.max_faces;
  size_t max_vertices = LoadOptions{}.max_vertices;
  uint64_t max_texture_pixels = LoadOptions{}.max_texture_pixels;
  double max_coordinate = LoadOptions{}.max_coordinate;
  // What one operation may cost, so that no operation holds a GL worker for long: the
  // camera's pixels (every pass renders the whole viewport), and the brush's reach in screen
  // pixels (2 x radius x the centre line's length + the end caps; admission.h).
  uint64_t max_viewport_pixels = 3840u * 2160u;
  // 1920 x 1080: measured, the costliest stroke then takes ~30 ms (p99) on 2 llvmpipe cores
  // (bench_starve); at 4K it was ~45 ms. (A painter sharing the worker with a busy document
  // also waits out that document's housekeeping: docs/measured.md.)
  uint64_t max_brush_pixels = 1920u * 1080u;
  uint64_t uploads_in_flight_bytes = 512u << 20;  // upload bodies being received, all together
  size_t max_connections = 1024;                  // open TCP connections, then 503
  size_t max_documents = 1000;                    // documents held in memory, then 503
  LoadOptions load_options() const;
};

struct HubOptions {
  Limits limits;
  DocumentOptions document;
  int workers = 2;       // PNG / Draco encoders
  // GL workers: each a thread with an EGL context of its own; every document lives on one
  // (chosen at load: the one holding fewest), so one document's work never waits for
  // another's on a different worker, and documents sharing one take turns (FairQueue).
  int gl_threads = 2;
  int png_level = 1;     // zlib level of streamed patches
  int faces_level = 6;   // zlib level of packed FACES (PROTOCOL.md §9.3); 0: FACES go plain
  std::string data_dir;  // empty: memory only; DIR: DIR/chameleon.db; postgres://...: shared (server/store)
  std::string blobs;        // with postgres://: the blob store (a folder every server shares)
  std::string server_name;  // this server in the ownership rows (default: host name + pid)
  int lease_check_ms = 1000;  // shared store: how often owners check their documents' epochs
  size_t collect_every_ops = 500;  // per document: collect unreachable patches (+ compact the store)
  // One memory budget for the process (documents, send queues, uploads being received): past
  // it, idle documents leave memory first, then new work is refused (503). 0: none.
  size_t memory_bytes = size_t(12) << 30;
  int64_t idle_unload_ms = 300'000;  // a stored document nobody is in leaves memory after this
  bool restore_at_start = false;     // SQLite: rebuild every document at start (a damaged one stops it)
  bool store_synchronous_full = true;  // false: synchronous=NORMAL (a power loss may drop the
                                       // last acknowledged operations; a process crash does not)
  // The limits every client is told in its welcome (PROTOCOL.md §9.2).
  protocol::SessionLimits session_limits() const;
};

}  // namespace chameleon::service
