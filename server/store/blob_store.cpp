#include "blob_store.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <set>

namespace chameleon::store {

namespace fs = std::filesystem;

namespace {

std::string errno_text(const std::string& what) { return what + ": " + std::strerror(errno); }

bool write_all(int fd, const std::string& bytes) {
  size_t at = 0;
  while (at < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + at, bytes.size() - at);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    at += size_t(n);
  }
  return true;
}

bool sync_dir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return false;
  const bool ok = ::fsync(fd) == 0;
  ::close(fd);
  return ok;
}

class FileBlobStore final : public BlobStore {
 public:
  explicit FileBlobStore(std::string root) : root_(std::move(root)) {}

  bool put(const std::vector<std::pair<std::string, std::string>>& objects, std::string* error) override {
    std::set<std::string> dirs;
    for (const auto& [key, bytes] : objects) {
      if (!valid_key(key)) return fail(error, "bad object key '" + key + "'");
      const fs::path path = fs::path(root_) / key;
      std::error_code ec;
      fs::create_directories(path.parent_path(), ec);
      if (ec) return fail(error, path.parent_path().string() + ": " + ec.message());
      // Written beside and renamed: an object that exists is complete.
      const std::string tmp = path.string() + ".tmp";
      const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (fd < 0) return fail(error, errno_text(tmp));
      const bool ok = write_all(fd, bytes) && ::fsync(fd) == 0;
      const std::string why = ok ? std::string() : errno_text(tmp);
      ::close(fd);
      if (!ok) return fail(error, why);
      if (::rename(tmp.c_str(), path.c_str()) != 0) return fail(error, errno_text(path.string()));
      dirs.insert(path.parent_path().string());
    }
    for (const std::string& d : dirs)
      if (!sync_dir(d)) return fail(error, errno_text(d));
    return true;
  }

  std::optional<std::string> get(const std::string& key, std::string* error) override {
    if (!valid_key(key)) return fail(error, "bad object key '" + key + "'"), std::nullopt;
    const std::string path = (fs::path(root_) / key).string();
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return fail(error, errno_text(path)), std::nullopt;
    std::string out;
    char buf[65536];
    for (;;) {
      const ssize_t n = ::read(fd, buf, sizeof buf);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) {
        const std::string why = errno_text(path);
        ::close(fd);
        return fail(error, why), std::nullopt;
      }
      if (n == 0) break;
      out.append(buf, size_t(n));
    }
    ::close(fd);
    return out;
  }

  bool remove(const std::vector<std::string>& keys, std::string* error) override {
    for (const std::string& key : keys) {
      if (!valid_key(key)) return fail(error, "bad object key '" + key + "'");
      std::error_code ec;
      fs::remove(fs::path(root_) / key, ec);
      if (ec) return fail(error, (fs::path(root_) / key).string() + ": " + ec.message());
    }
    return true;
  }

  bool exists(const std::string& key) override {
    std::error_code ec;
    return valid_key(key) && fs::is_regular_file(fs::path(root_) / key, ec);
  }

  std::string describe() const override { return root_; }

 private:
  static bool fail(std::string* error, const std::string& why) {
    if (error) *error = why;
    return false;
  }
  std::string root_;
};

}  // namespace

bool BlobStore::valid_key(const std::string& key) {
  if (key.empty() || key.size() > 512 || key.front() == '/' || key.back() == '/') return false;
  if (key.find("..") != std::string::npos || key.find("//") != std::string::npos) return false;
  for (char c : key) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-' ||
                    c == '_' || c == '.' || c == '/';
    if (!ok) return false;
  }
  return true;
}

std::unique_ptr<BlobStore> BlobStore::open(const std::string& location, std::string* error) {
  if (location.empty()) {
    if (error) *error = "no blob store given (--blobs DIR)";
    return nullptr;
  }
  if (location.rfind("s3://", 0) == 0) return open_s3_blob_store(location, error);
  if (location.find("://") != std::string::npos) {
    if (error) *error = location + ": a blob store is a folder or s3://BUCKET[/PREFIX]?endpoint=URL";
    return nullptr;
  }
  std::error_code ec;
  fs::create_directories(location, ec);
  if (ec || !fs::is_directory(location, ec)) {
    if (error) *error = location + ": not a folder the server can create or use";
    return nullptr;
  }
  return std::make_unique<FileBlobStore>(fs::absolute(location).string());
}

}  // namespace chameleon::store
