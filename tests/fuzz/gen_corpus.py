#!/usr/bin/env python3
"""Writes the seed corpora under tests/fuzz/corpus/<harness>/ (all made here, except the Draco box
taken from ../shared/meshes/gltf/Box-draco.glb when present: Cesium, CC BY 4.0).
Re-run after changing it: python3 tests/fuzz/gen_corpus.py"""
import base64, json, os, struct, sys, zlib

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "corpus")
BOX = os.path.join(HERE, "..", "..", "..", "shared", "meshes", "gltf", "Box-draco.glb")


def put(harness, name, data):
    d = os.path.join(OUT, harness)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


# ---------------------------------------------------------------- protocol
IDENT = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, -3, 1]
PROJ = [1.299, 0, 0, 0, 0, 1.732, 0, 0, 0, 0, -1.002, -1, 0, 0, -0.2002, 0]
CAM = {"view": IDENT, "proj": PROJ, "width": 640, "height": 480}
C = lambda o: json.dumps(o, separators=(",", ":"))
put("fuzz_protocol", "stroke.json", C({"op": "stroke", "camera": CAM, "points": [[100, 100], [120.5, 130], [140, 90]],
                                       "radius": 12, "color": "#ff8000", "opacity": 0.5, "laser": False}))
put("fuzz_protocol", "stroke_laser.json", C({"op": "stroke", "camera": CAM, "points": [[320, 240]], "radius": 4096,
                                             "color": "#00FF7f", "laser": True}))
put("fuzz_protocol", "fill.json", C({"op": "fill", "camera": CAM, "point": [3, 4], "color": "#102030"}))
put("fuzz_protocol", "dunk.json", C({"op": "dunk", "color": "#000000", "extra": {"a": [1, 2]}}))
put("fuzz_protocol", "undo.json", C({"op": "undo"}))
put("fuzz_protocol", "redo.json", C({"op": "redo", "user": None}))
put("fuzz_protocol", "boundary.json", C({"op": "boundary", "edges": [[0, 1], [2, 3.0], [4294967295, 0]], "on": False}))
put("fuzz_protocol", "pick.json", C({"op": "pick", "camera": CAM, "point": [320.5, 240.5]}))
put("fuzz_protocol", "camera.json", C(CAM))
put("fuzz_protocol", "envelope_op.json", C({"type": "op", "id": 7, "op": {"op": "fill", "camera": CAM, "point": [1, 1],
                                                                         "color": "#abcdef"}}))
put("fuzz_protocol", "envelope_pick.json", C({"type": "pick", "id": "p1", "camera": CAM, "point": [0, 0]}))
put("fuzz_protocol", "presence.json", C({"type": "presence", "name": "Ann", "color": "#123456", "cursor": [0.5, 1, -2]}))
put("fuzz_protocol", "bad_numbers.json", '{"op":"stroke","camera":{"view":[1e300,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1],'
    '"proj":[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1],"width":16385,"height":0.5},"points":[[1e999,-1e6]],"radius":-0.0}')
put("fuzz_protocol", "unicode.json", '{"op":"dunk","color":"#ff\\u00e9\\ud83d\\ude00","name":"\\u0000"}')
put("fuzz_protocol", "deep.json", "[" * 600 + "]" * 600)

# ---------------------------------------------------------------- OBJ
put("fuzz_obj", "quad_groups.obj", """# two groups, a quad and a triangle, no MTL
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0.5 0.5 1
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
g base
s 1
f 1/1/1 2/2/1 3/3/1 4/4/1
g top
usemtl red
f 1//1 2//1 5//1
""")
put("fuzz_obj", "negative.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0.5 0.5\nvt 1 1\nf -4 -3 -2\n"
    "f -3/-1 -1/-2 -2/-1\ng pent\nv 2 2 0\nf 1 2 4 3 -1\n")
