// `chameleon paint`: the engine from the command line (docs/usage.md "The command line"; the
// operations are PROTOCOL.md §4).
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "camera.h"
#include "cli.h"
#include "document.h"
#include "egl_renderer.h"
#include "mesh_io.h"
#include "ops_json.h"
#include "file.h"
#include "png_codec.h"
#if defined(CHAMELEON_HAVE_EXPORT) && __has_include("export.h")
#include "export.h"
#define CHAMELEON_CLI_EXPORT 1
#endif

namespace chameleon {

namespace {

const char* kPaintUsage = R"(Usage: chameleon paint MESH OPS.jsonl [options]

Loads MESH (OBJ, PLY, glTF/GLB incl. Draco, STL, DRC), applies every operation of OPS.jsonl in
order (one JSON object per line, blank lines skipped), then renders and exports.

Options:
  --render CAMERA.json OUT.png   unlit render of the painted model from that camera at its
                                 width x height (repeatable); texture colour only, both sides
                                 of every face, straight alpha, background alpha 0
  --render-view NAME OUT.png     the same from a preset view (front, back, left, right, top,
                                 bottom) at 1280x720
  --export OUT.glb|OUT.obj|OUT.zip  write the painted model (repeatable: each is written); a
                                 glTF comes back as its own scene with the paint in one atlas
  --max-size N                   atlas size limit for --export (default 4096)
  --paintable-uvs                every face gets texture area of its own in the export (faces of
                                 one colour otherwise share a texel): for painting or baking on
                                 in other tools
  --texture PNG                  base-colour texture for a mesh whose file names none
  --no-group-boundaries          edges between groups/materials are not boundary edges
  --uv-seam-boundaries           edges along the file's UV seams are boundary edges
  --stats                        print JSON: faces, painted faces, patches, texels, time per
                                 operation and per phase
  -h, --help                     this text

Operations (protocol/PROTOCOL.md has the full spec). A camera is
  {"view":[16 numbers],"proj":[16 numbers],"width":W,"height":H}
column-major OpenGL matrices (three.js matrixWorldInverse / projectionMatrix), viewport in CSS
pixels; screen points have their origin at the top-left, x right, y down.
  {"op":"stroke","camera":C,"points":[[x,y],...],"radius":R,"color":"#rrggbb","opacity":1,"laser":false}
  {"op":"fill","camera":C,"point":[x,y],"color":"#rrggbb"}
  {"op":"dunk","color":"#rrggbb"}
  {"op":"undo"}   {"op":"redo"}
  {"op":"boundary","edges":[[i,j],...],"on":true}       (0-based file vertex indices)
  {"op":"pick","camera":C,"point":[x,y]}                 eye dropper: prints {"line":N,"color":...}

A line that is not a valid operation is reported with its line number and the exit status is 2;
an operation the document refuses (for instance "undo" with nothing to undo, or a stroke that
misses the model) is reported as a warning and skipped.
)";

bool read_camera_file(const std::string& path, Camera& cam, std::string& why) {
  std::string text;
  if (!read_file(path, text, &why)) return false;
  auto j = protocol::parse_json(text);
  if (auto* e = std::get_if<protocol::DecodeError>(&j)) return why = path + ": " + e->reason, false;
  auto c = protocol::decode_camera(std::get<nlohmann::json>(j));
  if (auto* e = std::get_if<protocol::DecodeError>(&c)) return why = path + ": " + e->reason, false;
  cam = std::get<Camera>(c);
  return true;
}

nlohmann::json times_json(const PhaseTimes& t) {
  return {{"total_ms", t.total},          {"face_search_ms", t.face_search},
          {"patch_allocation_ms", t.patch_allocation}, {"reprojection_ms", t.reprojection},
          {"brush_ms", t.brush},          {"uv_update_ms", t.uv_update}};
}

}  // namespace

