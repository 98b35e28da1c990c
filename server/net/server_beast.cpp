// The only server translation unit with Beast in it: listener, HTTP session (static files,
// document API, exports), WebSocket session. Shaped after Beast's example/websocket/server/
// chat-multi: one class per job, errors as error_code to one quiet fail(), broadcasts share one
// immutable frame, each session keeps a queue with one write in flight.
#include "server.h"

#include <algorithm>
#include <atomic>
#include <map>
#include <optional>
#include <chrono>
#include <cmath>
#include <deque>
#include <filesystem>
#include <mutex>
#include <thread>
#include <vector>

#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include "log.h"
#include "file.h"
#include "png_codec.h"
#include "session.h"
#include "session_out.h"

namespace chameleon::net {

using namespace protocol;
using service::Channel;
using service::DocInfo;
using service::ErrorCode;
using service::Hub;
using service::Limits;
using service::Peer;
using service::ServiceError;

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;
namespace fs = std::filesystem;

namespace {

void fail(beast::error_code ec, const char* what) {
  if (ec == asio::error::operation_aborted || ec == websocket::error::closed || ec == asio::error::eof ||
      ec == http::error::end_of_stream || ec == asio::error::connection_reset ||
      ec == asio::error::broken_pipe || ec == beast::error::timeout || ec == asio::error::bad_descriptor ||
      ec == asio::error::not_connected)  // a read still pending when a closed tab's socket shut down
    return;
  log::warn("%s: %s", what, ec.message().c_str());
}

// The service's error codes as HTTP statuses (the service itself knows no HTTP).
int http_status(ErrorCode c) {
  switch (c) {
    case ErrorCode::bad_request:
    case ErrorCode::bad_mesh: return 400;
    case ErrorCode::too_large: return 413;
    case ErrorCode::forbidden: return 403;
    case ErrorCode::not_found: return 404;
    case ErrorCode::not_implemented: return 501;
    case ErrorCode::unavailable: return 503;
    case ErrorCode::internal:
    case ErrorCode::export_failed: return 500;
  }
  return 500;
}


int hex_digit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// Percent-decoding; nullopt on a malformed escape or an encoded NUL.
std::optional<std::string> url_decode(std::string_view s, bool plus_is_space) {
  std::string out;
  out.reserve(s.size());
  for (size_t i = 0; i < s.size(); ++i) {
    char c = s[i];
    if (c == '%') {
      if (i + 2 >= s.size()) return std::nullopt;
      const int h = hex_digit(s[i + 1]), l = hex_digit(s[i + 2]);
      if (h < 0 || l < 0) return std::nullopt;
      c = char(h * 16 + l);
      if (c == '\0') return std::nullopt;
      i += 2;
    } else if (c == '+' && plus_is_space) {
      c = ' ';
    } else if (c == '\0') {
      return std::nullopt;
    }
    out.push_back(c);
  }
  return out;
}

struct Target {
  std::string path;
  std::map<std::string, std::string> query;
  bool ok = true;
  bool nul = false;  // the path holds a NUL, raw or as %00: a path that names nothing (404)
};

Target split_target(std::string_view t) {
  Target out;
  const size_t q = t.find('?');
  const std::string_view raw = t.substr(0, q);
  auto p = url_decode(raw, false);
  if (!p) {
    out.ok = false;
    out.nul = raw.find('\0') != std::string_view::npos || raw.find("%00") != std::string_view::npos;
    return out;
  }
  out.path = *p;
  if (q == std::string_view::npos) return out;
  std::string_view rest = t.substr(q + 1);
  while (!rest.empty()) {
    const size_t amp = rest.find('&');
    std::string_view kv = rest.substr(0, amp);
    const size_t eq = kv.find('=');
    auto k = url_decode(kv.substr(0, eq), true);
    auto v = url_decode(eq == std::string_view::npos ? std::string_view() : kv.substr(eq + 1), true);
    if (!k || !v) {
      out.ok = false;
      return out;
    }
    out.query.emplace(*k, *v);
    if (amp == std::string_view::npos) break;
    rest = rest.substr(amp + 1);
  }
  return out;
}

std::string_view mime_type(const std::string& path) {
  const auto dot = path.rfind('.');
  std::string ext = dot == std::string::npos ? "" : path.substr(dot);
  for (char& c : ext) c = char(std::tolower(static_cast<unsigned char>(c)));
  if (ext == ".html" || ext == ".htm") return "text/html; charset=utf-8";
  if (ext == ".js" || ext == ".mjs") return "text/javascript; charset=utf-8";
  if (ext == ".wasm") return "application/wasm";
  if (ext == ".json" || ext == ".map") return "application/json";
  if (ext == ".css") return "text/css; charset=utf-8";
  if (ext == ".png") return "image/png";
  if (ext == ".jpg" || ext == ".jpeg") return "image/jpeg";
  if (ext == ".svg") return "image/svg+xml";
  if (ext == ".ico") return "image/x-icon";
  if (ext == ".txt" || ext == ".md") return "text/plain; charset=utf-8";
  if (ext == ".glb") return "model/gltf-binary";
  if (ext == ".gltf") return "model/gltf+json";
  if (ext == ".drc") return "application/octet-stream";
  return "application/octet-stream";
}

bool valid_user_token(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  for (char c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-')) return false;
  return true;
}

bool valid_utf8(std::string_view s) {
  size_t i = 0;
  while (i < s.size()) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    size_t n = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
    if (n == 0 || i + n > s.size()) return false;
    for (size_t k = 1; k < n; ++k)
      if ((static_cast<unsigned char>(s[i + k]) >> 6) != 2) return false;
    i += n;
  }
  return true;
}

// A document id as it may appear in a request: 1..64 of A-Z a-z 0-9 _ - (random ids are 32 hex
// digits; "sample"). Anything else ("..", "/", "%2e", NUL, very long) is refused before the hub
// sees it; ids are never paths anyway (the store keeps them as data).
bool valid_doc_id(const std::string& s) { return valid_user_token(s); }

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = char(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

// An Origin header value as compared: lower case, surrounding blanks and one trailing '/' gone.
std::string normal_origin(std::string_view o) {
  while (!o.empty() && (o.front() == ' ' || o.front() == '\t')) o.remove_prefix(1);
  while (!o.empty() && (o.back() == ' ' || o.back() == '\t')) o.remove_suffix(1);
  if (!o.empty() && o.back() == '/') o.remove_suffix(1);
  return lower(o);
}

}  // namespace

class WsSession;

struct Server::Impl {
  ServerOptions options;
  asio::io_context ioc;
  std::unique_ptr<Hub> hub;
  std::optional<tcp::acceptor> acceptor;
  std::optional<asio::signal_set> signals;
  std::vector<std::thread> threads;
  std::mutex sessions_mu;
  std::vector<std::weak_ptr<WsSession>> sessions;
  std::atomic<bool> stopping{false};
  uint16_t port = 0;
  fs::path web_root;  // canonical, or empty
  // Origin check (server.h): normalised allowed origins; any_origin for "*" or check_origin off;
  // wildcard_bind: also an Origin matching the request's Host.
  std::vector<std::string> origins;
  bool any_origin = false;
  bool wildcard_bind = false;

