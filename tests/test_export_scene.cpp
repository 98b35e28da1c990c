// A glTF comes back as it came in (export/scene.cpp): the file's scene, materials, animations and
// images survive import, painting and export; the paint shows in the export; the Khronos
// validator accepts it. Real assets from ../shared/meshes/gltf.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>

#include <draco/compression/decode.h>
#include <nlohmann/json.hpp>

#include "draco_codec.h"
#include "export.h"
#include "file.h"
#include "gltf_file.h"
#include "mesh_io.h"
#include "png_codec.h"
#include "test_support.h"
#include "wire_mesh.h"

using namespace chameleon;
using namespace chameleon::test;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

json glb_json(const std::string& glb) {
  if (glb.size() < 20) return {};
  uint32_t len;
  std::memcpy(&len, glb.data() + 12, 4);
  return json::parse(glb.substr(20, len));
}

std::string read(const std::string& path) {
  std::string s;
  EXPECT_TRUE(read_file(path, s)) << path;
  return s;
}

std::vector<std::string> names(const json& doc, const char* key) {
  std::vector<std::string> out;
  if (doc.contains(key))
    for (const json& e : doc[key]) out.push_back(e.value("name", ""));
  return out;
}

size_t count(const json& doc, const char* key) { return doc.contains(key) ? doc[key].size() : 0; }

// The bytes of image i of a GLB (from its buffer view).
std::string image_bytes(const std::string& glb, const json& doc, size_t i) {
  uint32_t jlen;
  std::memcpy(&jlen, glb.data() + 12, 4);
  const size_t bin = 20 + ((jlen + 3) & ~3u) + 8;
  const json& view = doc["bufferViews"][doc["images"][i]["bufferView"].get<size_t>()];
  return glb.substr(bin + view.value("byteOffset", size_t(0)), view["byteLength"].get<size_t>());
}

// The image a material's textureInfo at `path` ("normalTexture", "pbrMetallicRoughness/...") shows.
std::string texture_image(const std::string& glb, const json& doc, const json& mat, const std::vector<std::string>& path) {
  const json* t = &mat;
  for (const std::string& k : path) {
    if (!t->contains(k)) return {};
    t = &(*t)[k];
  }
  const json& tex = doc["textures"][(*t)["index"].get<size_t>()];
  return image_bytes(glb, doc, tex["source"].get<size_t>());
}

bool have_validator() {
  return fs::exists(fs::path(CHAMELEON_SOURCE_DIR) / "node_modules" / "gltf-validator") &&
         std::system("command -v node >/dev/null 2>&1") == 0;
}

