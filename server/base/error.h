// The server's one error shape (README "Errors"): a code a program branches on ("bad_mesh",
// "too_large", "nothing_to_undo", ...; PROTOCOL.md §7 lists those clients see) and a reason a
// person reads. Loaders, the store, the exporter, the engine and the service all fail with it, and
// the protocol writes it as the one error envelope, so an error keeps its code from where it
// happens to the client. Result<T> is a value or the Error that prevented it (std::expected's
// shape; C++20 has no std::expected).
#pragma once
#include <cassert>
#include <string>
#include <utility>
#include <variant>

namespace chameleon {

struct Error {
  std::string code;
  std::string reason;
  friend bool operator==(const Error&, const Error&) = default;
};

template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}
  Result(Error error) : v_(std::move(error)) {}
  bool has_value() const { return v_.index() == 0; }
  explicit operator bool() const { return has_value(); }
  T& value() & {
    assert(has_value());
    return std::get<0>(v_);
  }
  const T& value() const& {
    assert(has_value());
    return std::get<0>(v_);
  }
  T&& value() && {
    assert(has_value());
    return std::get<0>(std::move(v_));
  }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  const Error& error() const {
    assert(!has_value());
    return std::get<1>(v_);
  }

 private:
  std::variant<T, Error> v_;
};

}  // namespace chameleon
