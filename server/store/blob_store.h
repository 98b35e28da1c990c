// Where a shared store keeps patch PNGs (PROTOCOL.md §9.10): objects under keys, written before
// the delta that names them commits. The filesystem version is a folder every server can reach;
// a key is "DOC/EPOCH-SEQ.pngs" (one delta's patches), so a stale owner never overwrites the new
// owner's objects. Also on S3 (s3_blob_store.cpp).
#pragma once
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace chameleon::store {

class BlobStore {
 public:
  virtual ~BlobStore() = default;
  // Writes every object, durable when it returns true (each file and its folder synced).
  virtual bool put(const std::vector<std::pair<std::string, std::string>>& objects, std::string* error) = 0;
  // nullopt + *error when the object is missing or unreadable.
  virtual std::optional<std::string> get(const std::string& key, std::string* error) = 0;
  // Missing objects are not an error.
  virtual bool remove(const std::vector<std::string>& keys, std::string* error) = 0;
  virtual bool exists(const std::string& key) = 0;
  virtual std::string describe() const = 0;

  // "DIR" (a folder, created if need be) or "s3://BUCKET[/PREFIX]?endpoint=URL[&region=R]"
  // (s3_blob_store.cpp); null + *error otherwise.
  static std::unique_ptr<BlobStore> open(const std::string& location, std::string* error);
  // A key's characters: letters, digits, '-', '_', '.', one '/' between parts, never "..".
  static bool valid_key(const std::string& key);
};

std::unique_ptr<BlobStore> open_s3_blob_store(const std::string& location, std::string* error);

}  // namespace chameleon::store
