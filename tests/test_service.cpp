// The service without a socket: the ordered outbox alone with fake peers, and a whole session
// (join, snapshot, operations from three peers, undo, delete) driven through the Hub directly.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <mutex>
#include <random>
#include <thread>

#include <nlohmann/json.hpp>

#include "hub.h"
#include "log.h"
#include "pg_server.h"
#include "store.h"
#include "outbox.h"
#include "test_support.h"
#include "wire.h"

using namespace chameleon;
using namespace chameleon::service;
using namespace chameleon::test;
using nlohmann::json;

namespace {

// A connection that records what the service sends it.
class FakePeer : public Peer {
 public:
  void send(FramePtr f) override {
    std::lock_guard<std::mutex> lk(mu_);
    frames_.push_back(std::move(f));
  }
  void close(uint16_t code, std::string reason) override {
    std::lock_guard<std::mutex> lk(mu_);
    close_code_ = code;
  }
  std::vector<FramePtr> frames() const {
    std::lock_guard<std::mutex> lk(mu_);
    return frames_;
  }
  // The text messages received, parsed.
  std::vector<json> texts() const {
    std::vector<json> out;
    for (const FramePtr& f : frames())
      if (!f->binary) out.push_back(json::parse(f->bytes));
    return out;
  }
  std::vector<json> of_type(const std::string& type) const {
    std::vector<json> out;
    for (json& j : texts())
      if (j.value("type", "") == type) out.push_back(std::move(j));
    return out;
  }
  // The boundary masks of the latest EDGES message (PROTOCOL.md §9.3), empty if none came.
  std::vector<uint8_t> last_edges() const {
    std::vector<uint8_t> out;
    for (const FramePtr& f : frames())
      if (f->binary)
        if (auto h = protocol::parse_header(f->bytes); h && h->kind == protocol::Kind::Edges)
          if (auto e = protocol::decode_edges(f->bytes)) out = std::move(*e);
    return out;
  }
  size_t binary_count(protocol::Kind k) const {
    size_t n = 0;
    for (const FramePtr& f : frames())
      if (f->binary) {
        auto h = protocol::parse_header(f->bytes);
        n += h && h->kind == k;
      }
    return n;
  }
  uint16_t close_code() const {
    std::lock_guard<std::mutex> lk(mu_);
    return close_code_;
  }

 private:
  mutable std::mutex mu_;
  std::vector<FramePtr> frames_;
  uint16_t close_code_ = 0;
};

std::shared_ptr<Slot> slot_with(std::vector<Out> outs, int pending) {
  auto s = std::make_shared<Slot>();
  s->outs = std::move(outs);
  s->pending.store(pending);
  return s;
}

FramePtr text(const std::string& s) { return protocol::text_frame(json{{"type", "t"}, {"n", s}}.dump()); }

std::vector<std::string> numbers(const FakePeer& p) {
  std::vector<std::string> out;
  for (const json& j : p.of_type("t")) out.push_back(j["n"]);
  return out;
}

}  // namespace

TEST(Outbox, SlotsGoOutInOrderWhateverOrderTheyComplete) {
  Outbox box;
  auto a = std::make_shared<FakePeer>(), b = std::make_shared<FakePeer>();
  const uint32_t ca = box.add_client(a, 1), cb = box.add_client(b, 2);
  // Before its Subscribe a client gets only what is addressed to it.
  box.push(slot_with({{Out::All, 0, text("early")}, {Out::One, ca, text("a only")}}, 0));
  box.push(slot_with({{Out::Subscribe, ca}, {Out::Subscribe, cb}}, 0));
  auto s1 = slot_with({{Out::All, 0, text("1")}}, 1);
  auto s2 = slot_with({{Out::All, 0, text("2")}}, 0);
  auto s3 = slot_with({{Out::One, cb, text("3")}}, 2);
  box.push(s1), box.push(s2), box.push(s3);
  EXPECT_EQ(numbers(*a), (std::vector<std::string>{"a only"}));  // 1 is not complete: nothing after it
  box.settle(*s3), box.settle(*s3);
  EXPECT_EQ(numbers(*b), (std::vector<std::string>{}));
  box.settle(*s1);
  EXPECT_EQ(numbers(*a), (std::vector<std::string>{"a only", "1", "2"}));
  EXPECT_EQ(numbers(*b), (std::vector<std::string>{"1", "2", "3"}));
  box.wait_idle();
}

