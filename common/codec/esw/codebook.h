// Codebook training for the ESW codec's vector quantizers (thesis §3.3, after Schneider and
// Westermann 2003): an initial codebook by principal-component splitting, refined by LBG
// (Linde, Buzo and Gray 1980) iterations whose nearest-codeword search is restricted to the
// k codewords nearest a vector's current one and uses partial distance search.
#ifndef VOXCAST_COMMON_CODEC_ESW_CODEBOOK_H_
#define VOXCAST_COMMON_CODEC_ESW_CODEBOOK_H_

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"

namespace voxcast::esw {

struct CodebookOptions {
  int size = 1024;          // codewords: 256..4096 (8- to 12-bit indices) in the thesis
  int lbg_iterations = 0;   // refinement iterations, 0..5 in the thesis's experiments
  int neighbours = 8;       // k of the restricted search
  int power_iterations = 12;  // for each split's principal axis
};

struct Codebook {
  int dimension = 0;
  std::vector<float> codewords;  // size() x dimension
  int size() const { return dimension ? static_cast<int>(codewords.size() / dimension) : 0; }
  const float* operator[](int i) const { return &codewords[static_cast<size_t>(i) * dimension]; }
};

struct TrainingResult {
  Codebook codebook;
  std::vector<uint32_t> assignment;  // codeword index of every training vector
  // Mean squared error per component after each stage: [0] after PCA splitting, then one
  // entry per LBG iteration (non-increasing).
  std::vector<double> mse;
};

// `vectors`: count x dimension, row-major. The codebook has min(size, number of distinct
// vectors reachable by splitting) codewords; a set with at most `size` distinct vectors is
// represented exactly. InvalidArgument for an empty set or bad options.
absl::StatusOr<TrainingResult> TrainCodebook(const std::vector<float>& vectors, int dimension,
                                             const CodebookOptions& options);

// Index of the nearest codeword by full search (the decoder never searches; this is for
// encoding vectors that did not take part in training, and for tests).
int NearestCodeword(const Codebook& codebook, const float* vector);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_CODEBOOK_H_
