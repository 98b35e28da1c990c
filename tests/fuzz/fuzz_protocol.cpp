// libFuzzer harness: protocol decoding (protocol/ops_json.h, and the whole client message as the
// server decodes it: protocol/session.h).
// The input is one WebSocket text message. Every decoder must be total (no throw, no crash); a
// successfully decoded operation / pick must survive encode -> decode unchanged in kind, and every
// error must encode to an error reply the server can send.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

#include "ops_json.h"
#include "session.h"

using namespace chameleon;
using namespace chameleon::protocol;
using json = nlohmann::json;

namespace {

[[noreturn]] void die(const char* what, const std::string& detail) {
  std::fprintf(stderr, "fuzz_protocol: %s: %s\n", what, detail.c_str());
  std::abort();
}

// As the server writes replies: invalid UTF-8 is replaced, never thrown.
std::string dump(const json& j) { return dump_json(j); }

void check_error(const DecodeError& e) {
  if (e.code.empty()) die("empty error code", e.reason);
  if (e.reason.empty()) die("empty error reason", e.code);
  (void)encode(ErrorMessage{"id-1", e});
}

void check_operation(const json& j) {
  auto r = decode_operation(j);
  if (auto* e = std::get_if<DecodeError>(&r)) return check_error(*e);
  const Operation& op = std::get<Operation>(r);
  const json back = encode_operation(op);
  (void)dump(back);
  auto again = decode_operation(back);
  if (auto* e = std::get_if<DecodeError>(&again))
    die("re-encoded operation rejected", e->code + ": " + e->reason + " in " + dump(back));
  if (std::get<Operation>(again).index() != op.index()) die("operation changed kind", dump(back));
}

void check_pick(const json& j) {
  auto r = decode_pick(j);
  if (auto* e = std::get_if<DecodeError>(&r)) return check_error(*e);
  const json back = encode_pick(std::get<PickQuery>(r));
  auto again = decode_pick(back);
  if (auto* e = std::get_if<DecodeError>(&again))
    die("re-encoded pick rejected", e->code + ": " + e->reason + " in " + dump(back));
}

void check_camera(const json& j) {
  auto r = decode_camera(j);
  if (auto* e = std::get_if<DecodeError>(&r)) return check_error(*e);
  const Camera& c = std::get<Camera>(r);
  if (c.width <= 0 || c.height <= 0 || c.width > kMaxViewport || c.height > kMaxViewport)
    die("decoded camera has a bad viewport", dump(j));
  auto again = decode_camera(encode_camera(c));
  if (auto* e = std::get_if<DecodeError>(&again))
    die("re-encoded camera rejected", e->code + ": " + e->reason);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);

  // The server's decoder of one client message: total, and every refusal an error it can send.
  {
    DecodedMessage m = decode_client_message(text, kMaxStrokePoints);
    if (auto* e = std::get_if<DecodeError>(&m.body)) {
      check_error(*e);
      (void)encode(ErrorMessage{m.id, *e});
    } else if (auto* pr = std::get_if<PresenceMessage>(&std::get<ClientMessage>(m.body))) {
      (void)encode(PeerPresenceMessage{1, 1, &pr->state});
    }
  }
  // The string_view entry points parse on their own.
  if (auto r = decode_operation(text); auto* e = std::get_if<DecodeError>(&r)) check_error(*e);
  if (auto r = decode_pick(text); auto* e = std::get_if<DecodeError>(&r)) check_error(*e);
  (void)color_from_hex(text);

  auto parsed = parse_json(text);
  if (auto* e = std::get_if<DecodeError>(&parsed)) {
    check_error(*e);
    return 0;
  }
  const json& j = std::get<json>(parsed);
  (void)dump(j);
  // As the server does: the envelope {"type":"op","op":{…}} and {"type":"pick",…}; plus the bare
  // shapes and any "camera" member on its own.
  check_operation(j);
  check_pick(j);
  check_camera(j);
  if (j.is_object()) {
    if (auto it = j.find("op"); it != j.end()) check_operation(*it);
    if (auto it = j.find("camera"); it != j.end()) check_camera(*it);
    if (auto it = j.find("color"); it != j.end() && it->is_string())
      if (auto c = color_from_hex(it->get_ref<const std::string&>())) {
        const std::string hex = color_to_hex(*c);
        auto c2 = color_from_hex(hex);
        if (!c2 || c2->r != c->r || c2->g != c->g || c2->b != c->b) die("colour round trip", hex);
      }
  }
  return 0;
}
