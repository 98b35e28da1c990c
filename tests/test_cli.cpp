// `chameleon paint` as a user runs it: operation lines, renders, stats, export, errors with
// line numbers and a non-zero exit status.
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "ops_json.h"
#include "png_codec.h"
#include "test_support.h"

using namespace chameleon;
using namespace chameleon::test;
namespace fs = std::filesystem;

namespace {
struct RunResult {
  int status = -1;
  std::string out;  // stdout and stderr together
};

RunResult run(const std::string& args) {
  const std::string cmd = std::string(CHAMELEON_BINARY_DIR) + "/chameleon " + args + " 2>&1";
  RunResult r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

fs::path temp_dir() {
  fs::path d = fs::path(CHAMELEON_BINARY_DIR) / "cli-test";
  fs::create_directories(d);
  return d;
}

std::string write(const fs::path& p, const std::string& text) {
  std::ofstream(p) << text;
  return p.string();
}
}  // namespace

TEST(Cli, HelpDescribesTheCommands) {
  RunResult r = run("--help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("chameleon paint"), std::string::npos);
  r = run("paint --help");
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("--render"), std::string::npos);
  EXPECT_NE(r.out.find("\"op\":\"stroke\""), std::string::npos);
}

TEST(Cli, PaintsRendersAndReportsStats) {
  const fs::path dir = temp_dir();
  const std::string mesh = mesh_path("bunny-npm-lowres.obj");
  RunResult v = run("view front " + mesh + " --size 640x480");
  ASSERT_EQ(v.status, 0) << v.out;
  const std::string cam_path = write(dir / "front.json", v.out);
  const nlohmann::json cam = nlohmann::json::parse(v.out);
  nlohmann::json pts = nlohmann::json::array();
  for (int i = 0; i < 50; ++i) pts.push_back({260 + i * 3, 300});
  const nlohmann::json stroke = {{"op", "stroke"}, {"camera", cam}, {"points", pts}, {"radius", 10}, {"color", "#ff0000"}};
  const nlohmann::json pick = {{"op", "pick"}, {"camera", cam}, {"point", {330, 300}}};
  const std::string ops = write(dir / "ops.jsonl", stroke.dump() + "\n\n" + pick.dump() + "\n");
  const fs::path png = dir / "out.png";
  RunResult r = run("paint " + mesh + " " + ops + " --render " + cam_path + " " + png.string() + " --stats");
  ASSERT_EQ(r.status, 0) << r.out;
  EXPECT_NE(r.out.find("{\"color\":\"#ff0000\",\"line\":3}"), std::string::npos) << r.out;
  const auto stats = nlohmann::json::parse(r.out.substr(r.out.find("{\n")));
  EXPECT_EQ(stats["faces"], 3674);
  EXPECT_GT(stats["painted_faces"].get<int>(), 10);
  EXPECT_EQ(stats["operations"].size(), 1u);
  EXPECT_TRUE(stats["operations"][0]["times"].contains("reprojection_ms"));
  std::string bytes;
  ASSERT_TRUE(read_file(png.string(), bytes));
  auto img = decode_png(bytes);
  ASSERT_TRUE(std::holds_alternative<Image>(img));
  const Image& im = std::get<Image>(img);
  ASSERT_EQ(im.width, 640);
  EXPECT_TRUE(same_rgb(im.at(330, 300), kRed, 2));
  EXPECT_EQ(im.at(5, 5).a, 0) << "background alpha is 0";
  EXPECT_TRUE(same_rgb(im.at(330, 380), kWhite, 2));
}

TEST(Cli, ABadLineIsReportedWithItsNumber) {
  const fs::path dir = temp_dir();
  const std::string mesh = mesh_path("bunny-npm-lowres.obj");
  const std::string ops = write(dir / "bad.jsonl", "{\"op\":\"dunk\",\"color\":\"#00ff00\"}\n{\"op\":\"stroke\",\"radius\":-1}\n");
  RunResult r = run("paint " + mesh + " " + ops);
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.out.find("bad.jsonl:2:"), std::string::npos) << r.out;
  const std::string garbage = write(dir / "garbage.jsonl", "{\"op\":\"undo\"}\n{not json\n");
  r = run("paint " + mesh + " " + garbage);
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.out.find("garbage.jsonl:2: bad_json"), std::string::npos) << r.out;
}

TEST(Cli, ABrokenMeshIsRefusedWithTheReason) {
  const fs::path dir = temp_dir();
  const std::string bad = write(dir / "broken.obj", "v 0 0 0\nv 1 0 0\nf 1 2 7\n");
  const std::string ops = write(dir / "none.jsonl", "");
  RunResult r = run("paint " + bad + " " + ops);
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.out.find("broken.obj"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("line 3"), std::string::npos) << r.out;
}

// `chameleon view` prints a preset camera; a size or zoom it cannot frame with is refused with
// the option named (a 0x0 size used to abort in GLM, and a huge or unreadable zoom printed null
// matrices or a camera a thousand times too far).
TEST(Cli, ViewRefusesSizesAndZoomsItCannotFrame) {
  const std::string mesh = mesh_path("beetle.obj");
  RunResult r = run("view front " + mesh + " --size 800x600 --zoom 2.5");
  ASSERT_EQ(r.status, 0) << r.out;
  const nlohmann::json cam = nlohmann::json::parse(r.out);
  EXPECT_EQ(cam["width"], 800);
  EXPECT_EQ(cam["height"], 600);
  for (const char* m : {"view", "proj"})
    for (const auto& v : cam[m]) EXPECT_TRUE(v.is_number()) << r.out;
  for (const char* bad : {"--size 0x0", "--size 0x100", "--size -5x10", "--size 1280x720x3", "--size 20000x10"}) {
    r = run("view front " + mesh + " " + bad);
    EXPECT_EQ(r.status, 2) << bad << ": " << r.out;
    EXPECT_NE(r.out.find("--size must be WxH"), std::string::npos) << bad << ": " << r.out;
  }
  for (const char* bad : {"--zoom nan", "--zoom 1e9", "--zoom abc", "--zoom 0.5", "--zoom"}) {
    r = run("view front " + mesh + " " + bad);
    EXPECT_EQ(r.status, 2) << bad << ": " << r.out;
    EXPECT_NE(r.out.find("--zoom"), std::string::npos) << bad << ": " << r.out;
  }
  r = run("view front " + mesh + " --bogus 1");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.out.find("bad option --bogus"), std::string::npos) << r.out;
}

TEST(Cli, ExportsAGlb) {
  const fs::path dir = temp_dir();
  const std::string mesh = mesh_path("bunny-npm-lowres.obj");
  const std::string ops = write(dir / "dunk.jsonl", "{\"op\":\"dunk\",\"color\":\"#3366cc\"}\n");
  const fs::path glb = dir / "out.glb";
  fs::remove(glb);
  RunResult r = run("paint " + mesh + " " + ops + " --export " + glb.string() + " --max-size 1024");
  ASSERT_EQ(r.status, 0) << r.out;
  ASSERT_TRUE(fs::exists(glb));
  std::string bytes;
  ASSERT_TRUE(read_file(glb.string(), bytes));
  EXPECT_EQ(bytes.substr(0, 4), "glTF");
}
