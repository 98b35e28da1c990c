// The blob store on S3 (or anything that speaks its API: radosgw, s3rver in the tests), through
// libcurl, which signs requests with AWS Signature V4 itself (CURLOPT_AWS_SIGV4). Path-style
// addresses: ENDPOINT/BUCKET/PREFIX/KEY. Credentials from the environment, as AWS tools read them
// (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY; the address and region may come from
// AWS_ENDPOINT_URL(_S3) and AWS_REGION too). An object is durable once the PUT is answered 200.
//   --blobs 's3://BUCKET[/PREFIX]?endpoint=http://HOST:PORT[&region=us-east-1]'
#include <curl/curl.h>

#include <cstdlib>
#include <memory>
#include <mutex>

#include "blob_store.h"

namespace chameleon::store {

namespace {

size_t collect(char* data, size_t size, size_t n, void* out) {
  static_cast<std::string*>(out)->append(data, size * n);
  return size * n;
}

std::string query_value(const std::string& query, const std::string& name) {
  size_t at = 0;
  while (at <= query.size()) {
    const size_t end = std::min(query.find('&', at), query.size());
    const std::string part = query.substr(at, end - at);
    if (part.rfind(name + "=", 0) == 0) return part.substr(name.size() + 1);
    at = end + 1;
  }
  return {};
}

class S3BlobStore final : public BlobStore {
 public:
  S3BlobStore(std::string endpoint, std::string bucket, std::string prefix, std::string region, std::string user_pwd)
      : endpoint_(std::move(endpoint)), bucket_(std::move(bucket)), prefix_(std::move(prefix)),
        region_(std::move(region)), user_pwd_(std::move(user_pwd)), curl_(curl_easy_init()) {}
  ~S3BlobStore() override { curl_easy_cleanup(curl_); }

  // Reaches the bucket (HEAD); false + *error otherwise.
  bool check(std::string* error) {
    std::lock_guard lock(mu_);
    std::string body;
    const long code = request("HEAD", endpoint_ + "/" + bucket_, nullptr, &body, error);
    if (code == 200) return true;
    if (code > 0 && error) *error = describe() + ": the bucket answers HTTP " + std::to_string(code);
    return false;
  }

  bool put(const std::vector<std::pair<std::string, std::string>>& objects, std::string* error) override {
    std::lock_guard lock(mu_);
    for (const auto& [key, bytes] : objects) {
      if (!valid_key(key)) return fail(error, "bad object key '" + key + "'");
      std::string body;
      const long code = request("PUT", url(key), &bytes, &body, error);
      if (code != 200) return code > 0 ? fail(error, url(key) + ": HTTP " + std::to_string(code) + " " + body.substr(0, 200)) : false;
    }
    return true;
  }

  std::optional<std::string> get(const std::string& key, std::string* error) override {
    std::lock_guard lock(mu_);
    if (!valid_key(key)) return fail(error, "bad object key '" + key + "'"), std::nullopt;
    std::string body;
    const long code = request("GET", url(key), nullptr, &body, error);
    if (code == 200) return body;
    if (code > 0) fail(error, url(key) + ": " + (code == 404 ? std::string("no such object") : "HTTP " + std::to_string(code)));
    return std::nullopt;
  }

  bool remove(const std::vector<std::string>& keys, std::string* error) override {
    std::lock_guard lock(mu_);
    for (const std::string& key : keys) {
      if (!valid_key(key)) return fail(error, "bad object key '" + key + "'");
      std::string body;
      const long code = request("DELETE", url(key), nullptr, &body, error);
      if (code != 204 && code != 200 && code != 404) return code > 0 ? fail(error, url(key) + ": HTTP " + std::to_string(code)) : false;
    }
    return true;
  }

  bool exists(const std::string& key) override {
    std::lock_guard lock(mu_);
    std::string body;
    return valid_key(key) && request("HEAD", url(key), nullptr, &body, nullptr) == 200;
  }

  std::string describe() const override { return "s3://" + bucket_ + (prefix_.empty() ? "" : "/" + prefix_) + " at " + endpoint_; }

 private:
  std::string url(const std::string& key) const {
    return endpoint_ + "/" + bucket_ + "/" + (prefix_.empty() ? "" : prefix_ + "/") + key;
  }

  static bool fail(std::string* error, const std::string& why) {
    if (error) *error = why;
    return false;
  }

