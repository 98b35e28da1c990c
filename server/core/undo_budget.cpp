// The undo budget (DocumentOptions::undo_bytes): patches only undo / redo can reach are kept in
// memory within a byte budget; past it they leave memory and are read back on demand, or the
// oldest undo steps are dropped.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "document.h"
#include "face_geometry.h"

namespace chameleon {

// ---------------------------------------------------------------------------------------------
// Memory for history (DocumentOptions::undo_bytes).

size_t Document::undo_depth(UserId user) const {
  auto it = undo_.find(user);
  return it == undo_.end() ? 0 : it->second.size();
}

bool Document::make_resident(PatchId id) {
  auto it = evicted_.find(id);
  if (it == evicted_.end()) return patches_.count(id) > 0;
  PatchPtr p = patch_source_ ? patch_source_(id) : nullptr;
  if (!p || p->id != id || p->image.empty()) return false;
  evicted_.erase(it);
  insert_patch(std::move(p));
  return true;
}

size_t Document::held_only_bytes(std::vector<PatchId>* held_only) const {
  std::unordered_set<PatchId> shown{base_patch_, texture_patch_};
  shown.insert(import_patches_.begin(), import_patches_.end());
  for (uint32_t f = 0; f < entries_.size(); ++f)
    if (!retired(f)) shown.insert(entries_[f].patch);
  size_t bytes = 0;
  for (PatchId id : reachable_patches()) {
    if (shown.count(id)) continue;
    auto it = patches_.find(id);
    if (it == patches_.end()) continue;  // evicted already
    bytes += patch_bytes(*it->second);
    if (held_only) held_only->push_back(id);
  }
  return bytes;
}

UndoBudgetResult Document::enforce_undo_budget() {
  UndoBudgetResult r;
  const size_t budget = options_.undo_bytes;
  // Every resident byte not shown by a face is either held by undo / redo or collectable: a
  // cheap upper bound that needs no walk while memory is within budget.
  // Between looks, memory growth triggers one; so does every 32nd operation (a dunk or a big
  // undo turns shown patches into held ones without growing memory).
  if (budget == 0 || resident_bytes_ <= budget) return r;
  if (resident_bytes_ < next_budget_check_ && ++ops_since_budget_check_ < 32) return r;
  ops_since_budget_check_ = 0;
  std::vector<PatchId> held;
  size_t bytes = held_only_bytes(&held);
  // Shown patches are the rest of what is resident: look again only once memory has grown by
  // an eighth of the budget past this point (the walk over history is not free).
  next_budget_check_ = resident_bytes_ + budget / 8;
  if (bytes <= budget) return r;
  const size_t target = budget - budget / 4;  // some headroom, so this runs now and then
  if (patch_source_) {
    // Oldest first (ids grow with time): they are the least likely to be undone back to.
    std::sort(held.begin(), held.end());
    for (PatchId id : held) {
      if (bytes <= target) break;
      auto it = patches_.find(id);
      const size_t b = patch_bytes(*it->second);
      evicted_.emplace(id, b);
      erase_patch(it);
      bytes -= b;
      r.evicted.push_back(id);
    }
    next_budget_check_ = resident_bytes_ + budget / 8;
    // History must not keep the pixels alive either.
    std::sort(r.evicted.begin(), r.evicted.end());
    for (Delta& d : history_)
      std::erase_if(d.new_patches, [&](const PatchPtr& p) { return std::binary_search(r.evicted.begin(), r.evicted.end(), p->id); });
    return r;
  }
  // No store to read them back from: the oldest undo steps (over all users) go, then redo
  // steps, until what they held is within the target.
  std::unordered_map<UserId, size_t> depth_before;
  for (const auto& [user, stack] : undo_) depth_before[user] = stack.size();
  // Undone operations nobody can redo any more go first: they only let other undos look
  // through them (without_undone), so an undo may then bring back what they had painted.
  if (bytes > target) {
    std::set<uint64_t> redoable;
    for (const auto& [user, stack] : redo_) redoable.insert(stack.begin(), stack.end());
    if (std::erase_if(undone_, [&](uint64_t s) { return !redoable.count(s); }) > 0) {
      std::vector<PatchId> gone = collect_garbage();
      r.collected.insert(r.collected.end(), gone.begin(), gone.end());
      bytes = held_only_bytes();
    }
  }
  while (bytes > target) {
    size_t total = 0;
    for (const auto& [user, stack] : undo_) total += stack.size();
    for (const auto& [user, stack] : redo_) total += stack.size();
    if (total == 0) break;
    // Drop about a tenth of the remaining steps at a time, oldest seq first.
    size_t drop = std::max<size_t>(1, total / 10);
    while (drop-- > 0) {
      std::vector<uint64_t>* oldest = nullptr;
      for (auto* stacks : {&undo_, &redo_})
        for (auto& [user, stack] : *stacks)
          if (!stack.empty() && (!oldest || stack.front() < oldest->front())) oldest = &stack;
      if (!oldest) break;
      oldest->erase(oldest->begin());
    }
    std::vector<PatchId> gone = collect_garbage();
    r.collected.insert(r.collected.end(), gone.begin(), gone.end());
    bytes = held_only_bytes();
  }
  next_budget_check_ = resident_bytes_ + budget / 8;
  for (const auto& [user, before] : depth_before)
    if (undo_depth(user) < before) r.undo_depth.emplace_back(user, undo_depth(user));
  std::sort(r.undo_depth.begin(), r.undo_depth.end());
  return r;
}

}  // namespace chameleon
