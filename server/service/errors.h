// What the service answers when a request fails. Transport-free: net maps each code to an
// HTTP status (server_beast.cpp); the name is the "code" of the JSON error body. A ServiceError
// is the server's one error shape (chameleon::Error, server/base/error.h) with its code typed.
#pragma once
#include <string>

#include "error.h"

namespace chameleon::service {

enum class ErrorCode {
  bad_request,
  bad_mesh,
  too_large,  // over a limit the server sets (HTTP 413); the reason names it
  not_found,
  forbidden,
  unavailable,
  internal,
  export_failed,
  not_implemented
};

inline const char* code_name(ErrorCode c) {
  switch (c) {
    case ErrorCode::bad_request: return "bad_request";
    case ErrorCode::bad_mesh: return "bad_mesh";
    case ErrorCode::too_large: return "too_large";
    case ErrorCode::not_found: return "not_found";
    case ErrorCode::forbidden: return "forbidden";
    case ErrorCode::unavailable: return "unavailable";
    case ErrorCode::internal: return "internal";
    case ErrorCode::export_failed: return "export_failed";
    case ErrorCode::not_implemented: return "not_implemented";
  }
  return "internal";
}

struct ServiceError {
  ErrorCode code = ErrorCode::internal;
  std::string reason;
  Error to_error() const { return Error{code_name(code), reason}; }
  operator Error() const { return to_error(); }
};

}  // namespace chameleon::service