int paint_main(int argc, char** argv) {
  std::vector<std::string> positional;
  struct RenderJob {
    std::string camera, view, out;
  };
  std::vector<RenderJob> renders;
  std::string texture;
  std::vector<std::string> export_paths;  // every --export is written
  bool paintable_uvs = false;
  int max_size = 4096;
  bool stats = false, group_boundaries = true, uv_seams = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto need = [&](int n) {
      if (i + n >= argc) {
        std::fprintf(stderr, "chameleon paint: %s needs %d argument(s)\n", a.c_str(), n);
        std::exit(2);
      }
    };
    if (a == "-h" || a == "--help") {
      std::fputs(kPaintUsage, stdout);
      return 0;
    } else if (a == "--render") {
      need(2);
      renders.push_back({argv[i + 1], "", argv[i + 2]});
      i += 2;
    } else if (a == "--render-view") {
      need(2);
      renders.push_back({"", argv[i + 1], argv[i + 2]});
      i += 2;
    } else if (a == "--export") {
      need(1);
      export_paths.push_back(argv[++i]);
    } else if (a == "--paintable-uvs") {
      paintable_uvs = true;
    } else if (a == "--max-size") {
      need(1);
      max_size = std::atoi(argv[++i]);
      if (max_size < 16 || max_size > 16384) {
        std::fprintf(stderr, "chameleon paint: --max-size must be 16..16384\n");
        return 2;
      }
    } else if (a == "--texture") {
      need(1);
      texture = argv[++i];
    } else if (a == "--stats") {
      stats = true;
    } else if (a == "--no-group-boundaries") {
      group_boundaries = false;
    } else if (a == "--uv-seam-boundaries") {
      uv_seams = true;
    } else if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "chameleon paint: unknown option %s (see --help)\n", a.c_str());
      return 2;
    } else {
      positional.push_back(a);
    }
  }
  if (positional.size() != 2) {
    std::fputs(kPaintUsage, stderr);
    return 2;
  }
  const std::string& mesh_path = positional[0];
  const std::string& ops_path = positional[1];

  LoadOptions lo;
  if (!texture.empty()) lo.texture_path = texture;
  const auto t_load = std::chrono::steady_clock::now();
  LoadResult loaded = load_mesh_file(mesh_path, lo);
  if (auto* e = std::get_if<MeshError>(&loaded)) {
    std::fprintf(stderr, "chameleon paint: %s\n", e->message().c_str());
    return 1;
  }
  const double load_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_load).count();
  std::string gl_error;
  auto renderer = EglRenderer::create(&gl_error);
  if (!renderer) {
    std::fprintf(stderr, "chameleon paint: no OpenGL through EGL: %s\n", gl_error.c_str());
    return 1;
  }
  DocumentOptions dopt;
  dopt.topology.group_boundaries = group_boundaries;
  dopt.topology.uv_seam_boundaries = uv_seams;
  std::unique_ptr<Document> doc;
  try {
    doc = std::make_unique<Document>(std::move(std::get<Mesh>(loaded)), dopt, *renderer);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "chameleon paint: %s: %s\n", mesh_path.c_str(), e.what());
    return 1;
  }

  std::ifstream ops(ops_path);
  if (!ops) {
    std::fprintf(stderr, "chameleon paint: cannot open %s\n", ops_path.c_str());
    return 1;
  }
  nlohmann::json op_stats = nlohmann::json::array();
  std::string line;
  size_t lineno = 0;
  while (std::getline(ops, line)) {
    ++lineno;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    auto parsed = protocol::parse_json(line);
    if (auto* e = std::get_if<protocol::DecodeError>(&parsed)) {
      std::fprintf(stderr, "%s:%zu: %s: %s\n", ops_path.c_str(), lineno, e->code.c_str(), e->reason.c_str());
      return 2;
    }
    const nlohmann::json& j = std::get<nlohmann::json>(parsed);
    if (j.is_object() && j.contains("op") && j["op"] == "pick") {
      auto q = protocol::decode_pick(j);
      if (auto* e = std::get_if<protocol::DecodeError>(&q)) {
        std::fprintf(stderr, "%s:%zu: %s: %s\n", ops_path.c_str(), lineno, e->code.c_str(), e->reason.c_str());
        return 2;
      }
      const auto& pq = std::get<protocol::PickQuery>(q);
      auto c = doc->pick_color(pq.camera, pq.point);
      nlohmann::json out = {{"line", lineno}, {"color", c ? nlohmann::json(protocol::color_to_hex(*c)) : nlohmann::json(nullptr)}};
      std::cout << out.dump() << "\n";
      continue;
    }
    auto op = protocol::decode_operation(j);
    if (auto* e = std::get_if<protocol::DecodeError>(&op)) {
      std::fprintf(stderr, "%s:%zu: %s: %s\n", ops_path.c_str(), lineno, e->code.c_str(), e->reason.c_str());
      return 2;
    }
    auto result = doc->apply(std::get<Operation>(op));
    if (auto* e = std::get_if<OpError>(&result)) {
      const bool benign = e->code == "off_model" || e->code == "nothing_to_undo" || e->code == "nothing_to_redo";
      std::fprintf(stderr, "%s:%zu: %s: %s: %s\n", ops_path.c_str(), lineno, benign ? "warning" : "error",
                   e->code.c_str(), e->reason.c_str());
      if (!benign) return 2;
      continue;
    }
    const Delta& d = std::get<Delta>(result);
    size_t texels = 0;
    for (const PatchPtr& p : d.new_patches) texels += size_t(p->image.width) * size_t(p->image.height);
    op_stats.push_back({{"line", lineno}, {"op", op_name(d.op)}, {"seq", d.seq}, {"faces", d.faces.size()},
                        {"new_patches", d.new_patches.size()}, {"new_texels", texels}, {"times", times_json(d.times)}});
  }

  for (const RenderJob& r : renders) {
    Camera cam;
    std::string why;
    if (!r.view.empty()) {
      auto c = preset_view(r.view, mesh_bounds(doc->mesh()), 1280, 720);
      if (!c) {
        std::fprintf(stderr, "chameleon paint: unknown view '%s' (front, back, left, right, top, bottom)\n", r.view.c_str());
        return 2;
      }
      cam = *c;
    } else if (!read_camera_file(r.camera, cam, why)) {
      std::fprintf(stderr, "chameleon paint: %s\n", why.c_str());
      return 2;
    } else if (std::string p = camera_problem(cam); !p.empty()) {
      std::fprintf(stderr, "chameleon paint: %s: %s\n", r.camera.c_str(), p.c_str());
      return 2;
    }
    Image img = doc->render(cam);
    if (!write_file(r.out, encode_png(img, 6), &why)) {
      std::fprintf(stderr, "chameleon paint: %s\n", why.c_str());
      return 1;
    }
  }

  for (const std::string& export_path : export_paths) {
#ifdef CHAMELEON_CLI_EXPORT
    ExportOptions eo;
    eo.max_size = max_size;
    eo.paintable_uvs = paintable_uvs;
    if (auto err = export_to_file(*doc, export_path, eo)) {
      std::fprintf(stderr, "chameleon paint: export of %s failed: %s\n", export_path.c_str(), err->c_str());
      return 1;
    }
#else
    std::fprintf(stderr, "chameleon paint: this build has no exporter\n");
    return 1;
#endif
  }

  if (stats) {
    nlohmann::json s = {{"mesh", mesh_path},
                        {"faces", doc->mesh().faces.size()},
                        {"vertices", doc->mesh().positions.size()},
                        {"load_ms", load_ms},
                        {"painted_faces", doc->painted_face_count()},
                        {"patches", doc->live_patch_count()},
                        {"texels", doc->live_texel_count()},
                        {"operations", op_stats},
                        {"state_hash", doc->state_hash()},
                        {"gl_renderer", renderer->gl_renderer()},
                        {"gl_platform", renderer->platform()}};
    std::cout << s.dump(2) << "\n";
  }
  return 0;
}