  // One signed request; the HTTP status, or 0 + *error when there was no answer.
  long request(const char* method, const std::string& u, const std::string* upload, std::string* body, std::string* error) {
    curl_easy_reset(curl_);
    curl_easy_setopt(curl_, CURLOPT_URL, u.c_str());
    const std::string sigv4 = "aws:amz:" + region_ + ":s3";
    curl_easy_setopt(curl_, CURLOPT_AWS_SIGV4, sigv4.c_str());
    curl_easy_setopt(curl_, CURLOPT_USERPWD, user_pwd_.c_str());
    curl_easy_setopt(curl_, CURLOPT_NOSIGNAL, 1L);
    curl_easy_setopt(curl_, CURLOPT_CONNECTTIMEOUT_MS, 5000L);
    curl_easy_setopt(curl_, CURLOPT_TIMEOUT_MS, 60000L);
    curl_easy_setopt(curl_, CURLOPT_WRITEFUNCTION, collect);
    curl_easy_setopt(curl_, CURLOPT_WRITEDATA, body);
    curl_slist* headers = curl_slist_append(nullptr, "x-amz-content-sha256: UNSIGNED-PAYLOAD");
    if (upload) {
      headers = curl_slist_append(headers, "Content-Type: application/octet-stream");
      curl_easy_setopt(curl_, CURLOPT_CUSTOMREQUEST, "PUT");
      curl_easy_setopt(curl_, CURLOPT_POSTFIELDS, upload->data());
      curl_easy_setopt(curl_, CURLOPT_POSTFIELDSIZE_LARGE, curl_off_t(upload->size()));
    } else if (std::string(method) == "HEAD") {
      curl_easy_setopt(curl_, CURLOPT_NOBODY, 1L);
    } else if (std::string(method) != "GET") {
      curl_easy_setopt(curl_, CURLOPT_CUSTOMREQUEST, method);
    }
    curl_easy_setopt(curl_, CURLOPT_HTTPHEADER, headers);
    const CURLcode rc = curl_easy_perform(curl_);
    curl_slist_free_all(headers);
    if (rc != CURLE_OK) {
      fail(error, u + ": " + curl_easy_strerror(rc));
      return 0;
    }
    long code = 0;
    curl_easy_getinfo(curl_, CURLINFO_RESPONSE_CODE, &code);
    return code;
  }

  std::string endpoint_, bucket_, prefix_, region_, user_pwd_;
  CURL* curl_;
  std::mutex mu_;
};

}  // namespace

std::unique_ptr<BlobStore> open_s3_blob_store(const std::string& location, std::string* error) {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
  auto fail = [&](const std::string& why) -> std::unique_ptr<BlobStore> {
    if (error) *error = why;
    return nullptr;
  };
  // s3://BUCKET[/PREFIX][?endpoint=URL&region=R]
  std::string rest = location.substr(5), query;
  if (const size_t q = rest.find('?'); q != std::string::npos) query = rest.substr(q + 1), rest = rest.substr(0, q);
  const size_t slash = rest.find('/');
  const std::string bucket = rest.substr(0, slash);
  std::string prefix = slash == std::string::npos ? std::string() : rest.substr(slash + 1);
  while (!prefix.empty() && prefix.back() == '/') prefix.pop_back();
  // The address and region: in the URI, else where AWS tools read them from the environment.
  auto env = [](const char* name) { const char* v = std::getenv(name); return std::string(v ? v : ""); };
  std::string endpoint = query_value(query, "endpoint");
  if (endpoint.empty()) endpoint = env("AWS_ENDPOINT_URL_S3");
  if (endpoint.empty()) endpoint = env("AWS_ENDPOINT_URL");
  std::string region = query_value(query, "region");
  if (region.empty()) region = env("AWS_REGION");
  if (region.empty()) region = env("AWS_DEFAULT_REGION");
  if (region.empty()) region = "us-east-1";
  while (!endpoint.empty() && endpoint.back() == '/') endpoint.pop_back();
  if (bucket.empty()) return fail(location + ": no bucket (s3://BUCKET[/PREFIX]?endpoint=URL)");
  if (endpoint.empty())
    return fail(location + ": give the service's address: ?endpoint=https://HOST[:PORT] (or AWS_ENDPOINT_URL)");
  if (!prefix.empty() && !BlobStore::valid_key(prefix)) return fail(location + ": bad prefix '" + prefix + "'");
  const char* id = std::getenv("AWS_ACCESS_KEY_ID");
  const char* secret = std::getenv("AWS_SECRET_ACCESS_KEY");
  if (!id || !secret || !*id || !*secret)
    return fail(location + ": set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY for the object store");
  auto s = std::make_unique<S3BlobStore>(endpoint, bucket, prefix, region, std::string(id) + ":" + secret);
  std::string why;
  if (!s->check(&why)) return fail(why);
  return s;
}

}  // namespace chameleon::store