TEST(Outbox, ManyThreadsCompletingSlotsKeepTheOrder) {
  Outbox box;
  std::vector<std::shared_ptr<FakePeer>> peers;
  std::vector<Out> subscribe;
  for (int i = 0; i < 3; ++i) {
    peers.push_back(std::make_shared<FakePeer>());
    subscribe.push_back({Out::Subscribe, box.add_client(peers.back(), uint32_t(i + 1))});
  }
  box.push(slot_with(subscribe, 0));
  constexpr int kSlots = 400;
  std::vector<std::shared_ptr<Slot>> slots;
  for (int i = 0; i < kSlots; ++i) {
    slots.push_back(slot_with({{Out::All, 0, text(std::to_string(i))}}, 1));
    box.push(slots.back());
  }
  // Settled in a random order from four threads at once.
  std::vector<int> order(kSlots);
  for (int i = 0; i < kSlots; ++i) order[size_t(i)] = i;
  std::shuffle(order.begin(), order.end(), std::mt19937(7));
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (size_t k = size_t(t); k < order.size(); k += 4) box.settle(*slots[size_t(order[k])]);
    });
  for (auto& th : threads) th.join();
  box.wait_idle();
  std::vector<std::string> want;
  for (int i = 0; i < kSlots; ++i) want.push_back(std::to_string(i));
  for (auto& p : peers) EXPECT_EQ(numbers(*p), want);
}

// The server's log lines (server/base/log.h): one format, and nothing below the level set.
namespace {
std::vector<std::string> g_logged;
void keep_line(std::string_view line) { g_logged.emplace_back(line); }
}  // namespace

TEST(Log, OneLineFormatAndLevelFilter) {
  using namespace std::chrono;
  const sys_time<milliseconds> t = sys_days{year{2026} / 12 / 22} + hours(2) + minutes(40) + milliseconds(123);
  EXPECT_EQ(log::format_line(t, log::Level::info, "abc123", "message"),
            "2026-12-22T02:40:00.123Z info  doc=abc123 message\n");
  EXPECT_EQ(log::format_line(t, log::Level::error, "", "store: disk full"), "2026-12-22T02:40:00.123Z error store: disk full\n");
  EXPECT_EQ(log::format_line(t, log::Level::debug, "", "x"), "2026-12-22T02:40:00.123Z debug x\n");
  EXPECT_EQ(log::format_line(t, log::Level::warn, "", "a\nb\n"), "2026-12-22T02:40:00.123Z warn  a b\n");
  EXPECT_EQ(log::parse_level("warn"), log::Level::warn);
  EXPECT_FALSE(log::parse_level("verbose").has_value());

  g_logged.clear();
  log::set_sink(&keep_line);
  log::set_level(log::Level::warn);
  log::info("not %s", "shown");
  log::debug(log::Doc{"d"}, "not shown");
  log::warn(log::Doc{"d1"}, "queue over %d bytes", 64);
  log::error("store: %s", "gone");
  log::set_level(log::Level::debug);
  log::debug("now %d", 1);
  log::set_level(log::Level::info);
  log::set_sink(nullptr);
  ASSERT_EQ(g_logged.size(), 3u);
  EXPECT_NE(g_logged[0].find("Z warn  doc=d1 queue over 64 bytes\n"), std::string::npos) << g_logged[0];
  EXPECT_EQ(g_logged[0].size(), std::string("2026-12-22T02:40:00.123Z warn  doc=d1 queue over 64 bytes\n").size());
  EXPECT_NE(g_logged[1].find("Z error store: gone\n"), std::string::npos) << g_logged[1];
  EXPECT_NE(g_logged[2].find("Z debug now 1\n"), std::string::npos) << g_logged[2];
}

