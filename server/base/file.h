// Whole files, read and written at once: the server's one reader and writer of files (meshes and
// textures given by path, the client's static files, the CLI's inputs and outputs).
#pragma once
#include <string>
#include <string_view>

#include "error.h"

namespace chameleon {

// The file's bytes, or Error{"not_found" | "unreadable", reason} (the reason is the system's,
// without the path: callers name the file their own way).
Result<std::string> read_file(const std::string& path);
// The same, for callers that report "PATH: reason" (`error`, when given).
bool read_file(const std::string& path, std::string& out, std::string* error = nullptr);
// Writes (replacing) the file; false and "PATH: reason" in `error` on failure.
bool write_file(const std::string& path, std::string_view bytes, std::string* error = nullptr);

}  // namespace chameleon
