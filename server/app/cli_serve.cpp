// `chameleon serve`: the paint server (server/net, PROTOCOL.md §9).
#ifdef CHAMELEON_HAVE_NET
#include <sys/resource.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <thread>
#include <algorithm>

#include "cli.h"
#include "egl_renderer.h"
#include "log.h"
#include "server.h"

namespace chameleon {

namespace {

const char* kServeUsage = R"(Usage: chameleon serve [options]

Runs the paint server on one port: the web client's static files, the WebSocket sessions
(/ws?doc=ID) and the HTTP document API (/api/documents), as protocol/PROTOCOL.md section 9 says.

Options:
  --host ADDR        address to listen on (default 127.0.0.1)
  --port N           TCP port (default 8080; 0 picks a free one)
  --data DIR         keep documents in DIR/chameleon.db (SQLite: mesh, name, patches, operation
                     log, user tokens); each is loaded when first opened. A damaged database file
                     stops the server with the reason (exit 1); a damaged document is refused
                     with the reason when opened (see --check-at-start)
  --data postgres://USER@HOST:PORT/DB
                     share documents with other servers (PROTOCOL.md section 9.10): rows in
                     PostgreSQL, patch PNGs in --blobs; a document is loaded when first asked
                     for, by one server at a time (an epoch fences the others), and its clients
                     are closed with "moved" (4307) when another server takes it over
  --blobs DIR|s3://BUCKET[/PREFIX]?endpoint=URL[&region=R]
                     with postgres://: where every server keeps patch PNGs: a shared folder,
                     or S3 (credentials from AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY; the
                     endpoint may also come from AWS_ENDPOINT_URL, the region from AWS_REGION)
  --server-name S    this server in PostgreSQL's ownership rows (default HOST:PID)
  --lease-ms N       with postgres://: how often this server checks that it still owns its
                     documents, ms (default 1000)
  --sync full|normal SQLite synchronous mode of --data (default full: an operation is
                     acknowledged once it survives a power loss; normal: once it survives a crash
                     of the server)
  --collect-every N  drop unreachable patches (memory and --data) every N operations of a
                     document (default 500)
  --undo-mib N       memory per document for patches only undo / redo can reach, MiB (default
                     256; 0: no limit). Past it, with --data those patches leave memory and are
                     read back from the store when an undo needs them; without --data the oldest
                     undo steps are dropped and their users told how deep undo goes
  --web DIR          web client to serve (default: web_client/ beside the binary's source tree)
  --sample MESH      mesh of the public document "sample"
  --threads N        network threads (default 2)
  --gl-threads N     GL workers, each with an EGL context of its own; documents are spread over
                     them and never wait for one another's work (default: the number of cores)
  --ops-per-second N operations per second per connection (default 60)
  --queue-mib N      bytes queued per client before it is cut off, MiB (default 64)
  --upload-mib N     largest upload, MiB (default 256)
  --uploads-mib N    upload bodies being received at once, all together, MiB (default 512;
                     past it new uploads get 503)
  --max-faces N      faces an uploaded model may have (default 2000000; 413 beyond)
  --max-vertices N   vertices an uploaded model may have (default 2000000)
  --max-texture-pixels N
                     decoded texture pixels per uploaded model (default 16777216 = 4096 x 4096;
                     checked from the image headers before anything is decoded)
  --max-coordinate X largest coordinate magnitude of an uploaded model (default 1e9)
  --max-viewport-pixels N
                     pixels of an operation's camera (width x height; default 8294400 = 4K)
  --max-brush-pixels N
                     screen pixels a stroke's brush may sweep (2 x radius x its length + end
                     caps; default 2073600 = 1920 x 1080); a longer stroke is refused: send it
                     as a gesture of pieces
  --max-connections N
                     open connections (HTTP and WebSocket; default 1024; 503 beyond)
  --max-documents N  documents held in memory at once (default 1000; uploads 503 beyond)
  --memory-mib N     one memory budget for documents, send queues and uploads being received,
                     MiB (default 12288; 0: none). Stored documents load when first opened and
                     leave memory when idle; past the budget idle ones leave first, then new
                     work is refused (503) with the reason
  --idle-unload-s N  a stored document nobody has open leaves memory after N seconds (default 300)
  --check-at-start   SQLite: rebuild every stored document at start, so that a damaged one stops
                     the server (default: each is loaded, and checked, when first opened)
  --allow-origin O   also accept WebSocket upgrades from browser origin O (e.g.
                     https://paint.example.org; repeatable; * allows any). By default only the
                     server's own origin (http://HOST:PORT, and 127.0.0.1/localhost on loopback);
                     a client that sends no Origin header is always accepted
  --log-level L      what the server logs on stderr: error, warn, info (default) or debug; one
                     line per event, "TIME LEVEL [doc=ID] message" (UTC)
  -h, --help         this text

Ctrl-C or SIGTERM shuts the server down cleanly.
)";

// web_client/ of the source tree: beside the working directory, or above the binary's folder.
std::string default_web_root(const char* argv0) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (fs::is_directory("web_client", ec)) return "web_client";
  fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (ec) exe = argv0;
  for (fs::path p = exe.parent_path(); !p.empty() && p != p.root_path(); p = p.parent_path())
    if (fs::is_regular_file(p / "web_client" / "index.html", ec)) return (p / "web_client").string();
  return {};
}

}  // namespace