TEST(Outbox, PresenceReachesTheOthersAndALateSubscriber) {
  Outbox box;
  auto a = std::make_shared<FakePeer>(), b = std::make_shared<FakePeer>();
  const uint32_t ca = box.add_client(a, 1);
  box.push(slot_with({{Out::Subscribe, ca}}, 0));
  protocol::PresenceState st;
  st.cursor.emplace(std::array<double, 3>{1, 2, 3});
  box.presence(ca, st);
  const uint32_t cb = box.add_client(b, 2);
  EXPECT_TRUE(b->of_type("presence").empty());  // not subscribed yet
  box.push(slot_with({{Out::Subscribe, cb}}, 0));
  auto seen = b->of_type("presence");
  ASSERT_EQ(seen.size(), 1u);  // a's state, on subscribing
  EXPECT_EQ(seen[0]["client"], ca);
  EXPECT_EQ(seen[0]["cursor"], json::array({1, 2, 3}));
  box.remove_client(ca);
  ASSERT_EQ(b->of_type("leave").size(), 1u);
  EXPECT_EQ(box.client_count(), 1u);
}

// Three painters on one document through the Hub, with no socket: each gets the snapshot, then
// every operation's delta in document order, its own acks, an undo, and the deletion.
TEST(Service, AWholeSessionWithoutASocket) {
  std::string err;
  auto hub = Hub::create(HubOptions{}, EglRenderer::factory(), &err);
  ASSERT_TRUE(hub) << err;
  auto made = hub->create_document_from_file(mesh_path("spot/spot_triangulated.obj"));
  ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
  const std::string id = std::get<DocInfo>(made).id;
  std::vector<std::shared_ptr<FakePeer>> peers;
  std::vector<std::shared_ptr<Channel>> chans;
  for (int i = 0; i < 3; ++i) {
    peers.push_back(std::make_shared<FakePeer>());
    chans.push_back(hub->join(id, "user-" + std::to_string(i), peers.back()));
    ASSERT_TRUE(chans.back());
  }
  EXPECT_FALSE(hub->join("no-such-document", "", std::make_shared<FakePeer>()));
  hub->drain();
  for (auto& p : peers) {
    ASSERT_EQ(p->of_type("welcome").size(), 1u);
    EXPECT_EQ(p->of_type("welcome")[0]["v"], protocol::kSessionVersion);
    EXPECT_EQ(p->binary_count(protocol::Kind::Mesh), 1u);
    EXPECT_EQ(p->binary_count(protocol::Kind::Faces), 1u);
    EXPECT_EQ(p->binary_count(protocol::Kind::Edges), 1u);
    EXPECT_EQ(p->last_edges().size(), p->of_type("welcome")[0]["faces"].get<size_t>()) << "a mask per face";
    EXPECT_EQ(p->of_type("snapshot").size(), 1u);
  }
  const Camera cam = look_at_camera({0, 0.3f, 3.0f}, {0, 0.3f, 0}, {0, 1, 0}, 35.0f, 640, 480, 0.1f, 100.0f);
  chans[0]->op(1, stroke(cam, line_points({260, 200}, {380, 260}, 12), 8, kRed));
  chans[1]->op(2, FillOp{cam, {320, 240}, Rgba8{20, 200, 40, 255}, false, 0, -1, {}});
  chans[2]->op(3, stroke(cam, line_points({280, 300}, {360, 180}, 12), 5, kBlue));
  hub->drain();
  chans[0]->op(4, UndoOp{});
  hub->drain();
  for (size_t i = 0; i < peers.size(); ++i) {
    auto deltas = peers[i]->of_type("delta");
    ASSERT_EQ(deltas.size(), 4u) << i;
    for (size_t k = 0; k < deltas.size(); ++k) EXPECT_EQ(deltas[k]["seq"], k + 1) << i;
    EXPECT_EQ(deltas[0]["op"], "stroke");
    EXPECT_EQ(deltas[1]["op"], "fill");
    EXPECT_EQ(deltas[3]["op"], "undo");
    EXPECT_EQ(deltas[3]["target_seq"], 1);
    EXPECT_EQ(deltas[3]["user"], deltas[0]["user"]);
    EXPECT_EQ(peers[i]->binary_count(protocol::Kind::Faces), 5u);  // the snapshot's, one per delta
    // Each painter's acks, for its own operations only.
    const auto acks = peers[i]->of_type("ack");
    ASSERT_EQ(acks.size(), i == 0 ? 2u : 1u);
    EXPECT_EQ(acks[0]["id"], i + 1);
  }
  // A marked edge: every client gets the masks again, with that edge cut on both its faces.
  {
    const Mesh mesh = std::get<Mesh>(load_mesh_file(mesh_path("spot/spot_triangulated.obj")));
    const auto before = peers[1]->last_edges();
    ASSERT_FALSE(before.empty());
    uint32_t f = 0;
    while (f < before.size() && before[f] != 0) ++f;  // a face with no boundary edge yet
    ASSERT_LT(f, before.size());
    chans[0]->op(5, BoundaryOp{{{mesh.faces[f][0], mesh.faces[f][1]}}, true});
    hub->drain();
    const auto after = peers[1]->last_edges();
    ASSERT_EQ(after.size(), before.size());
    EXPECT_EQ(after[f], 1u | 8u) << "edge 0 of face " << f << " is a boundary now, marked by a user";
    size_t changed = 0;
    for (size_t i = 0; i < after.size(); ++i) changed += after[i] != before[i];
    EXPECT_EQ(changed, 2u) << "the face and its neighbour across the edge";
    chans[0]->op(6, UndoOp{});
    hub->drain();
    EXPECT_EQ(peers[1]->last_edges(), before) << "the undo clears it again";
  }
  // A late joiner's snapshot is the state after all of it.
  auto late = std::make_shared<FakePeer>();
  auto late_chan = hub->join(id, "", late);
  chans[1]->hash("h");
  late_chan->hash("h");
  hub->drain();
  ASSERT_EQ(late->of_type("hash").size(), 1u);
  EXPECT_EQ(late->of_type("hash")[0]["hash"], peers[1]->of_type("hash")[0]["hash"]);
  EXPECT_EQ(late->of_type("welcome")[0]["seq"], 6);
  // Deletion: everyone is told, then closed with 4410; the document is gone.
  EXPECT_FALSE(hub->remove(id).has_value());
  hub->drain();
  for (auto& p : {peers[0], peers[1], peers[2], late}) {
    EXPECT_EQ(p->of_type("closed").size(), 1u);
    EXPECT_EQ(p->close_code(), 4410);
  }
  EXPECT_FALSE(hub->info(id).has_value());
  ASSERT_TRUE(hub->remove(id).has_value());
  EXPECT_EQ(hub->remove(id)->code, ErrorCode::not_found);
  chans.clear();
  late_chan.reset();
}