json validate(const std::string& glb, const std::string& name) {
  const std::string path = (fs::temp_directory_path() / ("scene_export_" + name)).string();
  EXPECT_TRUE(write_file(path, glb));
  std::string out;
  FILE* p = popen(("node '" + std::string(CHAMELEON_SOURCE_DIR) + "/tests/validate_gltf.mjs' '" + path + "' 2>&1").c_str(), "r");
  char buf[4096];
  size_t n;
  while (p && (n = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  if (p) pclose(p);
  try {
    return json::parse(out);
  } catch (...) {
    ADD_FAILURE() << "validator output: " << out;
    return {};
  }
}

// The structure a user compares: nodes, meshes, materials (names), animations, skins, cameras.
void expect_same_scene(const json& a, const json& b, const std::string& what) {
  EXPECT_EQ(names(a, "nodes"), names(b, "nodes")) << what;
  EXPECT_EQ(names(a, "meshes"), names(b, "meshes")) << what;
  EXPECT_EQ(names(a, "animations"), names(b, "animations")) << what;
  EXPECT_EQ(count(a, "skins"), count(b, "skins")) << what;
  EXPECT_EQ(count(a, "cameras"), count(b, "cameras")) << what;
  EXPECT_EQ(a.value("scene", 0), b.value("scene", 0)) << what;
  ASSERT_EQ(count(a, "nodes"), count(b, "nodes")) << what;
  for (size_t n = 0; n < count(a, "nodes"); ++n) {
    for (const char* k : {"mesh", "children", "matrix", "translation", "rotation", "scale", "skin", "camera", "extras"})
      EXPECT_EQ(a["nodes"][n].value(k, json()), b["nodes"][n].value(k, json())) << what << " node " << n << " " << k;
  }
  // A painted primitive's painted faces, and the unpainted halves of faces refinement split, may
  // be primitives of their own beside the file's.
  for (size_t m = 0; m < count(a, "meshes") && m < count(b, "meshes"); ++m) {
    EXPECT_GE(b["meshes"][m]["primitives"].size(), a["meshes"][m]["primitives"].size()) << what << " mesh " << m;
    EXPECT_LE(b["meshes"][m]["primitives"].size(), 3 * a["meshes"][m]["primitives"].size()) << what << " mesh " << m;
  }
}

// The validator's warning codes ("MESH_PRIMITIVE_GENERATED_TANGENT_SPACE").
std::set<std::string> warning_codes(const json& report) {
  std::set<std::string> out;
  for (const json& m : report.value("messages", json::array())) {
    const std::string text = m.get<std::string>();
    if (text.rfind("1 ", 0) == 0) out.insert(text.substr(2, text.find(' ', 2) - 2));
  }
  return out;
}

const char* const kAssets[] = {"Duck", "DamagedHelmet", "Fox", "VertexColorTest", "NegativeScaleTest",
                               "GlassVaseFlowers", "Box-draco", "BoxTextured-draco", "EmissiveStrengthTest"};

}  // namespace

// Nothing painted: the export is the file's scene, every image byte for byte, valid.
TEST(SceneExport, UnpaintedIsTheFile) {
  for (const char* name : kAssets) {
    const std::string path = mesh_path(std::string("gltf/") + name + ".glb");
    const std::string original = read(path);
    auto doc = open_document(std::string("gltf/") + name + ".glb");
    Result<std::string> glb = encode_scene_glb(export_input(*doc), {});
    ASSERT_TRUE(glb.has_value()) << name << ": " << glb.error().reason;
    const json a = glb_json(original), b = glb_json(*glb);
    expect_same_scene(a, b, name);
    EXPECT_EQ(a.value("materials", json()), b.value("materials", json())) << name;
    EXPECT_EQ(a.value("meshes", json()), b.value("meshes", json())) << name;
    for (size_t m = 0; m < count(a, "meshes"); ++m) EXPECT_EQ(a["meshes"][m]["primitives"].size(), b["meshes"][m]["primitives"].size());
    EXPECT_EQ(a.value("animations", json()), b.value("animations", json())) << name;
    ASSERT_EQ(count(a, "images"), count(b, "images")) << name;
    for (size_t i = 0; i < count(a, "images"); ++i)
      EXPECT_TRUE(image_bytes(original, a, i) == image_bytes(*glb, b, i)) << name << " image " << i;
    EXPECT_LE(glb->size(), original.size() + 1024) << name;
    if (have_validator()) {
      EXPECT_EQ(validate(*glb, std::string(name) + ".glb")["errors"], 0) << name;
    }
  }
}

// A stroke: the painted primitive is written again with every attribute of the file and one more
// UV set; the scene, the other channels' images and factors stay; the paint shows when the
// export is opened again; the validator accepts it.
TEST(SceneExport, PaintedKeepsSceneChannelsAndPaint) {
  const Rgba8 magenta{255, 0, 255, 255};
  for (const char* name : {"DamagedHelmet", "Fox", "NegativeScaleTest", "VertexColorTest", "Duck", "BoxTextured-draco"}) {
    const std::string file = std::string("gltf/") + name + ".glb";
    const std::string original = read(mesh_path(file));
    auto doc = open_document(file);
    const Camera cam = view(*doc, "front", 480, 360);
    apply_ok(*doc, stroke(cam, line_points({200, 180}, {280, 180}, 12), 14, magenta));
    Result<std::string> glb = encode_scene_glb(export_input(*doc), {});
    ASSERT_TRUE(glb.has_value()) << name << ": " << glb.error().reason;
    const json a = glb_json(original), b = glb_json(*glb);
    expect_same_scene(a, b, name);

    // Every material keeps its name and its channels other than the base colour: the same
    // factors, and textures showing the very same image bytes.
    const std::vector<std::string> material_names = names(a, "materials");
    const std::set<std::string> before(material_names.begin(), material_names.end());
    for (const std::string& n : names(b, "materials")) EXPECT_TRUE(before.count(n)) << name << ": material " << n;
    int painted = 0;
    for (const json& mesh : b["meshes"])
      for (const json& p : mesh["primitives"]) {
        const size_t m = p["material"].get<size_t>();
        const json& mat = b["materials"][m];
        // The original material of that name.
        const json* orig = nullptr;
        for (const json& om : a["materials"])
          if (om.value("name", "") == mat.value("name", "")) orig = &om;
        ASSERT_NE(orig, nullptr);
        for (const char* k : {"normalTexture", "occlusionTexture", "emissiveTexture", "emissiveFactor", "alphaMode", "alphaCutoff", "doubleSided", "extensions", "extras"})
          EXPECT_EQ(mat.value(k, json()).contains("index") ? json("texture") : mat.value(k, json()),
                    orig->value(k, json()).contains("index") ? json("texture") : orig->value(k, json()))
              << name << " " << k;
        for (const auto& path : std::vector<std::vector<std::string>>{{"normalTexture"}, {"occlusionTexture"}, {"emissiveTexture"},
                                                                      {"pbrMetallicRoughness", "metallicRoughnessTexture"}}) {
          const std::string was = texture_image(original, a, *orig, path), now = texture_image(*glb, b, mat, path);
          EXPECT_TRUE(was == now) << name << ": " << path.back() << " is not the file's image";
        }
        const json& pbr = mat["pbrMetallicRoughness"];
        EXPECT_EQ(pbr.value("metallicFactor", json()), (*orig)["pbrMetallicRoughness"].value("metallicFactor", json())) << name;
        EXPECT_EQ(pbr.value("roughnessFactor", json()), (*orig)["pbrMetallicRoughness"].value("roughnessFactor", json())) << name;
        if (!pbr.contains("baseColorTexture")) continue;
        const int set = pbr["baseColorTexture"].value("texCoord", 0);
        ASSERT_TRUE(p["attributes"].contains("TEXCOORD_" + std::to_string(set))) << name;
        const json& tex = b["textures"][pbr["baseColorTexture"]["index"].get<size_t>()];
        if (b["images"][tex["source"].get<size_t>()].value("name", "") == "paint") {
          ++painted;
          // Every attribute the file had is still there.
          for (const json& om : a["meshes"])
            for (const json& op : om["primitives"])
              if (op.value("material", -1) == int(m)) {
                for (auto& [k, v] : op["attributes"].items()) {
                  EXPECT_TRUE(p["attributes"].contains(k)) << name << " lost " << k;
                }
              }
        }
      }
    EXPECT_GE(painted, 1) << name << ": no primitive reads the paint";
    // Draco in, Draco out.
    if (a.contains("extensionsUsed") && a["extensionsUsed"].dump().find("KHR_draco_mesh_compression") != std::string::npos) {
      for (const json& p : b["meshes"][0]["primitives"]) {
        EXPECT_TRUE(p.contains("extensions") && p["extensions"].contains("KHR_draco_mesh_compression")) << name;
      }
    }

    // Opened again, the export shows the paint where the live document does.
    LoadResult back = load_mesh_bytes(*glb, "export.glb", "");
    ASSERT_TRUE(std::holds_alternative<Mesh>(back)) << std::get<MeshError>(back).message();
    const Image live = doc->render(cam);
    const Image shown = open_document(std::get<Mesh>(std::move(back)))->render(cam);
    const double ps = psnr_covered(live, shown);
    size_t live_magenta = 0, both = 0;
    for (size_t i = 0; i < live.pixels.size(); ++i)
      if (same_rgb(live.pixels[i], magenta, 24)) {
        ++live_magenta;
        if (same_rgb(shown.pixels[i], magenta, 40)) ++both;
      }
    std::printf("%s: %zu -> %zu bytes, export vs live %.1f dB, %zu of %zu painted pixels painted in the export\n", name,
                original.size(), glb->size(), ps, both, live_magenta);
    EXPECT_GT(live_magenta, 200u) << name;
    EXPECT_GE(double(both), 0.97 * double(live_magenta)) << name;
    EXPECT_GE(ps, 30.0) << name;
    if (have_validator()) {
      const json v = validate(*glb, std::string("painted_") + name + ".glb");
      EXPECT_EQ(v["errors"], 0) << name << " " << v.dump();
      // What the original already warns of (a runtime tangent space) is all.
      const std::set<std::string> ours = warning_codes(v), theirs = warning_codes(validate(original, std::string("original_") + name + ".glb"));
      for (const std::string& w : ours) EXPECT_TRUE(theirs.count(w)) << name << ": " << v.dump();
    }
  }
}

// Authored normals travel with the paint: the painted Duck's NORMAL values at the file's own
// corners are the file's (not recomputed with a crease angle).
TEST(SceneExport, AuthoredNormalsAreKept) {
  const std::string original = read(mesh_path("gltf/Duck.glb"));
  auto doc = open_document("gltf/Duck.glb");
  const Camera cam = view(*doc, "front", 480, 360);
  apply_ok(*doc, stroke(cam, line_points({180, 180}, {300, 180}, 12), 30, Rgba8{0, 200, 0, 255}));
  Result<std::string> glb = encode_scene_glb(export_input(*doc), {});
  ASSERT_TRUE(glb.has_value());
  GltfSource src_a, src_b;
  src_a.bytes = std::make_shared<const std::string>(original), src_a.binary = true;
  src_b.bytes = std::make_shared<const std::string>(*glb), src_b.binary = true;
  auto fa = GltfFile::open(src_a), fb = GltfFile::open(src_b);
  ASSERT_TRUE(fa.has_value() && fb.has_value());
  // The painted faces' primitive: the mesh's last (the file's own keeps the faces left as they were).
  const int painted = int(glb_json(*glb)["meshes"][0]["primitives"].size()) - 1;
  ASSERT_EQ(painted, 1);
  auto pa = (*fa)->primitive(0, 0), pb = (*fb)->primitive(0, painted);
  ASSERT_TRUE(pa.has_value() && pb.has_value());
  const GltfAttribute& na = pa->attributes.at("NORMAL");
  const GltfAttribute& pos_a = pa->attributes.at("POSITION");
  const GltfAttribute& nb = pb->attributes.at("NORMAL");
  const GltfAttribute& pos_b = pb->attributes.at("POSITION");
  // Per position of the file, its normals; every exported vertex at a file position has one of them.
  std::map<std::array<float, 3>, std::vector<std::array<float, 3>>> by_pos;
  for (size_t i = 0; i < pos_a.count(); ++i)
    by_pos[{float(pos_a.values[i * 3]), float(pos_a.values[i * 3 + 1]), float(pos_a.values[i * 3 + 2])}].push_back(
        {float(na.values[i * 3]), float(na.values[i * 3 + 1]), float(na.values[i * 3 + 2])});
  size_t at_file = 0, same = 0;
  for (size_t i = 0; i < pos_b.count(); ++i) {
    auto it = by_pos.find({float(pos_b.values[i * 3]), float(pos_b.values[i * 3 + 1]), float(pos_b.values[i * 3 + 2])});
    if (it == by_pos.end()) continue;
    ++at_file;
    const glm::vec3 n(float(nb.values[i * 3]), float(nb.values[i * 3 + 1]), float(nb.values[i * 3 + 2]));
    for (const auto& m : it->second)
      if (glm::dot(n, glm::vec3(m[0], m[1], m[2])) > 0.9999f) {
        ++same;
        break;
      }
  }
  std::printf("Duck: %zu exported vertices at file positions, %zu with the file's normal\n", at_file, same);
  EXPECT_GT(at_file, 100u);
  EXPECT_EQ(same, at_file);
}

// Instancing stays instancing, and what the loader now reads: colour factors on untextured
// primitives, textures beside primitives without UVs.
TEST(SceneExport, InstancesAndFactors) {
  {
    auto doc = open_document("gltf/GlassVaseFlowers.glb");
    const Camera cam = view(*doc, "front", 480, 360);
    apply_ok(*doc, stroke(cam, line_points({200, 150}, {280, 150}, 12), 20, Rgba8{255, 0, 0, 255}));
    Result<std::string> glb = encode_scene_glb(export_input(*doc), {});
    ASSERT_TRUE(glb.has_value()) << glb.error().reason;
    const json b = glb_json(*glb), a = glb_json(read(mesh_path("gltf/GlassVaseFlowers.glb")));
    EXPECT_EQ(count(b, "meshes"), count(a, "meshes"));  // not one copy per instance
    int users = 0;
    for (const json& n : b["nodes"]) users += n.value("mesh", -1) == 0;
    EXPECT_EQ(users, 2);
  }
  // Box-draco's material is a red factor (0.8, 0, 0): the model shows it (sRGB 231).
  auto box = open_document("gltf/Box-draco.glb");
  const Image im = box->render(view(*box, "front", 200, 200));
  const Rgba8 c = im.at(100, 100);
  std::printf("Box-draco centre (%d, %d, %d)\n", c.r, c.g, c.b);
  EXPECT_TRUE(same_rgb(c, Rgba8{231, 0, 0, 255}, 6));
  // NegativeScaleTest: its untextured background keeps its blue factor and the textured
  // primitives their images (one primitive without UVs used to drop every texture).
  const Mesh m = load("gltf/NegativeScaleTest.glb");
  EXPECT_TRUE(m.has_texture());
  EXPECT_EQ(m.extra_textures.size(), 1u);
  bool blue = false;
  for (const Rgba8& fc : m.face_colour) blue |= fc.b > 150 && fc.r < 100;
  EXPECT_TRUE(blue);
  // What painting does not show is named: VertexColorTest's vertex colours.
  const Mesh vc = load("gltf/VertexColorTest.glb");
  bool named = false;
  for (const std::string& n : vc.import_notes) named |= n.find("COLOR_0") != std::string::npos;
  EXPECT_TRUE(named);
}

// Painting one instance of a mesh paints every node that shows it (the file shares it); faces
// doubled over the same vertices are painted together.
TEST(SceneExport, InstancesAndDuplicatesArePaintedTogether) {
  auto doc = open_document("gltf/GlassVaseFlowers.glb");
  const auto& prims = doc->mesh().gltf->prims;
  std::vector<size_t> flowers;
  for (size_t g = 0; g < prims.size(); ++g)
    if (prims[g].mesh == 0) flowers.push_back(g);
  ASSERT_EQ(flowers.size(), 2u);
  const Camera cam = view(*doc, "front", 480, 360);
  apply_ok(*doc, stroke(cam, line_points({160, 120}, {320, 240}, 16), 24, Rgba8{255, 0, 0, 255}));
  // Over the same faces again: the first stroke's patches are repacked, every instance alike.
  apply_ok(*doc, stroke(cam, line_points({170, 130}, {300, 220}, 16), 10, Rgba8{0, 255, 0, 255}));
  const auto& a = prims[flowers[0]];
  const auto& b = prims[flowers[1]];
  size_t painted = 0, same = 0;
  for (uint32_t k = 0; k < a.face_count; ++k) {
    const FaceEntry& ea = doc->entries()[a.first_face + k];
    const FaceEntry& eb = doc->entries()[b.first_face + k];
    const bool pa = ea.patch != doc->import_entries()[a.first_face + k].patch;
    const bool pb = eb.patch != doc->import_entries()[b.first_face + k].patch;
    if (!pa && !pb) continue;
    ++painted;
    if (ea.patch == eb.patch) ++same;
  }
  std::printf("GlassVaseFlowers: %zu flower faces painted, %zu the same on both instances\n", painted, same);
  EXPECT_GT(painted, 50u);
  EXPECT_EQ(same, painted);

  // A grid and a copy of it over the same vertices (its corners in another order), faces small
  // enough that the stroke refines none.
  Mesh m;
  const int n = 16;
  for (int y = 0; y <= n; ++y)
    for (int x = 0; x <= n; ++x) m.positions.push_back({-1.0f + 2.0f * x / n, -1.0f + 2.0f * y / n, 0.0f});
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      const uint32_t v = uint32_t(y * (n + 1) + x);
      m.faces.push_back({v, v + 1, v + n + 2});
      m.faces.push_back({v, v + n + 2, v + n + 1});
    }
  const size_t half = m.faces.size();
  for (size_t f = 0; f < half; ++f) m.faces.push_back({m.faces[f][1], m.faces[f][2], m.faces[f][0]});
  auto grid = open_document(std::move(m));
  const Camera front = view(*grid, "front", 320, 240);
  apply_ok(*grid, stroke(front, line_points({60, 120}, {260, 120}, 10), 12, Rgba8{0, 0, 255, 255}));
  size_t first = 0, copies = 0, matched = 0;
  for (uint32_t f = 0; f < half; ++f) {
    const FaceEntry& e = grid->entries()[f];
    const FaceEntry& c = grid->entries()[half + f];  // corners (1, 2, 0) of face f
    const bool pf = e.patch != grid->import_entries()[f].patch, pc = c.patch != grid->import_entries()[half + f].patch;
    first += pf;
    copies += pc;
    if (pf && pc && c.patch == e.patch && c.uv[0] == e.uv[1] && c.uv[1] == e.uv[2] && c.uv[2] == e.uv[0]) ++matched;
  }
  std::printf("duplicated grid: %zu faces painted, %zu copies painted, %zu matched corner by corner\n", first, copies, matched);
  EXPECT_GT(first, 20u);
  EXPECT_EQ(first, copies);
  EXPECT_EQ(matched, first);
  EXPECT_TRUE(grid->refinements().empty());
}

