#include "ws_client.h"

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

namespace chameleon::net {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;

struct WsClient::Impl {
  asio::io_context ioc;
  websocket::stream<tcp::socket> ws{ioc};
  beast::flat_buffer buf;
  uint16_t close_code = 0;
  bool pending = false, done = false;
  beast::error_code result;
};

WsClient::WsClient() : impl_(std::make_unique<Impl>()) {}
WsClient::~WsClient() { close(); }

std::unique_ptr<WsClient> WsClient::connect(const std::string& host, uint16_t port, const std::string& target,
                                            std::string* error, int recv_buffer) {
  std::unique_ptr<WsClient> c(new WsClient());
  beast::error_code ec;
  auto& sock = c->impl_->ws.next_layer();
  const auto addr = asio::ip::make_address(host, ec);
  if (!ec) sock.open(addr.is_v6() ? tcp::v6() : tcp::v4(), ec);
  if (!ec && recv_buffer > 0) sock.set_option(asio::socket_base::receive_buffer_size(recv_buffer), ec);
  if (!ec) sock.connect(tcp::endpoint(addr, port), ec);
  if (!ec) sock.set_option(tcp::no_delay(true), ec);
  if (!ec) {
    c->impl_->ws.read_message_max(0);
    c->impl_->ws.handshake(host + ":" + std::to_string(port), target, ec);
  }
  if (ec) {
    if (error) *error = ec.message();
    return nullptr;
  }
  return c;
}

bool WsClient::send_text(std::string_view text, std::string* error) {
  beast::error_code ec;
  impl_->ws.text(true);
  impl_->ws.write(asio::buffer(text.data(), text.size()), ec);
  if (ec && error) *error = ec.message();
  return !ec;
}

bool WsClient::send_binary(std::string_view bytes, std::string* error) {
  beast::error_code ec;
  impl_->ws.binary(true);
  impl_->ws.write(asio::buffer(bytes.data(), bytes.size()), ec);
  if (ec && error) *error = ec.message();
  return !ec;
}

std::optional<WsClient::Message> WsClient::read(std::chrono::milliseconds timeout, std::string* error) {
  Impl& m = *impl_;
  if (!m.pending) {
    m.buf.consume(m.buf.size());
    m.pending = true;
    m.done = false;
    m.ws.async_read(m.buf, [&m](beast::error_code ec, std::size_t) {
      m.done = true;
      m.result = ec;
    });
  }
  m.ioc.restart();
  m.ioc.run_for(timeout);
  if (!m.done) {
    if (error) *error = "timed out";
    return std::nullopt;  // the read stays pending: the next call goes on with it
  }
  m.pending = false;
  if (m.result) {
    if (m.result == websocket::error::closed) m.close_code = uint16_t(m.ws.reason().code);
    if (error) *error = m.result.message();
    return std::nullopt;
  }
  Message msg;
  msg.binary = m.ws.got_binary();
  msg.data = beast::buffers_to_string(m.buf.data());
  return msg;
}

uint16_t WsClient::close_code() const { return impl_->close_code; }

void WsClient::close() {
  beast::error_code ec;
  if (impl_->ws.is_open()) {
    impl_->ws.next_layer().shutdown(tcp::socket::shutdown_both, ec);
  }
  impl_->ws.next_layer().close(ec);
}

std::optional<HttpResult> http_request(const std::string& host, uint16_t port, const std::string& method,
                                       const std::string& target, std::string body,
                                       const std::map<std::string, std::string>& headers, std::string* error) {
  asio::io_context ioc;
  tcp::socket sock(ioc);
  beast::error_code ec;
  const auto addr = asio::ip::make_address(host, ec);
  if (!ec) sock.connect(tcp::endpoint(addr, port), ec);
  if (!ec) sock.set_option(tcp::no_delay(true), ec);
  if (ec) {
    if (error) *error = ec.message();
    return std::nullopt;
  }
  http::request<http::string_body> req{http::string_to_verb(method), target, 11};
  req.set(http::field::host, host + ":" + std::to_string(port));
  for (auto& [k, v] : headers) req.set(k, v);
  req.body() = std::move(body);
  req.prepare_payload();
  http::write(sock, req, ec);
  beast::error_code write_ec = ec;  // a server may answer (413) before the body is all sent: read on
  ec = {};
  beast::flat_buffer buf;
  http::response_parser<http::string_body> parser;
  parser.body_limit(1u << 30);
  http::read(sock, buf, parser, ec);
  if (ec) {
    if (error) *error = write_ec ? write_ec.message() : ec.message();
    return std::nullopt;
  }
  auto res = parser.release();
  HttpResult out;
  out.status = int(res.result_int());
  out.body = std::move(res.body());
  for (const auto& f : res) {
    std::string name(f.name_string());
    for (char& c : name) c = char(std::tolower(static_cast<unsigned char>(c)));
    out.headers[name] = std::string(f.value());
  }
  sock.shutdown(tcp::socket::shutdown_both, ec);
  return out;
}

}  // namespace chameleon::net