// The pieces of one drag (one gesture id) are one stroke for everyone: their deltas name the
// gesture, one undo takes them all, and the sender leaving ends the gesture (the same id from a
// new connection is a new gesture).
TEST(Service, GesturesAreOneStrokeAndEndWithTheirSender) {
  std::string err;
  auto hub = Hub::create(HubOptions{}, EglRenderer::factory(), &err);
  ASSERT_TRUE(hub) << err;
  auto made = hub->create_document_from_file(mesh_path("bunny-npm-lowres.obj"));
  ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
  const std::string id = std::get<DocInfo>(made).id;
  auto a = std::make_shared<FakePeer>(), watcher = std::make_shared<FakePeer>();
  auto ca = hub->join(id, "painter", a);
  auto cw = hub->join(id, "", watcher);
  const Camera cam = look_at_camera({0, 0.1f, 0.4f}, {0, 0.1f, 0}, {0, 1, 0}, 35.0f, 640, 480, 0.01f, 10.0f);
  auto piece = [&](glm::vec2 p, glm::vec2 q, bool end) {
    StrokeOp op = stroke(cam, line_points(p, q, 8), 6, kRed);
    op.gesture = 1;
    op.gesture_end = end;
    return op;
  };
  ca->op(1, piece({250, 240}, {300, 250}, false));
  ca->op(2, piece({300, 250}, {350, 240}, false));
  hub->drain();
  ca.reset();  // the sender leaves mid-gesture
  hub->drain();
  auto ca2 = hub->join(id, "painter", a);  // the same user again, a new connection
  ca2->op(3, piece({350, 240}, {390, 250}, true));
  ca2->op(4, UndoOp{});
  hub->drain();
  auto deltas = watcher->of_type("delta");
  ASSERT_EQ(deltas.size(), 4u);
  EXPECT_EQ(deltas[0]["gesture"], deltas[0]["seq"]);
  EXPECT_EQ(deltas[1]["gesture"], deltas[0]["seq"]);
  EXPECT_EQ(deltas[2]["gesture"], deltas[2]["seq"]) << "a new connection's gesture is a new one";
  EXPECT_EQ(deltas[3]["op"], "undo");
  EXPECT_FALSE(deltas[3].contains("targets")) << "the undo takes the last gesture only (one piece)";
  EXPECT_EQ(deltas[3]["target_seq"], deltas[2]["seq"]);
  ca2->op(5, UndoOp{});
  hub->drain();
  deltas = watcher->of_type("delta");
  ASSERT_EQ(deltas.size(), 5u);
  EXPECT_EQ(deltas[4]["targets"], json::array({deltas[1]["seq"], deltas[0]["seq"]}));
}