// ---- the live wire's MESH and LOOK (codec/wire_mesh.h): what the lit view shows ----

namespace {
struct DecodedAttributes {
  std::unique_ptr<draco::Mesh> mesh;
  std::vector<float> values(int unique_id, int& nc) const {
    const draco::PointAttribute* a = mesh->GetAttributeByUniqueId(uint32_t(unique_id));
    if (!a) return {};
    nc = a->num_components();
    std::vector<float> out(size_t(mesh->num_points()) * size_t(nc));
    for (uint32_t i = 0; i < mesh->num_points(); ++i)
      a->ConvertValue<float>(a->mapped_index(draco::PointIndex(i)), int8_t(nc), out.data() + size_t(i) * size_t(nc));
    return out;
  }
};
DecodedAttributes decode_wire(const std::string& bytes) {
  draco::DecoderBuffer buf;
  buf.Init(bytes.data(), bytes.size());
  draco::Decoder dec;
  auto r = dec.DecodeMeshFromBuffer(&buf);
  EXPECT_TRUE(r.ok());
  return {r.ok() ? std::move(r).value() : nullptr};
}
}  // namespace

TEST(WireMesh, GltfLookCarriesTheMaterialsAndWhatTheyRead) {
  const std::string path = mesh_path("gltf/DamagedHelmet.glb");
  LoadResult loaded = load_mesh_file(path);
  ASSERT_TRUE(std::holds_alternative<Mesh>(loaded));
  const Mesh& mesh = std::get<Mesh>(loaded);
  std::string err;
  WireMesh w = encode_wire_mesh(mesh, &err);
  ASSERT_TRUE(w.draco && !w.draco->empty()) << err;
  EXPECT_TRUE(err.empty()) << err;
  ASSERT_TRUE(w.look && !w.look->empty());
  const json look = glb_json(*w.look);
  const json file = glb_json(read(path));
  EXPECT_EQ(w.materials, file["materials"].size());
  ASSERT_EQ(look["materials"].size(), file["materials"].size());
  const json& mat = look["materials"][0];
  // The base colour is the paint; every other map the file's material reads stays.
  EXPECT_FALSE(mat["pbrMetallicRoughness"].contains("baseColorTexture"));
  for (const char* key : {"normalTexture", "occlusionTexture", "emissiveTexture"}) {
    ASSERT_TRUE(mat.contains(key)) << key;
    const size_t t = mat[key]["index"].get<size_t>();
    ASSERT_LT(t, look["textures"].size()) << key;
    ASSERT_LT(look["textures"][t]["source"].get<size_t>(), look["images"].size()) << key;
  }
  ASSERT_TRUE(mat["pbrMetallicRoughness"].contains("metallicRoughnessTexture"));
  EXPECT_EQ(look["images"].size(), file["images"].size() - 1) << "the base colour image stays out";
  EXPECT_FALSE(look.contains("meshes"));
  for (const json& im : look["images"]) EXPECT_EQ(im["mimeType"], "image/jpeg");
  // MESH: the positions and the file's normals and UVs, in world space.
  const json& attrs = look["extras"]["chameleon"]["attributes"];
  ASSERT_TRUE(attrs.contains("NORMAL") && attrs.contains("TEXCOORD_0"));
  DecodedAttributes d = decode_wire(*w.draco);
  ASSERT_TRUE(d.mesh);
  ASSERT_EQ(d.mesh->num_points(), mesh.positions.size());
  int nc = 0;
  const std::vector<float> n = d.values(attrs["NORMAL"].get<int>(), nc);
  ASSERT_EQ(nc, 3);
  // Authored normals point out of their faces (the node's rotation applied): face normals of the
  // loaded, world-space positions against the decoded corner normals.
  size_t agree = 0, faces = 0;
  for (const glm::uvec3& f : mesh.faces) {
    const glm::vec3 fn = glm::cross(mesh.positions[f.y] - mesh.positions[f.x], mesh.positions[f.z] - mesh.positions[f.x]);
    if (glm::length(fn) < 1e-12f) continue;
    ++faces;
    const glm::vec3 cn(n[3 * f.x], n[3 * f.x + 1], n[3 * f.x + 2]);
    agree += glm::dot(glm::normalize(fn), cn) > 0.5f;
  }
  std::printf("DamagedHelmet: LOOK %zu bytes, MESH %zu bytes; %zu of %zu faces' normals agree with their faces\n",
              w.look->size(), w.draco->size(), agree, faces);
  EXPECT_GT(agree, faces * 95 / 100);
  const std::vector<float> uv = d.values(attrs["TEXCOORD_0"].get<int>(), nc);
  ASSERT_EQ(nc, 2);
  const GltfSource::Primitive& sp = mesh.gltf->prims[0];
  auto gf = GltfFile::open(*mesh.gltf);
  ASSERT_TRUE(gf);
  auto data = (*gf)->primitive(sp.mesh, sp.prim);
  ASSERT_TRUE(data);
  const GltfAttribute& fuv = data->attributes.at("TEXCOORD_0");
  double worst = 0;
  for (uint32_t i = 0; i < sp.vertex_count; ++i)
    for (int k = 0; k < 2; ++k)
      worst = std::max(worst, std::abs(double(uv[2 * (sp.first_vertex + i) + k]) - fuv.values[2 * i + k]));
  EXPECT_LT(worst, 1e-4) << "the file's UVs, 16-bit";

  // Every browser decodes LOOK's images: past the pixel budget (their headers' sizes, 2048² each
  // here) they stay out, and so do the slots that read them.
  WireMesh small = encode_wire_mesh(mesh, &err, uint64_t(2048) * 2048 * 2);
  const json lean = glb_json(*small.look);
  EXPECT_EQ(lean["images"].size(), 2u);
  size_t slots = 0;
  for (const char* key : {"normalTexture", "occlusionTexture", "emissiveTexture"}) slots += lean["materials"][0].contains(key);
  slots += lean["materials"][0]["pbrMetallicRoughness"].contains("metallicRoughnessTexture");
  EXPECT_EQ(slots, 2u);
  EXPECT_LT(small.look->size(), w.look->size() * 3 / 4);
  EXPECT_FALSE(glb_json(*encode_wire_mesh(mesh, &err, 1000).look).contains("images"));
}