  bool loopback_bind = false;
  std::vector<std::string> extra_hosts;  // host names of --allow-origin entries (lower case)

  void set_origins(const asio::ip::address& addr);
  bool origin_allowed(std::string_view origin, std::string_view host_header) const;
  // DNS rebinding: a loopback server answers only requests whose Host names a loopback address
  // (127.0.0.0/8, localhost, [::1], any port: a proxy on this machine may forward its own) or
  // the host of an --allow-origin entry. A request with no Host (HTTP/1.0) is a local tool's.
  bool host_allowed(std::string_view host_header) const;

  // Open connections (HTTP and WebSocket), against Limits::max_connections.
  std::atomic<size_t> connections{0};
  // Upload bodies being received, against Limits::uploads_in_flight_bytes.
  std::atomic<uint64_t> upload_bytes_in_flight{0};
  // Accept errors (EMFILE ...): the loop backs off instead of spinning, and says so once.
  std::optional<asio::steady_timer> accept_timer;
  bool accept_failing = false;

  explicit Impl(int io_threads) : ioc(std::max(1, io_threads)) {}
  void do_accept();
  void on_accept(beast::error_code ec, tcp::socket socket);
  void register_session(const std::shared_ptr<WsSession>& s);
  void stop();
};

// One connection's place under Limits::max_connections, held by its session (and handed on to
// the WebSocket session an upgrade makes).
class ConnectionSlot {
 public:
  explicit ConnectionSlot(std::atomic<size_t>& n) : n_(n) {}
  ~ConnectionSlot() { n_.fetch_sub(1); }
  ConnectionSlot(const ConnectionSlot&) = delete;
  ConnectionSlot& operator=(const ConnectionSlot&) = delete;

 private:
  std::atomic<size_t>& n_;
};

// Bytes reserved under Limits::uploads_in_flight_bytes while an upload's body is received and
// parsed; given back when its answer is made.
class UploadReservation {
 public:
  UploadReservation(std::atomic<uint64_t>& n, uint64_t bytes, Hub& hub) : n_(n), bytes_(bytes), hub_(hub) {
    hub_.charge_memory(size_t(bytes));
  }
  ~UploadReservation() {
    n_.fetch_sub(bytes_);
    hub_.release_memory(size_t(bytes_));
  }
  UploadReservation(const UploadReservation&) = delete;
  UploadReservation& operator=(const UploadReservation&) = delete;

 private:
  std::atomic<uint64_t>& n_;
  uint64_t bytes_;
  Hub& hub_;
};

// ---- WebSocket session -----------------------------------------------------------------------

class WsSession : public Peer, public std::enable_shared_from_this<WsSession> {
 public:
  WsSession(tcp::socket&& socket, Server::Impl& srv, std::shared_ptr<ConnectionSlot> slot)
      : ws_(std::move(socket)), srv_(srv), slot_(std::move(slot)), presence_timer_(ws_.get_executor()) {
    const Limits& lim = srv_.options.hub.limits;
    tokens_ = lim.ops_per_second;
    last_refill_ = std::chrono::steady_clock::now();
  }

  void run(http::request<http::string_body> req, std::string doc, std::string user) {
    doc_ = std::move(doc);
    user_ = std::move(user);
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.set_option(websocket::stream_base::decorator(
        [](websocket::response_type& res) { res.set(http::field::server, "chameleon"); }));
    // Sizes are enforced per message below (on_read), so that a message over the limit is skipped
    // with an error and the connection goes on. Beast's own bound is only a backstop: a message (or
    // a frame header announcing one) of more than 64 times the limit, up to 2^64 - 1 bytes, would
    // keep the connection busy for ever, so it is closed with CloseCode::message_too_big at once.
    ws_.read_message_max(std::max<uint64_t>(uint64_t(srv_.options.hub.limits.message_bytes) * 64, 64u << 20));
    ws_.auto_fragment(false);
    ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, shared_from_this()));
  }

  ~WsSession() override {
    if (srv_.hub) srv_.hub->release_memory(queued_.load());  // frames never written
  }

  // Peer: any thread.
  void send(FramePtr f) override {
    if (dead_.load()) return;
    const size_t q = add_queued(f->bytes.size());
    // A message on its own is always taken (the frame is shared; a glTF's LOOK or its textures may
    // be larger than the queue): what closes a client is a backlog past the limit.
    if (q > srv_.options.hub.limits.queue_bytes && q > f->bytes.size()) {
      sub_queued(f->bytes.size());
      if (!dead_.exchange(true)) asio::post(ws_.get_executor(), [self = shared_from_this()] { self->too_slow(); });
      return;
    }
    asio::post(ws_.get_executor(), [self = shared_from_this(), f = std::move(f)] { self->on_send(f); });
  }