// A service on a shared store (PostgreSQL at `uri`, objects in `blobs`), named as a server.
static HubOptions shared_options(const std::string& uri, const TempDir& blobs, const char* name, int lease_ms = 1000) {
  HubOptions o;
  o.data_dir = uri;
  o.blobs = blobs.str();
  o.server_name = name;
  o.lease_check_ms = lease_ms;
  return o;
}

// Two services on one shared store (PROTOCOL.md §9.10), as two servers behind a router: a join
// on the second takes the document over; the first learns it from its lease check and closes its
// client with "moved" (4307). Taken back, the second learns it from its next append, which the
// store fences: that operation is neither acknowledged nor stored.
TEST(Service, ADocumentTakenOverByAnotherServerMovesItsClients) {
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string uri = pg.fresh_database("service");
  ASSERT_FALSE(uri.empty()) << pg.error();
  TempDir blobs("chameleon-blobs-");
  std::string err;
  auto a = Hub::create(shared_options(uri, blobs, "a", 100), EglRenderer::factory(), &err);
  ASSERT_TRUE(a) << err;
  auto b = Hub::create(shared_options(uri, blobs, "b", 600000), EglRenderer::factory(), &err);  // b checks no lease here
  ASSERT_TRUE(b) << err;
  auto made = a->create_document_from_file(mesh_path("spot/spot_triangulated.obj"));
  ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
  const std::string id = std::get<DocInfo>(made).id;
  const Camera cam = look_at_camera({0, 0.3f, 3.0f}, {0, 0.3f, 0}, {0, 1, 0}, 35.0f, 640, 480, 0.1f, 100.0f);
  auto wait_close = [](const FakePeer& p) {
    for (int i = 0; i < 500 && !p.close_code(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    return p.close_code();
  };

  auto pa = std::make_shared<FakePeer>();
  auto ca = a->join(id, "alice", pa);
  ASSERT_TRUE(ca);
  ca->op(1, stroke(cam, line_points({260, 200}, {380, 260}, 12), 8, kRed));
  a->drain();
  ASSERT_EQ(pa->of_type("ack").size(), 1u);
  EXPECT_EQ(pa->of_type("welcome")[0].value("server", ""), "a");

  // b is asked for the document: it takes it over and has the committed state.
  auto pb = std::make_shared<FakePeer>();
  auto cb = b->join(id, "bob", pb);
  ASSERT_TRUE(cb);
  b->drain();
  ASSERT_EQ(pb->of_type("welcome").size(), 1u);
  EXPECT_EQ(pb->of_type("welcome")[0]["seq"], 1);
  EXPECT_EQ(pb->of_type("welcome")[0].value("server", ""), "b");
  // a's lease check sees the new epoch: its client is told and closed.
  EXPECT_EQ(wait_close(*pa), 4307);
  ASSERT_FALSE(pa->of_type("closed").empty());
  EXPECT_EQ(pa->of_type("closed").back()["reason"], "moved");

  // a takes it back (a client of it arrives there); b does not check its lease, so it learns it
  // from its next append: fenced, not acknowledged, not stored.
  auto pa2 = std::make_shared<FakePeer>();
  auto ca2 = a->join(id, "alice", pa2);
  ASSERT_TRUE(ca2);
  a->drain();
  cb->op(7, stroke(cam, line_points({270, 300}, {370, 200}, 12), 6, kBlue));
  EXPECT_EQ(wait_close(*pb), 4307);
  EXPECT_TRUE(pb->of_type("ack").empty()) << "a fenced operation is never acknowledged";
  EXPECT_TRUE(pb->of_type("delta").empty());
  ca2->op(2, stroke(cam, line_points({280, 300}, {360, 180}, 12), 5, kGreen));
  ca2->hash(3);
  a->drain();
  ASSERT_EQ(pa2->of_type("ack").size(), 1u);
  EXPECT_EQ(pa2->of_type("ack")[0]["seq"], 2) << "seq 2 is a's, b's fenced operation left no gap";
  ASSERT_EQ(pa2->of_type("hash").size(), 1u);
  // What PostgreSQL holds replays to the hash a's client was given.
  store::StoreOptions so;
  so.blobs = blobs.str();
  auto st = store::Store::open(uri, so, &err);
  ASSERT_TRUE(st) << err;
  auto sd = st->load(id, &err);
  ASSERT_TRUE(sd) << err;
  ASSERT_EQ(sd->deltas.size(), 2u);
  auto doc = store::restore_document(*sd, renderer());
  ASSERT_TRUE(std::holds_alternative<std::unique_ptr<Document>>(doc));
  EXPECT_EQ(pa2->of_type("hash")[0]["hash"], protocol::hash_hex(std::get<std::unique_ptr<Document>>(doc)->state_hash()));
}

// A shared store that cannot answer is no "unknown document": the join says the store is
// unavailable (the server closes with 1013, try again), and once PostgreSQL is back it works.
TEST(Service, AJoinWhilePostgresIsDownIsUnavailableNotUnknown) {
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string uri = pg.fresh_database("down");
  ASSERT_FALSE(uri.empty()) << pg.error();
  TempDir blobs("chameleon-blobs-");
  std::string err;
  auto a = Hub::create(shared_options(uri, blobs, "a"), EglRenderer::factory(), &err);
  ASSERT_TRUE(a) << err;
  auto b = Hub::create(shared_options(uri, blobs, "b"), EglRenderer::factory(), &err);
  ASSERT_TRUE(b) << err;
  auto made = a->create_document_from_file(mesh_path("spot/spot_triangulated.obj"));
  ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
  const std::string id = std::get<DocInfo>(made).id;
  std::optional<ServiceError> unavailable;
  EXPECT_FALSE(b->join("0123456789abcdef0123456789abcdef", "", std::make_shared<FakePeer>(), &unavailable));
  EXPECT_FALSE(unavailable) << "a document that is not in the store is unknown";

  ASSERT_TRUE(pg.stop());
  EXPECT_FALSE(b->join(id, "bob", std::make_shared<FakePeer>(), &unavailable));
  ASSERT_TRUE(unavailable);
  EXPECT_EQ(unavailable->code, ErrorCode::unavailable);
  ASSERT_TRUE(pg.start());
  auto peer = std::make_shared<FakePeer>();
  auto ch = b->join(id, "bob", peer, &unavailable);
  ASSERT_TRUE(ch);
  EXPECT_FALSE(unavailable);
  b->drain();
  ASSERT_EQ(peer->of_type("welcome").size(), 1u);
  EXPECT_EQ(peer->of_type("welcome")[0].value("server", ""), "b");
}

// Memory (PROTOCOL.md §9.8): stored documents load when first opened and leave memory when
// nobody has had them open for a while; what comes back is exactly what left.
TEST(Service, StoredDocumentsLoadWhenOpenedAndLeaveMemoryWhenIdle) {
  TempDir tmp("chameleon-idle-");
  HubOptions o;
  o.data_dir = tmp.path.string();
  o.idle_unload_ms = 300;
  std::string err;
  std::string id, painted;
  const Camera cam = look_at_camera({0, 0.3f, 3.0f}, {0, 0.3f, 0}, {0, 1, 0}, 35.0f, 640, 480, 0.1f, 100.0f);
  {
    auto hub = Hub::create(o, EglRenderer::factory(), &err);
    ASSERT_TRUE(hub) << err;
    auto made = hub->create_document_from_file(mesh_path("spot/spot_triangulated.obj"));
    ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
    id = std::get<DocInfo>(made).id;
    auto peer = std::make_shared<FakePeer>();
    auto ch = hub->join(id, "u", peer);
    ASSERT_TRUE(ch);
    ch->op(1, stroke(cam, line_points({260, 200}, {380, 260}, 12), 8, kRed));
    ch->hash("h");
    hub->drain();
    ASSERT_EQ(peer->of_type("ack").size(), 1u);
    painted = peer->of_type("hash").at(0)["hash"];
    // While someone is in it, it stays.
    std::this_thread::sleep_for(std::chrono::milliseconds(1200));
    EXPECT_EQ(hub->documents_in_memory(), 1u);
    ch.reset();  // leaves
    bool gone = false;
    for (int i = 0; i < 300 && !gone; ++i) {  // up to 30 s: a loaded machine's idle check runs late
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      gone = hub->documents_in_memory() == 0;
    }
    EXPECT_TRUE(gone) << "an idle stored document stayed in memory";
    // Opened again: loaded from the store, the same pixels.
    auto again = std::make_shared<FakePeer>();
    auto ch2 = hub->join(id, "u", again);
    ASSERT_TRUE(ch2);
    ch2->hash("h");
    hub->drain();
    EXPECT_EQ(again->of_type("hash").at(0)["hash"], painted);
    EXPECT_EQ(hub->documents_in_memory(), 1u);
  }
  // A restart loads nothing until asked.
  auto hub = Hub::create(o, EglRenderer::factory(), &err);
  ASSERT_TRUE(hub) << err;
  EXPECT_EQ(hub->documents_in_memory(), 0u);
  ASSERT_TRUE(hub->info(id).has_value());
  EXPECT_EQ(hub->documents_in_memory(), 1u);
}

TEST(Service, PastTheMemoryBudgetIdleDocumentsLeaveThenNewWorkIsRefused) {
  TempDir tmp("chameleon-budget-");
  HubOptions o;
  o.data_dir = tmp.path.string();
  o.idle_unload_ms = 3600'000;  // only the budget unloads here
  o.memory_bytes = size_t(5) << 19;  // 2.5 MiB; the low-res bunny: 3674 faces x 400 B, 1.5 MB: one fits
  std::string err;
  auto hub = Hub::create(o, EglRenderer::factory(), &err);
  ASSERT_TRUE(hub) << err;
  const std::string mesh = mesh_path("bunny-npm-lowres.obj");
  auto a = hub->create_document_from_file(mesh);
  ASSERT_TRUE(std::holds_alternative<DocInfo>(a)) << std::get<ServiceError>(a).reason;
  // A second one fits once the first, idle, has left memory.
  auto b = hub->create_document_from_file(mesh);
  ASSERT_TRUE(std::holds_alternative<DocInfo>(b)) << std::get<ServiceError>(b).reason;
  hub->drain();
  EXPECT_EQ(hub->documents_in_memory(), 1u);
  // With the one in memory held open, nothing can leave: the next upload is refused, clearly.
  auto peer = std::make_shared<FakePeer>();
  auto ch = hub->join(std::get<DocInfo>(b).id, "", peer);
  ASSERT_TRUE(ch);
  auto c = hub->create_document_from_file(mesh);
  ASSERT_TRUE(std::holds_alternative<ServiceError>(c));
  EXPECT_EQ(std::get<ServiceError>(c).code, ErrorCode::unavailable);
  EXPECT_NE(std::get<ServiceError>(c).reason.find("memory budget"), std::string::npos) << std::get<ServiceError>(c).reason;
  // And so is loading the one that left (its open would not fit either).
  std::optional<ServiceError> why;
  EXPECT_FALSE(hub->info(std::get<DocInfo>(a).id, &why));
  ASSERT_TRUE(why);
  EXPECT_EQ(why->code, ErrorCode::unavailable);
  // Once the open one is closed, the other opens again.
  ch.reset();
  EXPECT_TRUE(hub->info(std::get<DocInfo>(a).id).has_value());
}

// A server started while PostgreSQL is down waits for it (it does not exit), and the first
// request after a PostgreSQL restart succeeds (the dead connection is replaced, not reported).
TEST(Service, AServerWaitsForPostgresAndItsFirstRequestAfterARestartSucceeds) {
  PgServer& pg = PgServer::shared();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string uri = pg.fresh_database("wait");
  ASSERT_FALSE(uri.empty()) << pg.error();
  TempDir blobs("chameleon-blobs-");
  std::string err, id;
  {
    auto a = Hub::create(shared_options(uri, blobs, "a"), EglRenderer::factory(), &err);
    ASSERT_TRUE(a) << err;
    auto made = a->create_document_from_file(mesh_path("bunny-npm-lowres.obj"));
    ASSERT_TRUE(std::holds_alternative<DocInfo>(made));
    id = std::get<DocInfo>(made).id;
  }
  ASSERT_TRUE(pg.stop());
  // Set just before PostgreSQL is started again: a server that came up before it was set
  // connected to nothing (an order of events, not a time).
  std::atomic<bool> restarting{false};
  std::thread later([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(1500));
    restarting = true;
    pg.start();
  });
  auto b = Hub::create(shared_options(uri, blobs, "b"), EglRenderer::factory(), &err);
  const bool came_up_after_restart = restarting.load();
  later.join();
  ASSERT_TRUE(b) << err;
  EXPECT_TRUE(came_up_after_restart) << "it cannot have connected while PostgreSQL was down";
  // A restart with no request in between: the first one after it is answered.
  ASSERT_TRUE(pg.stop());
  ASSERT_TRUE(pg.start());
  std::optional<ServiceError> why;
  auto info = b->info(id, &why);
  EXPECT_TRUE(info.has_value()) << (why ? why->reason : "not found");
}