TEST(WireMesh, VertexColoursWhereThePrimitiveHasThemAndNoLookForOtherFormats) {
  LoadResult loaded = load_mesh_file(mesh_path("gltf/VertexColorTest.glb"));
  ASSERT_TRUE(std::holds_alternative<Mesh>(loaded));
  const Mesh& mesh = std::get<Mesh>(loaded);
  std::string err;
  WireMesh w = encode_wire_mesh(mesh, &err);
  const json look = glb_json(*w.look);
  const json& prims = look["extras"]["chameleon"]["prims"];
  ASSERT_EQ(prims.size(), mesh.gltf->prims.size());
  size_t with = 0;
  for (const json& p : prims) with += p["attributes"].value("COLOR_0", false);
  EXPECT_GT(with, 0u);
  EXPECT_LT(with, prims.size()) << "VertexColorTest has primitives without vertex colours";
  DecodedAttributes d = decode_wire(*w.draco);
  int nc = 0;
  const std::vector<float> c = d.values(look["extras"]["chameleon"]["attributes"]["COLOR_0"].get<int>(), nc);
  ASSERT_EQ(nc, 4);
  size_t coloured = 0;  // vertices of coloured primitives that are not white
  for (size_t g = 0; g < prims.size(); ++g) {
    const GltfSource::Primitive& sp = mesh.gltf->prims[g];
    for (uint32_t i = sp.first_vertex; i < sp.first_vertex + sp.vertex_count; ++i) {
      const bool white = c[4 * i] > 0.99f && c[4 * i + 1] > 0.99f && c[4 * i + 2] > 0.99f;
      if (!prims[g]["attributes"].value("COLOR_0", false)) EXPECT_TRUE(white) << "primitive " << g;
      else coloured += !white;
    }
  }
  EXPECT_GT(coloured, 0u);

  LoadResult bunny = load_mesh_file(mesh_path("bunny-npm-lowres.obj"));
  ASSERT_TRUE(std::holds_alternative<Mesh>(bunny));
  WireMesh b = encode_wire_mesh(std::get<Mesh>(bunny), &err);
  EXPECT_TRUE(b.look->empty());
  EXPECT_EQ(*b.draco, encode_draco(std::get<Mesh>(bunny), 16, &err)) << "positions alone, as before";
}