  void close(uint16_t code, std::string reason) override {
    asio::post(ws_.get_executor(), [self = shared_from_this(), code, reason = std::move(reason)] {
      if (self->dead_ || self->close_code_) return;
      self->close_code_ = code;
      self->close_reason_ = reason;
      if (!self->writing_) self->start_close();
    });
  }

 private:
  void on_accept(beast::error_code ec) {
    if (ec) return fail(ec, "websocket accept");
    accepted_ = true;
    srv_.register_session(shared_from_this());
    std::optional<ServiceError> why;
    if (valid_doc_id(doc_)) channel_ = srv_.hub->join(doc_, user_, shared_from_this(), &why);
    if (!channel_) {
      // Queued now (before the close starts) and counted, as on_write() subtracts what it sent.
      // A document that cannot be loaded now (the store, the memory budget) is no "unknown
      // document": try again later (the client reconnects); a damaged one is `damaged`.
      const bool damaged = why && why->code == ErrorCode::internal;
      FramePtr f = text_frame(encode(ErrorMessage{
          {}, why ? why->to_error() : Error{"unknown_document", "no document with that id"}}));
      add_queued(f->bytes.size());
      on_send(f);
      const CloseCode code = !why ? CloseCode::unknown_document : damaged ? CloseCode::damaged : CloseCode::try_again_later;
      close_code_ = close_value(code);
      close_reason_ = close_reason(code);
      if (!writing_) start_close();
    }
    do_read();
  }

