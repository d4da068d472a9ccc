// Fuzz target for every volume reader behind LoadStudy (NRRD, NIfTI, MetaImage, NumPy,
// DICOM through DCMTK/OpenJPEG). The first input byte picks the file name extension, the
// rest is the file. A reader may refuse the input; it must never crash, hang, or return a
// study that breaks the model's invariants.
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "common/volume/volume_io.h"

namespace {

const char* const kExtensions[] = {".nrrd", ".nii", ".nii.gz", ".mha", ".dcm", ".npy", ".npz", ".bin"};

std::string ScratchPath(const char* ext) {
  static const std::string dir = [] {
    const char* t = std::getenv("TMPDIR");
    return std::string(t && *t ? t : "/tmp");
  }();
  return dir + "/voxcast_fuzz_" + std::to_string(getpid()) + ext;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const char* ext = kExtensions[data[0] % (sizeof(kExtensions) / sizeof(kExtensions[0]))];
  const std::string path = ScratchPath(ext);
  {
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f.write(reinterpret_cast<const char*>(data + 1), static_cast<std::streamsize>(size - 1));
  }
  auto study = voxcast::LoadStudy(path);
  std::remove(path.c_str());
  if (!study.ok()) {
    if (study.status().message().empty()) std::abort();  // every refusal says why
    return 0;
  }
  // Invariants of a loaded study.
  const voxcast::Dims& d = study->dims();
  if (d.x < 1 || d.y < 1 || d.z < 1 || d.t < 1) std::abort();
  for (int64_t t = 0; t < d.t; ++t) {
    if (study->FrameBytesView(t).size() != study->FrameBytes()) std::abort();
  }
  if (static_cast<int64_t>(study->frame_times_s.size()) != d.t) std::abort();
  for (double s : study->spacing) {
    if (!(s > 0) || !std::isfinite(s)) std::abort();
  }
  const auto [lo, hi] = study->StoredRange();
  if (!(lo <= hi)) std::abort();
  // What LoadStudy returns passed ValidateStudy: a finite, non-degenerate geometry and value
  // mapping, finite float voxels.
  if (!voxcast::ValidateStudy(*study, "fuzz").ok()) std::abort();
  if (!std::isfinite(study->rescale_slope) || study->rescale_slope == 0) std::abort();
  return 0;
}