// Roughness and metalness painted on the Duck (its material: metallic 0, rough 1, no map):
// the painted primitive's material reads a metallic-roughness map through the atlas's UV set
// (factors 1, the Duck's own values baked in), the map holds the paint where the stroke went
// and the Duck's own values everywhere else; the unpainted primitive keeps the file's material.
TEST(SceneExport, PaintedRoughnessAndMetalnessBecomeTheMaterialsMap) {
  auto doc = open_document("gltf/Duck.glb");
  const Camera cam = view(*doc, "front", 640, 480);
  StrokeOp s = stroke(cam, line_points({250, 250}, {390, 250}, 20), 24, kRed);
  s.material.color = false;
  s.material.roughness = 0.1f;
  s.material.metalness = 1.0f;
  apply_ok(*doc, s);
  Result<std::string> glb = encode_scene_glb(export_input(*doc), {});
  ASSERT_TRUE(glb) << glb.error().reason;
  const json j = glb_json(*glb);
  const json* painted = nullptr;
  size_t plain = 0;
  for (const json& m : j["materials"]) {
    if (m["pbrMetallicRoughness"].contains("metallicRoughnessTexture")) painted = &m;
    else plain += m["pbrMetallicRoughness"].value("metallicFactor", 1.0) == 0.0;
  }
  ASSERT_TRUE(painted) << "no material reads the painted metallic-roughness map";
  EXPECT_EQ((*painted)["pbrMetallicRoughness"]["metallicFactor"], 1.0);
  EXPECT_EQ((*painted)["pbrMetallicRoughness"]["roughnessFactor"], 1.0);
  EXPECT_EQ((*painted)["pbrMetallicRoughness"]["metallicRoughnessTexture"]["texCoord"],
            (*painted)["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"])
      << "read through the atlas's UV set";
  EXPECT_GE(plain, 1u) << "the primitive the paint left keeps the Duck's own material";
  auto decoded = decode_png(texture_image(*glb, j, *painted, {"pbrMetallicRoughness", "metallicRoughnessTexture"}));
  ASSERT_TRUE(std::holds_alternative<Image>(decoded));
  const Image& mr = std::get<Image>(decoded);
  size_t paint = 0, own = 0, other = 0;
  for (const Rgba8& t : mr.pixels) {
    if (std::abs(int(t.g) - 26) <= 2 && t.b >= 253) ++paint;
    else if (t.g == 255 && t.b == 0) ++own;
    else if (t.a) ++other;
  }
  std::printf("Duck's metallic-roughness map: %zu texels painted (0.1, 1), %zu its own (1, 0), %zu between (edges)\n", paint, own, other);
  EXPECT_GT(paint, 500u);
  EXPECT_GT(own, 500u) << "faces re-projected beside the stroke keep the Duck's own values";
  EXPECT_LT(double(other), 0.1 * double(paint + own)) << "only the stroke's anti-aliased rim is in between";
}