put("fuzz_obj", "mtllib.obj", "mtllib missing.mtl\nusemtl skin\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0 1.0\r\n"
    "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
put("fuzz_obj", "continuation.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 \\\n 3\n")
put("fuzz_obj", "bad.obj", "v 1e39 0 0\nv nan 0 0\nv 0 0\nf 1 2 9\nf 0 1 2\nf 1/2/3/4 2 3\n")

# ---------------------------------------------------------------- PLY
def ply_header(fmt, nv, face_elem, nf, face_prop="property list uchar int vertex_indices", extra=""):
    return (f"ply\nformat {fmt} 1.0\ncomment made by gen_corpus.py\n{extra}element vertex {nv}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element {face_elem} {nf}\n{face_prop}\nend_header\n")

V4 = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
put("fuzz_ply", "ascii_quad.ply", ply_header("ascii", 4, "face", 2) +
    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n3 0 2 3\n")
put("fuzz_ply", "ascii_strips.ply", ply_header("ascii", 4, "tristrips", 1, "property list int int vertex_indices") +
    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n6 0 1 3 2 -1 0\n")
b = ply_header("binary_little_endian", 4, "face", 2, extra="obj_info binary test\n").encode()
b += b"".join(struct.pack("<3f", *v) for v in V4)
b += struct.pack("<B3i", 3, 0, 1, 2) + struct.pack("<B3i", 3, 0, 2, 3)
put("fuzz_ply", "binary_le.ply", b)
hdr = ("ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
       "property double z\nproperty uchar red\nelement face 1\nproperty list uchar ushort vertex_index\n"
       "property short flags\nend_header\n").encode()
b = hdr + b"".join(struct.pack(">3dB", *v, 200) for v in V4) + struct.pack(">B4Hh", 4, 0, 1, 2, 3, -1)
put("fuzz_ply", "binary_be_double.ply", b)
b = ply_header("binary_little_endian", 4, "tristrips", 1, "property list int int vertex_indices").encode()
b += b"".join(struct.pack("<3f", *v) for v in V4) + struct.pack("<i6i", 6, 0, 1, 3, 2, -1, 1)
put("fuzz_ply", "binary_strips.ply", b)

# ---------------------------------------------------------------- STL
put("fuzz_stl", "ascii.stl", """solid tiny
facet normal 0 0 1
  outer loop
    vertex 0 0 0
    vertex 1 0 0
    vertex 0 1 0
  endloop
endfacet
facet normal 0 0 -1
 outer loop
  vertex 0 0 0
  vertex 0 1 0
  vertex -1e-3 2.5E+0 1
 endloop
endfacet
endsolid tiny
""")
tris = [((0, 0, 1), (0, 0, 0), (1, 0, 0), (0, 1, 0)), ((0, 0, 1), (1, 0, 0), (1, 1, 0), (0, 1, 0))]
b = b"binary stl from gen_corpus.py".ljust(80, b" ") + struct.pack("<I", len(tris))
b += b"".join(struct.pack("<12fH", *[c for v in t for c in v], 0) for t in tris)
put("fuzz_stl", "binary.stl", b)
# Binary STL whose header starts with "solid" (must not be taken for ASCII).
put("fuzz_stl", "binary_solid.stl", b"solid but binary".ljust(80, b"\0") + b[80:])

# ---------------------------------------------------------------- glTF / GLB
def png_rgba(w, h, rgba):
    raw = b"".join(b"\0" + bytes(rgba) * w for _ in range(h))
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)) +
            chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def pad4(b, fill=b"\0"):
    return b + fill * (-len(b) % 4)


def glb(doc, binchunk):
    js = pad4(json.dumps(doc, separators=(",", ":")).encode(), b" ")
    body = struct.pack("<I4s", len(js), b"JSON") + js
    if binchunk is not None:
        binchunk = pad4(binchunk)
        body += struct.pack("<I4s", len(binchunk), b"BIN\0") + binchunk
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


pos = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
uv = struct.pack("<6f", 0, 0, 1, 0, 0, 1)
idx = pad4(struct.pack("<3H", 0, 1, 2))
png = png_rgba(2, 2, (255, 0, 0, 255))
binbuf = pos + uv + idx + pad4(png)
tri_doc = {
    "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
    "nodes": [{"children": [1], "translation": [1, 2, 3], "rotation": [0, 0, 0.7071, 0.7071], "scale": [2, 2, 2]},
              {"mesh": 0, "name": "tri", "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}],
    "meshes": [{"name": "tri", "primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2,
                                               "material": 0, "mode": 4}]}],
    "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 0}}}],
    "textures": [{"source": 0}], "images": [{"bufferView": 3, "mimeType": "image/png"}],
    "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
        {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"},
        {"bufferView": 2, "componentType": 5123, "count": 3, "type": "SCALAR"}],
    "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                    {"buffer": 0, "byteOffset": 36, "byteLength": 24},
                    {"buffer": 0, "byteOffset": 60, "byteLength": 6},
                    {"buffer": 0, "byteOffset": 68, "byteLength": len(png)}],
    "buffers": [{"byteLength": len(binbuf)}],
}
put("fuzz_gltf", "triangle_textured.glb", glb(tri_doc, binbuf))