// The largest zoom `view` takes: a thousandth of the framed extent is past any use for framing
// (and 1e9 gave matrices with infinities, written as null).
constexpr float kMaxPresetZoom = 1000.0f;

int view_main(int argc, char** argv) {
  if (argc < 3 || !std::strcmp(argv[1], "--help")) {
    std::fputs("Usage: chameleon view NAME MESH [--size WxH] [--zoom Z]\n"
               "Prints the preset camera NAME (front, back, left, right, top, bottom) framing MESH\n"
               "as camera JSON (PROTOCOL.md), default 1280x720.\n", argc < 3 ? stderr : stdout);
    return argc < 3 ? 2 : 0;
  }
  int w = 1280, h = 720;
  float zoom = 1.0f;
  for (int i = 3; i < argc; i += 2) {
    const bool size = !std::strcmp(argv[i], "--size"), zoom_opt = !std::strcmp(argv[i], "--zoom");
    if (!size && !zoom_opt) {
      std::fprintf(stderr, "chameleon view: bad option %s\n", argv[i]);
      return 2;
    }
    if (i + 1 >= argc) {
      std::fprintf(stderr, "chameleon view: %s needs a value\n", argv[i]);
      return 2;
    }
    const char* v = argv[i + 1];
    if (size) {
      // WxH, each 1..kMaxViewport (what a camera on the wire may have), nothing after.
      int n = 0;
      if (std::sscanf(v, "%dx%d%n", &w, &h, &n) != 2 || v[n] != '\0' || w < 1 || h < 1 || w > kMaxViewport ||
          h > kMaxViewport) {
        std::fprintf(stderr, "chameleon view: --size must be WxH with W and H in 1..%d, got '%s'\n", kMaxViewport, v);
        return 2;
      }
    } else {
      // A factor z >= 1 that divides the framing distance (PROTOCOL.md, preset views).
      char* end = nullptr;
      zoom = std::strtof(v, &end);
      if (end == v || *end != '\0' || !(zoom >= 1.0f && zoom <= kMaxPresetZoom)) {
        std::fprintf(stderr, "chameleon view: --zoom must be a number in 1..%g, got '%s'\n", double(kMaxPresetZoom), v);
        return 2;
      }
    }
  }
  LoadResult loaded = load_mesh_file(argv[2]);
  if (auto* e = std::get_if<MeshError>(&loaded)) {
    std::fprintf(stderr, "chameleon view: %s\n", e->message().c_str());
    return 1;
  }
  auto cam = preset_view(argv[1], mesh_bounds(std::get<Mesh>(loaded)), w, h, zoom);
  if (!cam) {
    std::fprintf(stderr, "chameleon view: unknown view '%s'\n", argv[1]);
    return 2;
  }
  std::cout << protocol::encode_camera(*cam).dump() << "\n";
  return 0;
}

#ifndef CHAMELEON_HAVE_NET
int serve_main(int, char**) {
  std::fprintf(stderr, "chameleon serve: this build has no server\n");
  return 1;
}
#endif

}  // namespace chameleon
