// Process-wide heap policy for the voxcast executables.
#ifndef VOXCAST_COMMON_BASE_HEAP_H_
#define VOXCAST_COMMON_BASE_HEAP_H_

#include <malloc.h>

namespace voxcast {

// Keeps freed memory in the process for reuse instead of handing it back to the kernel.
// Frames, bricks and KeyImages are allocated at the same sizes over and over (one output
// image per frame, one scratch buffer per batch); with glibc's defaults every allocation
// above the mmap threshold is a fresh mapping whose pages fault on first touch, and on
// virtual machines those faults cost more than the frame's arithmetic (a 512x512 RGBA float
// image: about 1000 faults, 12 ms measured on the project's VM). The heap then stays at its
// peak, as with tcmalloc or jemalloc. Call once, first thing in main.
inline void RetainFreedMemory() {
  mallopt(M_MMAP_THRESHOLD, 512 << 20);  // blocks below 512 MiB come from the heap
  mallopt(M_TRIM_THRESHOLD, 1 << 30);    // and the heap top is not trimmed below 1 GiB free
}

// Hands the heap's free pages back to the kernel (all arenas). RetainFreedMemory keeps them
// for the next frame of the same size; after a request far larger than the usual ones (a
// render of many megapixels, an ingest, an encode job) that would pin its peak for the life
// of the process, so such requests call this when they are done.
inline void ReturnFreedMemory() { malloc_trim(0); }

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_HEAP_H_
