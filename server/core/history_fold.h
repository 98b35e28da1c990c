// The history fold (docs/painting.md "Memory for history"; the paper's "unlimited undo" kept bounded): an
// operation no undo / redo stack holds is never undone or redone again (it cannot return to a
// stack), so its face changes matter only as the record of the current state. Such an operation
// keeps the change of face f only where the next operation that sets f is held (its `before`
// must stay exact) or there is none (the change is the current state). The document trims its
// history by this rule (Document::trim_history) and the store folds its stored deltas by it
// (store::plan_compaction), so memory and storage stay bounded by the undo depth, not by the
// length of the painting.
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

#include "document.h"

namespace chameleon {

// For each operation of `history` (in seq order), the indices of the face changes it keeps, in
// its order (indices, not copies: a trim compacts the history in place). An operation in `held`
// (sorted seqs) keeps all of them and gets an empty list here (nothing of it folds).
// `face_count`: the document's face count (a change of a face past it is dropped).
std::vector<std::vector<uint32_t>> fold_history(const std::vector<Delta>& history, const std::vector<uint64_t>& held,
                                                size_t face_count);

}  // namespace chameleon