  void do_read() {
    ws_.async_read_some(buf_, 64 * 1024, beast::bind_front_handler(&WsSession::on_read, shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec) {
      fail(ec, "websocket read");
      return end();
    }
    const Limits& lim = srv_.options.hub.limits;
    if (oversize_ || buf_.size() > lim.message_bytes) {
      oversize_ = true;
      buf_.consume(buf_.size());
    }
    if (ws_.is_message_done()) {
      if (oversize_)
        refuse({}, {"message_too_large", "a message may be at most " + std::to_string(lim.message_bytes) + " bytes"});
      else
        handle(ws_.got_text());
      buf_.consume(buf_.size());
      oversize_ = false;
    }
    if (!dead_) do_read();
  }

  void reply(std::string text) { send(text_frame(std::move(text))); }
  void refuse(const RequestId& id, Error e) { reply(encode(ErrorMessage{id, std::move(e)})); }

  // Bytes queued for this client, counted here (Limits::queue_bytes) and in the service's
  // memory budget. Returns the new total.
  size_t add_queued(size_t n) {
    srv_.hub->charge_memory(n);
    return queued_.fetch_add(n) + n;
  }
  void sub_queued(size_t n) {
    srv_.hub->release_memory(n);
    queued_.fetch_sub(n);
  }

  bool take_token() {
    const Limits& lim = srv_.options.hub.limits;
    const auto now = std::chrono::steady_clock::now();
    tokens_ = std::min(lim.ops_per_second,
                       tokens_ + std::chrono::duration<double>(now - last_refill_).count() * lim.ops_per_second);
    last_refill_ = now;
    if (tokens_ < 1.0) return false;
    tokens_ -= 1.0;
    return true;
  }

  void handle(bool text) {
    if (!text) return refuse({}, {"binary_not_expected", "clients send text messages only"});
    if (!channel_) return;
    const auto data = buf_.data();
    const Limits& lim = srv_.options.hub.limits;
    protocol::DecodedMessage m = protocol::decode_client_message(
        std::string_view(static_cast<const char*>(data.data()), data.size()), lim.stroke_points);
    RequestId& id = m.id;
    // Requests that cost the document work count against the rate, even when malformed (a rename
    // only once it is valid).
    if ((m.type == "op" || m.type == "pick" || m.type == "hash") && !take_token())
      return refuse(id, {"rate_limited", m.type == "op" ? "more than " + std::to_string(int(lim.ops_per_second)) +
                                                              " requests per second; operation dropped"
                                                        : std::string("too many requests per second")});
    if (auto* e = std::get_if<protocol::DecodeError>(&m.body)) return refuse(id, std::move(*e));
    auto& msg = std::get<protocol::ClientMessage>(m.body);
    if (auto* o = std::get_if<protocol::OpMessage>(&msg)) return channel_->op(std::move(id), std::move(o->op));
    if (auto* p = std::get_if<protocol::PickMessage>(&msg)) return channel_->pick(std::move(id), p->query);
    if (std::holds_alternative<protocol::HashMessage>(msg)) return channel_->hash(std::move(id));
    if (std::holds_alternative<protocol::PingMessage>(msg)) return reply(encode(PongMessage{id}));
    if (auto* r = std::get_if<protocol::RenameMessage>(&msg)) {
      // A rename is a durable commit and a broadcast: it counts against the request rate too.
      if (!take_token()) return refuse(id, {"rate_limited", "too many requests per second"});
      return channel_->rename(std::move(id), r->name);
    }
    if (auto* st = std::get_if<protocol::SettingsMessage>(&msg)) {
      if (!take_token()) return refuse(id, {"rate_limited", "too many requests per second"});
      return channel_->set_settings(std::move(id), *st);
    }
    if (auto* pr = std::get_if<protocol::PresenceMessage>(&msg)) return on_presence(pr->state);
  }

  void on_presence(const PresenceState& state) {
    if (!presence_pending_) presence_pending_.emplace();
    presence_pending_->merge(state);
    const auto interval = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(1.0 / std::max(0.1, srv_.options.hub.limits.presence_per_second)));
    const auto now = std::chrono::steady_clock::now();
    if (now - last_presence_ >= interval) return flush_presence();
    if (presence_armed_) return;
    presence_armed_ = true;
    presence_timer_.expires_at(last_presence_ + interval);
    presence_timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      self->presence_armed_ = false;
      if (!ec && !self->dead_) self->flush_presence();
    });
  }

  void flush_presence() {
    if (!presence_pending_ || !channel_) return;
    last_presence_ = std::chrono::steady_clock::now();
    channel_->presence(*presence_pending_);
    presence_pending_.reset();
  }

  // Strand only.
  void on_send(const FramePtr& f) {
    if (dead_) return;
    queue_.push_back(f);
    if (!writing_) do_write();
  }

  void do_write() {
    writing_ = true;
    const FramePtr& f = queue_.front();
    ws_.binary(f->binary);
    ws_.async_write(asio::buffer(f->bytes), beast::bind_front_handler(&WsSession::on_write, shared_from_this()));
  }

  void on_write(beast::error_code ec, std::size_t) {
    if (!queue_.empty()) {
      sub_queued(queue_.front()->bytes.size());
      queue_.pop_front();
    }
    if (ec) {
      fail(ec, "websocket write");
      return cut(nullptr);
    }
    if (!queue_.empty() && !dead_) return do_write();
    writing_ = false;
    if (close_code_ && !closing_) start_close();
  }

  void start_close() {
    closing_ = true;
    ws_.async_close(websocket::close_reason(websocket::close_code(close_code_), close_reason_),
                    [self = shared_from_this()](beast::error_code ec) {
                      if (ec) fail(ec, "websocket close");
                      self->end();
                    });
  }

  // A client that does not read what it is sent (its queue passed queue_bytes): what is queued
  // and not yet on the wire is dropped, the frame being written ends whole, and a close frame
  // CloseCode::too_slow follows it (PROTOCOL.md §9.6). A client that does not take even that within
  // kCloseGrace is cut off.
  void too_slow() {
    log::warn(log::Doc{doc_}, "closing a client: send queue over %zu bytes", srv_.options.hub.limits.queue_bytes);
    while (queue_.size() > (writing_ ? 1u : 0u)) {
      sub_queued(queue_.back()->bytes.size());
      queue_.pop_back();
    }
    if (!close_code_) close_code_ = close_value(CloseCode::too_slow), close_reason_ = close_reason(CloseCode::too_slow);
    if (channel_) {  // no longer a member: the document and its other clients go on without it
      channel_->leave();
      channel_.reset();
    }
    close_timer_.expires_after(kCloseGrace);
    close_timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (!ec && !self->ended_) self->cut("too slow: the close frame was not taken");
    });
    if (!writing_ && !closing_) start_close();
  }
  static constexpr std::chrono::seconds kCloseGrace{5};

  // Drops the connection at once.
  void cut(const char* why) {
    dead_ = true;
    if (why) log::warn(log::Doc{doc_}, "dropping a client: %s", why);
    beast::error_code ec;
    beast::get_lowest_layer(ws_).socket().shutdown(tcp::socket::shutdown_both, ec);
    beast::get_lowest_layer(ws_).socket().close(ec);
    queue_.clear();
    end();
  }

  void end() {
    ended_ = true;
    close_timer_.cancel();
    presence_timer_.cancel();
    if (channel_) {
      channel_->leave();
      channel_.reset();
    }
  }

  websocket::stream<beast::tcp_stream> ws_;
  Server::Impl& srv_;
  std::shared_ptr<ConnectionSlot> slot_;
  std::string doc_, user_;
  std::shared_ptr<Channel> channel_;
  beast::flat_buffer buf_;
  bool oversize_ = false;
  bool accepted_ = false;
  std::deque<FramePtr> queue_;
  std::atomic<size_t> queued_{0};
  std::atomic<bool> dead_{false};
  bool writing_ = false;
  bool closing_ = false;
  uint16_t close_code_ = 0;
  std::string close_reason_;
  double tokens_ = 0;
  std::chrono::steady_clock::time_point last_refill_;
  asio::steady_timer presence_timer_;
  asio::steady_timer close_timer_{ws_.get_executor()};
  bool ended_ = false;
  std::optional<PresenceState> presence_pending_;  // to forward when the window opens
  bool presence_armed_ = false;
  std::chrono::steady_clock::time_point last_presence_{};
  friend struct Server::Impl;
};

// ---- HTTP session ----------------------------------------------------------------------------