# Non-indexed triangle strip with interleaved (strided) positions and a sparse accessor.
quad = struct.pack("<12f", 0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0)
strided = b"".join(quad[i * 12:(i + 1) * 12] + b"\0" * 4 for i in range(4))
sparse_idx = struct.pack("<2B", 3, 0) + b"\0\0"
sparse_val = struct.pack("<3f", 2, 2, 0)
buf2 = strided + sparse_idx + sparse_val
strip_doc = {
    "asset": {"version": "2.0"}, "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}],
    "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 5}, {"attributes": {"POSITION": 0}, "mode": 6}]}],
    "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                   "sparse": {"count": 1, "indices": {"bufferView": 1, "componentType": 5121},
                              "values": {"bufferView": 2}}}],
    "bufferViews": [{"buffer": 0, "byteLength": 64, "byteStride": 16},
                    {"buffer": 0, "byteOffset": 64, "byteLength": 1},
                    {"buffer": 0, "byteOffset": 68, "byteLength": 12}],
    "buffers": [{"byteLength": len(buf2)}],
}
put("fuzz_gltf", "strip_sparse.glb", glb(strip_doc, buf2))

# .gltf JSON with the buffer as a data: URI (no external file).
data_doc = json.loads(json.dumps(tri_doc))
del data_doc["materials"], data_doc["textures"], data_doc["images"]
del data_doc["meshes"][0]["primitives"][0]["material"]
data_doc["bufferViews"] = data_doc["bufferViews"][:3]
data_doc["buffers"] = [{"byteLength": 66, "uri": "data:application/octet-stream;base64," +
                        base64.b64encode(binbuf[:66]).decode()}]
put("fuzz_gltf", "triangle_datauri.gltf", json.dumps(data_doc, indent=1))
put("fuzz_gltf", "external_uri.gltf", C({"asset": {"version": "2.0"}, "buffers": [{"byteLength": 36, "uri": "../../etc/passwd"}],
                                         "bufferViews": [{"buffer": 0, "byteLength": 36}],
                                         "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
                                         "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
                                         "nodes": [{"mesh": 0}]}))

draco = None
if os.path.exists(BOX):
    box = open(BOX, "rb").read()
    put("fuzz_gltf", "Box-draco.glb", box)
    # The KHR_draco_mesh_compression bufferView holds a raw Draco bitstream.
    jl = struct.unpack_from("<I", box, 12)[0]
    doc = json.loads(box[20:20 + jl])
    binoff = 20 + jl + 8
    for m in doc["meshes"]:
        for p in m["primitives"]:
            ext = p.get("extensions", {}).get("KHR_draco_mesh_compression")
            if ext:
                bv = doc["bufferViews"][ext["bufferView"]]
                o = binoff + bv.get("byteOffset", 0)
                draco = box[o:o + bv["byteLength"]]
    if draco:
        put("fuzz_gltf", "box.drc", draco)
else:
    print("note: %s not found, Draco seeds skipped" % BOX, file=sys.stderr)

# ---------------------------------------------------------------- wire (binary messages)
def header(kind, seq, a, b):
    return b"CH" + bytes([1, kind]) + struct.pack("<3I", seq, a, b)


faces = [(0, 1, (0, 0, 1, 0, 0, 1), (1, 1, 1)), (5, 2, (0.5, 0.5, 0.75, 0.5, 0.5, 0.75), (1, 2, 0.5))]
n = len(faces)
msg = header(3, 42, n, 1)
msg += b"".join(struct.pack("<I", f[0]) for f in faces) + b"".join(struct.pack("<I", f[1]) for f in faces)
msg += b"".join(struct.pack("<6f", *f[2]) for f in faces) + b"".join(struct.pack("<3f", *f[3]) for f in faces)
put("fuzz_wire", "faces.bin", msg)
put("fuzz_wire", "faces_empty.bin", header(3, 1, 0, 0))
put("fuzz_wire", "patch.bin", header(2, 7, 3, 2 | (2 << 16)) + png)
put("fuzz_wire", "patch_grey16.bin", header(2, 8, 4, 1 | (1 << 16)) + png_rgba(1, 1, (1, 2, 3, 4)))
if draco:
    put("fuzz_wire", "mesh.bin", header(1, 0, 12, 24) + draco)
