// The operations' names on the wire and in the store (PROTOCOL.md §4): one per Operation
// alternative, in OpKind's order.
#include <iterator>

#include "ops.h"

namespace chameleon {

namespace {
constexpr const char* kOpNames[] = {"stroke", "fill", "dunk", "undo", "redo", "boundary"};
static_assert(std::size(kOpNames) == std::variant_size_v<Operation>);
}  // namespace

const char* op_name(OpKind kind) { return kOpNames[size_t(kind)]; }

std::optional<OpKind> op_kind_named(std::string_view name) {
  for (size_t i = 0; i < std::size(kOpNames); ++i)
    if (name == kOpNames[i]) return OpKind(i);
  return std::nullopt;
}

}  // namespace chameleon
