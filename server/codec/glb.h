// The GLB container (glTF 2.0 binary): a 12-byte header, the JSON chunk padded with spaces, and
// a BIN chunk padded with zeros when there is one. Written by hand (the export, the live LOOK).
#pragma once
#include <cstdint>
#include <string>
#include <string_view>

namespace chameleon {

// Empty when the container would be over 4 GiB.
inline std::string glb_container(std::string js, std::string_view bin) {
  while (js.size() % 4) js += ' ';
  const size_t bin_padded = (bin.size() + 3) & ~size_t(3);
  const uint64_t total = 12 + 8 + js.size() + (bin.empty() ? 0 : 8 + bin_padded);
  if (total > 0xFFFFFFFFull) return {};
  std::string out;
  out.reserve(size_t(total));
  auto u32 = [&](uint32_t v) {
    for (int i = 0; i < 4; ++i) out += char((v >> (8 * i)) & 0xFF);
  };
  u32(0x46546C67u);  // "glTF"
  u32(2);
  u32(uint32_t(total));
  u32(uint32_t(js.size()));
  u32(0x4E4F534Au);  // "JSON"
  out += js;
  if (!bin.empty()) {
    u32(uint32_t(bin_padded));
    u32(0x004E4942u);  // "BIN\0"
    out += bin;
    out.append(bin_padded - bin.size(), '\0');
  }
  return out;
}

}  // namespace chameleon
