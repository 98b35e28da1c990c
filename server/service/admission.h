// What one operation may cost before it is queued (Limits: max_viewport_pixels,
// max_brush_pixels). Every operation runs whole on its document's GL worker, so one that would
// hold the worker for long is refused here, with the limit named, and never reaches the queue:
// the worst an operation can delay the next document's is bounded by these numbers.
#pragma once
#include <optional>
#include <string>

#include "ops.h"
#include "options.h"

namespace chameleon::service {

// Screen pixels a stroke's brush sweeps: 2 x the largest radius x the centre line's length,
// plus a disc at each end (each mirrored copy counts again).
double brush_pixels(const StrokeOp& s);

// nullopt when `op` is within `limits`; else the reason ("over_limit" on the wire).
std::optional<std::string> over_cost(const Operation& op, const Limits& limits);
std::optional<std::string> over_cost(const Camera& camera, const Limits& limits);

}  // namespace chameleon::service
