// Sparse copies of encoded files for the unit-plan tests (unit_plan_test, the golden files'
// test): a file's planned units, and nothing else, at their offsets.
#ifndef VOXCAST_TESTS_TESTING_SPARSE_COPY_H_
#define VOXCAST_TESTS_TESTING_SPARSE_COPY_H_

#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "common/codec/container/sparse_source.h"
#include "common/codec/container/unit.h"
#include "common/volume/study.h"

namespace voxcast::testing {

// A sparse copy of `file` holding `units`, but not units[skip]; units[corrupt] with one
// byte flipped.
inline std::unique_ptr<container::SparseSource> Sparse(const std::string& file,
                                                       const std::vector<container::PlannedUnit>& units,
                                                       int skip = -1, int corrupt = -1) {
  auto s = std::make_unique<container::SparseSource>(file.size(), "sparse.test");
  for (int i = 0; i < static_cast<int>(units.size()); ++i) {
    if (i == skip) continue;
    std::string b = file.substr(units[i].offset, units[i].bytes);
    if (i == corrupt) b[b.size() / 2] ^= 0x10;
    EXPECT_TRUE(s->Add(units[i].offset, b).ok()) << units[i].what;
  }
  return s;
}

inline std::vector<container::PlannedUnit> Concat(std::vector<container::PlannedUnit> a,
                                                  const std::vector<container::PlannedUnit>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

// Frame 0 of `a` and `b` holds the same voxels (and both have the same dims and type).
inline bool SameVoxels(const Study& a, const Study& b) {
  return a.dims() == b.dims() && a.type() == b.type() &&
         std::memcmp(a.FrameBytesView(0).data(), b.FrameBytesView(0).data(), a.FrameBytes()) == 0;
}

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_SPARSE_COPY_H_
