// Whole files (file.h).
#include "file.h"

#include <cerrno>
#include <cstring>
#include <fstream>

namespace chameleon {

Result<std::string> read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Error{errno == ENOENT ? "not_found" : "unreadable", std::strerror(errno)};
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (size < 0) return Error{"unreadable", "cannot determine size"};
  in.seekg(0, std::ios::beg);
  std::string out(size_t(size), '\0');
  if (size > 0 && !in.read(out.data(), size)) return Error{"unreadable", "read error"};
  return out;
}

bool read_file(const std::string& path, std::string& out, std::string* error) {
  Result<std::string> r = read_file(path);
  if (!r) {
    if (error) *error = path + ": " + r.error().reason;
    return false;
  }
  out = std::move(*r);
  return true;
}

bool write_file(const std::string& path, std::string_view bytes, std::string* error) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (f) f.write(bytes.data(), std::streamsize(bytes.size()));
  if (!f) {
    if (error) *error = path + ": " + std::strerror(errno);
    return false;
  }
  return true;
}

}  // namespace chameleon