int serve_main(int argc, char** argv) {
  // Sockets never raise SIGPIPE (Asio sends with MSG_NOSIGNAL), but a closed stdout would: a
  // server must not die for printing "stopped" into a pipe nobody reads.
  std::signal(SIGPIPE, SIG_IGN);
  // A file-size limit reached is a failed write (EFBIG), refused like a full disk, not a kill.
  std::signal(SIGXFSZ, SIG_IGN);
  net::ServerOptions o;
  o.renderer = EglRenderer::factory();
  o.hub.gl_threads = int(std::clamp(std::thread::hardware_concurrency(), 1u, 16u));
  // Every connection is a descriptor: the soft limit (often 1024) goes up to the hard one, so
  // that --max-connections, not the kernel, is what refuses connections.
  if (rlimit rl{}; getrlimit(RLIMIT_NOFILE, &rl) == 0 && rl.rlim_cur < rl.rlim_max) {
    rl.rlim_cur = rl.rlim_max;
    setrlimit(RLIMIT_NOFILE, &rl);
  }
  o.handle_signals = true;
  bool web_given = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "chameleon serve: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    auto number = [&](long lo, long hi) -> long {
      const std::string v = value();
      char* end = nullptr;
      const long n = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end || n < lo || n > hi) {
        std::fprintf(stderr, "chameleon serve: %s must be %ld..%ld, got %s\n", a.c_str(), lo, hi, v.c_str());
        std::exit(2);
      }
      return n;
    };
    if (a == "-h" || a == "--help") {
      std::fputs(kServeUsage, stdout);
      return 0;
    } else if (a == "--host") {
      o.host = value();
    } else if (a == "--port") {
      o.port = uint16_t(number(0, 65535));
    } else if (a == "--data") {
      o.hub.data_dir = value();
    } else if (a == "--blobs") {
      o.hub.blobs = value();
    } else if (a == "--server-name") {
      o.hub.server_name = value();
    } else if (a == "--lease-ms") {
      o.hub.lease_check_ms = int(number(50, 600000));
    } else if (a == "--sync") {
      const std::string v = value();
      if (v != "full" && v != "normal") {
        std::fprintf(stderr, "chameleon serve: --sync must be full or normal, got %s\n", v.c_str());
        return 2;
      }
      o.hub.store_synchronous_full = v == "full";
    } else if (a == "--collect-every") {
      o.hub.collect_every_ops = size_t(number(1, 1000000));
    } else if (a == "--undo-mib") {
      o.hub.document.undo_bytes = size_t(number(0, 1 << 20)) << 20;
    } else if (a == "--web") {
      o.web_root = value();
      web_given = true;
    } else if (a == "--sample") {
      o.sample_path = value();
    } else if (a == "--gl-threads") {
      o.hub.gl_threads = int(number(1, 64));
    } else if (a == "--threads") {
      o.io_threads = int(number(1, 64));
    } else if (a == "--ops-per-second") {
      o.hub.limits.ops_per_second = double(number(1, 100000));
    } else if (a == "--queue-mib") {
      o.hub.limits.queue_bytes = size_t(number(1, 4096)) << 20;
    } else if (a == "--upload-mib") {
      o.hub.limits.upload_bytes = size_t(number(1, 4096)) << 20;
    } else if (a == "--uploads-mib") {
      o.hub.limits.uploads_in_flight_bytes = uint64_t(number(1, 1 << 20)) << 20;
    } else if (a == "--max-faces") {
      o.hub.limits.max_faces = size_t(number(1, 1L << 30));
    } else if (a == "--max-vertices") {
      o.hub.limits.max_vertices = size_t(number(3, 1L << 30));
    } else if (a == "--max-texture-pixels") {
      o.hub.limits.max_texture_pixels = uint64_t(number(1, 1L << 30));
    } else if (a == "--max-coordinate") {
      const std::string v = value();
      char* end = nullptr;
      const double x = std::strtod(v.c_str(), &end);
      if (v.empty() || *end || !(x >= 1 && x <= 1e15)) {
        std::fprintf(stderr, "chameleon serve: --max-coordinate must be a number in 1..1e15, got %s\n", v.c_str());
        return 2;
      }
      o.hub.limits.max_coordinate = x;
    } else if (a == "--max-viewport-pixels") {
      o.hub.limits.max_viewport_pixels = uint64_t(number(1, 1L << 28));
    } else if (a == "--max-brush-pixels") {
      o.hub.limits.max_brush_pixels = uint64_t(number(1, 1L << 40));
    } else if (a == "--max-connections") {
      o.hub.limits.max_connections = size_t(number(1, 1 << 20));
    } else if (a == "--max-documents") {
      o.hub.limits.max_documents = size_t(number(1, 1 << 24));
    } else if (a == "--memory-mib") {
      o.hub.memory_bytes = size_t(number(0, 1L << 24)) << 20;
    } else if (a == "--idle-unload-s") {
      o.hub.idle_unload_ms = int64_t(number(0, 86400 * 30)) * 1000;
    } else if (a == "--check-at-start") {
      o.hub.restore_at_start = true;
    } else if (a == "--allow-origin") {
      o.allowed_origins.push_back(value());
    } else if (a == "--log-level") {
      const std::string v = value();
      const auto l = log::parse_level(v);
      if (!l) {
        std::fprintf(stderr, "chameleon serve: --log-level must be error, warn, info or debug, got %s\n", v.c_str());
        return 2;
      }
      log::set_level(*l);
    } else {
      std::fprintf(stderr, "chameleon serve: unknown option %s (see --help)\n", a.c_str());
      return 2;
    }
  }
  if (!web_given) o.web_root = default_web_root(argv[0]);
  if (o.hub.server_name.empty()) {
    char host[256] = {};
    gethostname(host, sizeof host - 1);
    o.hub.server_name = std::string(host) + ":" + std::to_string(getpid());
  }

  std::string error;
  auto server = net::Server::create(o, &error);
  if (!server) {
    log::error("%s", error.c_str());
    return 1;
  }
  server->start();
  std::printf("chameleon serve: listening on http://%s:%u/ (GL: %s; web: %s%s)\n", o.host.c_str(),
              unsigned(server->port()), server->hub().gl_renderer().c_str(),
              o.web_root.empty() ? "none" : o.web_root.c_str(), o.sample_path.empty() ? "" : "; sample: /ws?doc=sample");
  std::fflush(stdout);
  server->wait();
  server.reset();
  std::printf("chameleon serve: stopped\n");
  return 0;
}

}  // namespace chameleon
#endif