class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(tcp::socket&& socket, Server::Impl& srv, std::shared_ptr<ConnectionSlot> slot)
      : stream_(std::move(socket)), srv_(srv), slot_(std::move(slot)) {}

  void run() {
    asio::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::do_read, shared_from_this()));
  }

  // Over the connection limit: one 503 and the connection closes (nothing is read).
  void refuse_busy() {
    asio::dispatch(stream_.get_executor(), [self = shared_from_this()] {
      self->keep_alive_ = false;
      self->send(self->error(503, "unavailable",
                             "the server has " + std::to_string(self->srv_.options.hub.limits.max_connections) +
                                 " connections open (its limit); try again shortly"));
    });
  }

 private:
  using Response = http::response<http::string_body>;
  static constexpr uint32_t kHeaderLimit = 16 * 1024;  // request line + headers
  static constexpr uint64_t kSmallBody = 64 * 1024;     // any request but an upload (a rename's JSON)

  void do_read() {
    parser_.emplace();
    // Beast checks a Content-Length against this as the header ends; on_header narrows it for
    // anything but an upload.
    parser_->body_limit(srv_.options.hub.limits.upload_bytes);
    parser_->header_limit(kHeaderLimit);
    // A request line and headers come within 30 s (a connection that trickles them holds a
    // place under --max-connections); the body then has 300 s.
    stream_.expires_after(std::chrono::seconds(30));
    http::async_read_header(stream_, buf_, *parser_,
                            beast::bind_front_handler(&HttpSession::on_header, shared_from_this()));
  }

  template <class Header>
  static bool is_upload(const Header& h) {
    if (h.method() != http::verb::post) return false;
    const Target t = split_target(h.target());
    return t.ok && (t.path == "/api/documents" || t.path == "/api/documents/");
  }

  bool read_error(beast::error_code ec) {
    if (ec == http::error::end_of_stream) return shutdown(), true;
    if (ec == http::error::body_limit) {
      keep_alive_ = false;
      const bool upload = reservation_ != nullptr || is_upload(parser_->get());
      send(error(413, "too_large",
                 upload ? "an upload may be at most " + std::to_string(srv_.options.hub.limits.upload_bytes) + " bytes"
                        : "this request's body may be at most " + std::to_string(kSmallBody) + " bytes"));
      return true;
    }
    if (ec == http::error::header_limit) {
      keep_alive_ = false;
      send(error(431, "headers_too_large",
                 "the request line and headers may be at most " + std::to_string(kHeaderLimit) + " bytes"));
      return true;
    }
    if (ec && ec != http::error::partial_message &&
        ec.category() == http::make_error_code(http::error::bad_version).category()) {
      keep_alive_ = false;  // any other malformed request: 400, then close
      send(error(400, "bad_request", "malformed HTTP request: " + ec.message()));
      return true;
    }
    if (ec) return fail(ec, "http read"), true;
    return false;
  }

  // The header is in: requests that must not be served are answered before any body is read,
  // and only an upload may have a big body (reserved under the in-flight budget first).
  void on_header(beast::error_code ec, std::size_t) {
    if (read_error(ec)) return;
    const auto& h = parser_->get();
    keep_alive_ = h.keep_alive();
    reservation_.reset();
    if (auto host = h.find(http::field::host); host != h.end() && !srv_.host_allowed(host->value())) {
      keep_alive_ = false;
      return send(error(403, "forbidden_host",
                        "this server answers to its own address only, not to the host name " +
                            std::string(host->value().substr(0, 200)) +
                            " (a page on another site may have resolved its name to this machine)"));
    }
    const bool writes = h.method() != http::verb::get && h.method() != http::verb::head &&
                        h.method() != http::verb::options;
    if (auto origin = h.find(http::field::origin); writes && origin != h.end()) {
      auto host = h.find(http::field::host);
      if (!srv_.origin_allowed(origin->value(), host == h.end() ? std::string_view() : host->value())) {
        keep_alive_ = false;
        return send(error(403, "forbidden_origin",
                          "a request from origin " + std::string(origin->value().substr(0, 200)) +
                              " may not change anything here: not this server's origin (start the server with "
                              "--allow-origin ORIGIN to allow it)"));
      }
    }
    if (is_upload(h)) {
      // A body a page on any site may send without asking first (a form, text/plain) is never
      // a model: uploads say what they are (application/octet-stream, model/...).
      if (auto ct = h.find(http::field::content_type); ct != h.end()) {
        std::string essence = lower(ct->value().substr(0, ct->value().find(';')));
        while (!essence.empty() && essence.back() == ' ') essence.pop_back();
        if (essence == "text/plain" || essence == "application/x-www-form-urlencoded" ||
            essence == "multipart/form-data") {
          keep_alive_ = false;
          return send(error(415, "unsupported_media_type",
                            "an upload is the model file's bytes with Content-Type application/octet-stream (or "
                            "model/...), not " + essence));
        }
      }
      const Limits& lim = srv_.options.hub.limits;
      const auto length = parser_->content_length();
      if (length && *length > lim.upload_bytes) {
        keep_alive_ = false;
        return send(error(413, "too_large", "an upload may be at most " + std::to_string(lim.upload_bytes) +
                                                " bytes; this one is " + std::to_string(*length)));
      }
      // A chunked body may grow to the limit: it reserves the limit.
      const uint64_t want = length ? *length : lim.upload_bytes;
      if (srv_.upload_bytes_in_flight.fetch_add(want) + want > lim.uploads_in_flight_bytes) {
        srv_.upload_bytes_in_flight.fetch_sub(want);
        keep_alive_ = false;
        return send(error(503, "unavailable", "too many uploads are being received at once; try again shortly"));
      }
      reservation_ = std::make_shared<UploadReservation>(srv_.upload_bytes_in_flight, want, *srv_.hub);
    } else {
      const auto length = parser_->content_length();
      if (length && *length > kSmallBody) {
        keep_alive_ = false;
        return send(error(413, "too_large", "this request's body may be at most " + std::to_string(kSmallBody) + " bytes"));
      }
      parser_->body_limit(kSmallBody);  // a chunked one
    }
    stream_.expires_after(std::chrono::seconds(300));
    http::async_read(stream_, buf_, *parser_, beast::bind_front_handler(&HttpSession::on_read, shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (read_error(ec)) return;
    req_ = parser_->release();
    keep_alive_ = req_.keep_alive();
    if (websocket::is_upgrade(req_)) return upgrade();
    route();
  }

  Response error(int status, const std::string& code, const std::string& reason) {
    return make(status, http_error_body(Error{code, reason}), "application/json");
  }
  Response error(const ServiceError& e) {
    return make(http_status(e.code), http_error_body(e.to_error()), "application/json");
  }

  Response make(int status, std::string body, std::string_view type) {
    Response res{http::status(status), req_.version()};
    res.set(http::field::server, "chameleon");
    res.set(http::field::content_type, type);
    res.set(http::field::cache_control, "no-store");
    res.body() = std::move(body);
    res.prepare_payload();
    return res;
  }

  // Any thread: hands a response back to this session's strand.
  void respond_later(Response res) {
    asio::post(stream_.get_executor(), [self = shared_from_this(), res = std::move(res)]() mutable {
      self->send(std::move(res));
    });
  }

  void send(Response res) {
    res.keep_alive(keep_alive_);
    auto sp = std::make_shared<Response>(std::move(res));
    http::async_write(stream_, *sp, [self = shared_from_this(), sp](beast::error_code ec, std::size_t) {
      if (ec) return fail(ec, "http write");
      if (!self->keep_alive_ || sp->need_eof()) return self->shutdown();
      self->do_read();
    });
  }

  void shutdown() {
    beast::error_code ec;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
  }

  void upgrade() {
    Target t = split_target(req_.target());
    if (!t.ok || t.path != "/ws") return send(error(404, "not_found", "WebSocket endpoint is /ws?doc=ID"));
    if (auto origin = req_.find(http::field::origin); origin != req_.end()) {
      auto host = req_.find(http::field::host);
      const std::string_view h = host == req_.end() ? std::string_view() : host->value();
      if (!srv_.origin_allowed(origin->value(), h)) {
        keep_alive_ = false;
        return send(error(403, "forbidden_origin",
                          "WebSocket upgrade from origin " + std::string(origin->value().substr(0, 200)) +
                              " refused: not this server's origin (start the server with --allow-origin ORIGIN to allow it)"));
      }
    }
    std::string user = t.query.count("user") ? t.query["user"] : "";
    if (!user.empty() && !valid_user_token(user)) user.clear();
    stream_.expires_never();
    auto ws = std::make_shared<WsSession>(stream_.release_socket(), srv_, slot_);
    ws->run(std::move(req_), t.query.count("doc") ? t.query["doc"] : "", std::move(user));
  }

  void route() {
    Target t = split_target(req_.target());
    // PROTOCOL.md §9.1: a path with NUL or %00 is not found; any other malformed target is 400.
    if (!t.ok && t.nul) return send(error(404, "not_found", "no such resource"));
    if (!t.ok) return send(error(400, "bad_request", "malformed request target"));
    const std::string& p = t.path;
    const std::string api = "/api/documents";
    if (p.rfind(api, 0) == 0 && (p.size() == api.size() || p[api.size()] == '/')) return route_api(t);
    if (req_.method() != http::verb::get && req_.method() != http::verb::head)
      return send(error(405, "method_not_allowed", "static files are GET only"));
    return serve_static(p);
  }

  void route_api(Target& t) {
    const std::string api = "/api/documents";
    std::string rest = t.path.substr(api.size());
    Hub& hub = *srv_.hub;
    if (rest.empty() || rest == "/") {
      if (req_.method() != http::verb::post) return send(error(404, "not_found", "documents are not listed"));
      std::string filename = t.query.count("name") ? t.query["name"] : "";
      if (filename.empty()) {
        auto h = req_.find("X-Filename");
        if (h != req_.end()) filename = std::string(h->value());
      }
      filename = fs::path(filename).filename().string();
      if (filename.empty() || filename.size() > 200 || !valid_utf8(filename))
        return send(error(400, "bad_request", "name the file: POST /api/documents?name=FILE.obj (or X-Filename)"));
      std::string title = t.query.count("title") ? t.query["title"] : fs::path(filename).stem().string();
      if (title.size() > 200 || !valid_utf8(title)) title = fs::path(filename).stem().string();
      // ?seams=1: the imported UV layout's seams are boundary edges (PROTOCOL.md §9.1).
      const std::string seams = t.query.count("seams") ? t.query["seams"] : "0";
      if (seams != "0" && seams != "1") return send(error(400, "bad_request", "seams must be 0 or 1"));
      hub.create_document(
          std::move(req_.body()), filename, title, "",
          [self = shared_from_this(), held = std::move(reservation_)](std::variant<DocInfo, ServiceError> r) {
            (void)held;  // the body's bytes count as in flight until the answer is made
            if (auto* e = std::get_if<ServiceError>(&r)) return self->respond_later(self->error(*e));
            self->respond_later(self->make(201, encode(std::get<DocInfo>(r)), "application/json"));
          },
          seams == "1");
      return;
    }
    rest = rest.substr(1);
    const auto slash = rest.find('/');
    const std::string id = rest.substr(0, slash);
    const std::string sub = slash == std::string::npos ? "" : rest.substr(slash + 1);
    if (!valid_doc_id(id)) return send(error(404, "not_found", "no such document"));
    if (sub.empty()) {
      switch (req_.method()) {
        case http::verb::get: {
          std::optional<ServiceError> why;
          auto i = hub.info(id, &why);
          if (!i && why) return send(error(*why));
          if (!i) return send(error(404, "not_found", "no such document"));
          return send(make(200, encode(*i), "application/json"));
        }
        case http::verb::patch: {
          auto body = decode_rename_body(req_.body());
          if (auto* e = std::get_if<DecodeError>(&body))
            return send(make(400, http_error_body(*e), "application/json"));
          std::string name = std::move(std::get<std::string>(body));
          // Answered once the new name is stored (PROTOCOL.md §9.1).
          return hub.rename(id, std::move(name), [self = shared_from_this()](std::variant<DocInfo, ServiceError> r) {
            if (auto* e = std::get_if<ServiceError>(&r)) return self->respond_later(self->error(*e));
            self->respond_later(self->make(200, encode(std::get<DocInfo>(r)), "application/json"));
          });
        }
        case http::verb::delete_: {
          // 204 once the deletion is committed: a document acknowledged deleted never comes back.
          return hub.remove(id, [self = shared_from_this()](std::optional<ServiceError> e) {
            if (e) return self->respond_later(self->error(*e));
            self->respond_later(self->make(204, "", "application/json"));
          });
        }
        default:
          return send(error(405, "method_not_allowed", "GET, PATCH or DELETE"));
      }
    }
    if (sub == "export.glb" || sub == "export.zip" || sub == "atlas") {
      if (req_.method() != http::verb::get) return send(error(405, "method_not_allowed", "GET only"));
      std::optional<ServiceError> why;
      if (!hub.info(id, &why))
        return why ? send(error(*why)) : send(error(404, "not_found", "no such document"));
      const std::string fmt = sub == "export.glb" ? "glb" : sub == "atlas" ? "atlas" : "zip";
      // ?max_size=N: the atlas's side limit (16..16384; seam-safe downscaling past it).
      service::ExportRequest req;
      if (t.query.count("max_size")) {
        const std::string& v = t.query["max_size"];
        char* end = nullptr;
        const long n = std::strtol(v.c_str(), &end, 10);
        if (v.empty() || *end != '\0' || n < 16 || n > 16384)
          return send(error(400, "bad_request", "max_size must be an integer in 16..16384"));
        req.max_size = int(n);
      }
      // ?uv=paintable: every face gets texture area (no zero-area UVs), for other tools.
      if (t.query.count("uv")) {
        if (t.query["uv"] != "paintable" && t.query["uv"] != "compact")
          return send(error(400, "bad_request", "uv must be paintable or compact"));
        req.paintable_uvs = t.query["uv"] == "paintable";
      }
      hub.export_document(id, fmt, [self = shared_from_this(), fmt](std::variant<std::string, ServiceError> r) {
        if (auto* e = std::get_if<ServiceError>(&r)) return self->respond_later(self->error(*e));
        if (fmt == "atlas") return self->respond_later(self->make(200, std::move(std::get<std::string>(r)), "application/json"));
        Response res = self->make(200, std::move(std::get<std::string>(r)),
                                  fmt == "glb" ? "model/gltf-binary" : "application/zip");
        res.set(http::field::content_disposition,
                std::string("attachment; filename=\"model.") + fmt + "\"");
        self->respond_later(std::move(res));
      }, req);
      return;
    }
    return send(error(404, "not_found", "no such resource"));
  }

  void serve_static(const std::string& path) {
    if (srv_.web_root.empty()) return send(error(404, "not_found", "this server has no web client (--web DIR)"));
    if (path.empty() || path[0] != '/' || path.find("..") != std::string::npos ||
        path.find('\\') != std::string::npos || path.find('\0') != std::string::npos)
      return send(error(404, "not_found", "no such file"));
    std::string rel = path.substr(1);
    if (rel.empty() || rel.back() == '/') rel += "index.html";
    std::error_code ec;
    fs::path full = fs::weakly_canonical(srv_.web_root / rel, ec);
    const std::string root = srv_.web_root.string() + "/";
    if (ec || full.string().rfind(root, 0) != 0 || !fs::is_regular_file(full, ec))
      return send(error(404, "not_found", "no such file"));
    std::string body, why;
    if (!read_file(full.string(), body, &why)) return send(error(404, "not_found", "no such file"));
    Response res = make(200, req_.method() == http::verb::head ? std::string() : std::move(body), mime_type(full.string()));
    res.set(http::field::cache_control, "no-cache");
    send(std::move(res));
  }

  beast::tcp_stream stream_;
  Server::Impl& srv_;
  std::shared_ptr<ConnectionSlot> slot_;
  std::shared_ptr<UploadReservation> reservation_;  // the upload being received, if any
  beast::flat_buffer buf_;
  std::optional<http::request_parser<http::string_body>> parser_;
  http::request<http::string_body> req_;
  bool keep_alive_ = true;
};

// ---- Listener and Server ---------------------------------------------------------------------

namespace {
// The host name of a Host header value or of an origin's authority: lower case, without port
// (an IPv6 literal keeps its brackets).
std::string host_name_of(std::string_view authority) {
  std::string a = lower(authority);
  while (!a.empty() && (a.back() == ' ' || a.back() == '\t')) a.pop_back();
  while (!a.empty() && (a.front() == ' ' || a.front() == '\t')) a.erase(a.begin());
  if (!a.empty() && a.front() == '[') {
    const size_t close = a.find(']');
    return close == std::string::npos ? a : a.substr(0, close + 1);
  }
  const size_t colon = a.find(':');
  return colon == std::string::npos ? a : a.substr(0, colon);
}

bool is_loopback_name(const std::string& name) {
  if (name == "localhost" || name == "[::1]") return true;
  beast::error_code ec;
  const auto v4 = asio::ip::make_address_v4(name, ec);
  return !ec && v4.is_loopback();
}
}  // namespace

void Server::Impl::set_origins(const asio::ip::address& addr) {
  any_origin = !options.check_origin;
  for (const std::string& o : options.allowed_origins) {
    if (o == "*") any_origin = true;
    else if (!o.empty()) origins.push_back(normal_origin(o));
  }
  const std::string p = port == 80 ? "" : ":" + std::to_string(port);
  auto host_of = [](const asio::ip::address& a) {
    return a.is_v6() ? "[" + a.to_string() + "]" : a.to_string();
  };
  origins.push_back(normal_origin("http://" + host_of(addr) + p));
  wildcard_bind = addr.is_unspecified();
  loopback_bind = addr.is_loopback();
  for (const std::string& o : origins) {
    const size_t scheme = o.find("://");
    if (scheme != std::string::npos) extra_hosts.push_back(host_name_of(std::string_view(o).substr(scheme + 3)));
  }
  if (addr.is_loopback() || wildcard_bind) {
    origins.push_back("http://127.0.0.1" + p);
    origins.push_back("http://localhost" + p);
    origins.push_back("http://[::1]" + p);
  }
}

bool Server::Impl::host_allowed(std::string_view host_header) const {
  if (!loopback_bind || any_origin) return true;
  const std::string name = host_name_of(host_header);
  if (is_loopback_name(name)) return true;
  return std::find(extra_hosts.begin(), extra_hosts.end(), name) != extra_hosts.end();
}

bool Server::Impl::origin_allowed(std::string_view origin, std::string_view host_header) const {
  if (any_origin) return true;
  const std::string o = normal_origin(origin);
  for (const std::string& a : origins)
    if (o == a) return true;
  if (wildcard_bind && !host_header.empty()) {
    const std::string h = normal_origin(host_header);
    if (o == "http://" + h || o == "https://" + h) return true;
  }
  return false;
}

void Server::Impl::do_accept() {
  acceptor->async_accept(asio::make_strand(ioc), beast::bind_front_handler(&Server::Impl::on_accept, this));
}

void Server::Impl::on_accept(beast::error_code ec, tcp::socket socket) {
  if (ec) {
    if (stopping) return;
    // Out of file descriptors (or another resource): the pending connection stays in the
    // backlog, so accepting again at once fails again at once. Wait, and say so once per spell.
    if (!accept_failing)
      log::warn("accept: %s; pausing new connections until it clears", ec.message().c_str());
    accept_failing = true;
    if (!accept_timer) accept_timer.emplace(acceptor->get_executor());
    accept_timer->expires_after(std::chrono::milliseconds(200));
    accept_timer->async_wait([this](beast::error_code tec) {
      if (!tec && !stopping) do_accept();
    });
    return;
  }
  if (accept_failing) {
    log::info("accepting connections again");
    accept_failing = false;
  }
  beast::error_code e2;
  socket.set_option(tcp::no_delay(true), e2);  // deltas are ~20 KB: Nagle + delayed ACK adds 40 ms
  if (options.socket_send_buffer > 0) socket.set_option(asio::socket_base::send_buffer_size(options.socket_send_buffer), e2);
  const bool over = connections.fetch_add(1) >= options.hub.limits.max_connections;
  auto session = std::make_shared<HttpSession>(std::move(socket), *this, std::make_shared<ConnectionSlot>(connections));
  if (over) session->refuse_busy();
  else session->run();
  if (!stopping) do_accept();
}

void Server::Impl::register_session(const std::shared_ptr<WsSession>& s) {
  std::lock_guard<std::mutex> lk(sessions_mu);
  sessions.erase(std::remove_if(sessions.begin(), sessions.end(), [](auto& w) { return w.expired(); }), sessions.end());
  sessions.push_back(s);
}

void Server::Impl::stop() {
  if (stopping.exchange(true)) return;
  asio::post(ioc, [this] {
    beast::error_code ec;
    if (acceptor) acceptor->close(ec);
    if (accept_timer) accept_timer->cancel();
    if (signals) signals->cancel(ec);
    std::vector<std::shared_ptr<WsSession>> live;
    {
      std::lock_guard<std::mutex> lk(sessions_mu);
      for (auto& w : sessions)
        if (auto s = w.lock()) live.push_back(std::move(s));
    }
    for (auto& s : live) s->close(close_value(CloseCode::going_away), close_reason(CloseCode::going_away));
    // Give the close handshakes a moment, then stop whatever is left.
    auto t = std::make_shared<asio::steady_timer>(ioc, std::chrono::milliseconds(300));
    t->async_wait([this, t](beast::error_code) { ioc.stop(); });
  });
}

Server::Server() = default;

Server::~Server() {
  stop();
  wait();
  impl_->hub.reset();  // joins the GL thread and the workers
}

std::unique_ptr<Server> Server::create(ServerOptions options, std::string* error) {
  std::unique_ptr<Server> s(new Server());
  s->impl_ = std::make_unique<Impl>(options.io_threads);
  Impl& impl = *s->impl_;
  impl.options = std::move(options);
  if (!impl.options.web_root.empty()) {
    std::error_code ec;
    impl.web_root = fs::canonical(impl.options.web_root, ec);
    if (ec) {
      if (error) *error = "--web " + impl.options.web_root + ": " + ec.message();
      return nullptr;
    }
  }
  std::string why;
  impl.hub = Hub::create(impl.options.hub, impl.options.renderer, &why);
  if (!impl.hub) {
    if (error) *error = why;
    return nullptr;
  }
  if (!impl.options.sample_path.empty()) {
    auto r = impl.hub->create_document_from_file(impl.options.sample_path, "sample");
    if (auto* e = std::get_if<ServiceError>(&r)) {
      if (error) *error = "--sample " + impl.options.sample_path + ": " + e->reason;
      return nullptr;
    }
  }
  beast::error_code ec;
  auto addr = asio::ip::make_address(impl.options.host, ec);
  if (ec) {
    if (error) *error = "--host " + impl.options.host + ": " + ec.message();
    return nullptr;
  }
  tcp::endpoint ep(addr, impl.options.port);
  impl.acceptor.emplace(asio::make_strand(impl.ioc));
  impl.acceptor->open(ep.protocol(), ec);
  if (!ec) impl.acceptor->set_option(asio::socket_base::reuse_address(true), ec);
  if (!ec) impl.acceptor->bind(ep, ec);
  if (!ec) impl.acceptor->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) {
    if (error) *error = "cannot listen on " + impl.options.host + ":" + std::to_string(impl.options.port) + ": " + ec.message();
    return nullptr;
  }
  impl.port = impl.acceptor->local_endpoint().port();
  impl.set_origins(addr);
  if (impl.options.handle_signals) {
    impl.signals.emplace(impl.ioc, SIGINT, SIGTERM);
    impl.signals->async_wait([&impl](beast::error_code sig_ec, int) {
      if (!sig_ec) impl.stop();
    });
  }
  return s;
}

uint16_t Server::port() const { return impl_->port; }
service::Hub& Server::hub() { return *impl_->hub; }

void Server::start() {
  Impl& impl = *impl_;
  impl.do_accept();
  const int n = std::max(1, impl.options.io_threads);
  for (int i = 0; i < n; ++i) impl.threads.emplace_back([&impl] { impl.ioc.run(); });
}

void Server::wait() {
  for (auto& t : impl_->threads)
    if (t.joinable()) t.join();
  impl_->threads.clear();
}

void Server::stop() { impl_->stop(); }

}  // namespace chameleon::net
