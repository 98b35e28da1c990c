// Process-wide allocator setting for programs that paint (chameleon, benches, tests).
#pragma once
#include <malloc.h>

namespace chameleon {

// Patches and re-projection scratch are short-lived buffers of 0.1-30 MB. With glibc's defaults
// each is a fresh mmap that is page-faulted in and handed back on free, so a stroke spent more
// time in page faults than in rendering. Keep such blocks on the heap and the heap's top
// untrimmed up to 64 MiB: freed patch memory is reused by the next stroke.
inline void tune_allocator() {
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  mallopt(M_TRIM_THRESHOLD, 64 << 20);
}

}  // namespace chameleon
