// Multiplanar slices (MPR): a plane through a study, resolved onto the study's grid, and its
// samples read from the bricks the plane (or slab) crosses only, or from voxels in memory;
// and the measurements a reader makes on a slice (value at a point, distance, area).
//
// Geometry. Patient coordinates are DICOM's LPS (mm). A voxel index (i, j, k) lies at
// origin + D * diag(spacing) * (i, j, k), D's columns the direction cosines of +i, +j, +k
// (Study::direction). An image's columns run along `right`, its rows along `down`; the viewer
// looks along `normal` = right x down. Pixel (c, r)'s centre is
//   centre + (c - (width - 1) / 2) * column_mm * right + (r - (height - 1) / 2) * row_mm * down.
// Sampling happens in index space, with trilinear interpolation; positions within 1e-6 of a
// voxel centre are snapped onto it, so a named plane at native spacing reads the stored
// voxels exactly, with no interpolation at all.
#ifndef VOXCAST_COMMON_MPR_SLICE_H_
#define VOXCAST_COMMON_MPR_SLICE_H_

#include <array>
#include <cstdint>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/mpr/orientation.h"
#include "common/volume/box.h"
#include "common/volume/bricks.h"
#include "common/volume/study.h"

namespace voxcast::mpr {

// The volume's own planes: axial cuts at k (the slice axis), coronal at j (rows), sagittal
// at i (columns), whatever the patient orientation of those axes.
enum class NamedPlane { kAxial, kCoronal, kSagittal };
absl::StatusOr<NamedPlane> ParseNamedPlane(absl::string_view name);  // "axial", "coronal", "sagittal"
absl::string_view NamedPlaneName(NamedPlane p);

// How a slab's samples along the normal combine.
enum class SlabMode { kAverage, kMip, kMinIp };

// Largest slice image side, and most samples a slice may take (slab samples included).
inline constexpr int kMaxSliceEdge = 16384;
inline constexpr int64_t kMaxSliceSamples = int64_t{1} << 30;

// What a request says.
struct PlaneSpec {
  std::optional<NamedPlane> named;  // else centre, normal and up
  int64_t index = 0;                // named: the plane's voxel index along its axis
  std::optional<Vec3> centre;       // mm; named: default the volume's centre in the plane
  Vec3 normal = {0, 0, 1}, up = {0, -1, 0};  // oblique: any length, not parallel
  double pixel_mm = 0;              // 0: native
  int width = 0, height = 0;        // 0: cover the plane's cut through the volume
  double slab_mm = 0;               // 0: thin
  SlabMode mode = SlabMode::kAverage;
  bool operator==(const PlaneSpec&) const = default;
};

// A plane resolved onto a study's grid.
struct SlicePlane {
  Vec3 centre = {0, 0, 0}, right = {1, 0, 0}, down = {0, 1, 0}, normal = {0, 0, 1};  // mm; unit vectors
  double column_mm = 1, row_mm = 1;
  int width = 0, height = 0;
  double slab_mm = 0;
  int slab_samples = 1;  // along the normal, `slab_step_mm` apart, centred on the plane
  double slab_step_mm = 0;
  SlabMode mode = SlabMode::kAverage;
  // The same in voxel-index space: pixel (c, r), slab sample s lies at index_centre +
  // (c - (w-1)/2) * index_column + (r - (h-1)/2) * index_row + (s - (n-1)/2) * index_slab.
  Vec3 index_centre = {0, 0, 0}, index_column = {1, 0, 0}, index_row = {0, 1, 0}, index_slab = {0, 0, 1};

  // Patient position (mm) of pixel (c, r) on the plane (fractional pixels allowed).
  Vec3 PixelToPatient(double c, double r) const;
  // Where patient point `p` projects into the image (pixels), and its distance from the
  // plane along the normal (mm).
  std::array<double, 2> PatientToPixel(const Vec3& p, double* off_plane_mm = nullptr) const;
  EdgeLabels edges() const { return EdgeLabelsOf(right, down); }
};

// Resolves `spec` on `study`'s grid (no voxels are read). InvalidArgument naming the field
// for an index outside the volume, a zero or non-finite vector, up parallel to the normal, a
// non-positive pixel spacing or slab, an image over kMaxSliceEdge or kMaxSliceSamples.
//
// Named planes are shown as radiologists read them: axial with the patient's left on the
// image right and anterior up (the viewer at the feet), coronal with the left on the right
// and superior up (the viewer in front), sagittal with anterior left and superior up (the
// viewer at the patient's left). The plane's in-plane volume axes are assigned and signed
// to match that as closely as the acquisition allows, so a standard axial CT's slice k is
// its stored voxels in stored order, and a flipped acquisition is shown unflipped. Native
// pixel spacing is one pixel per voxel (column_mm and row_mm the spacings of the in-plane
// axes, which may differ); the slab steps one voxel along the slice axis. Oblique planes
// sample at square pixels of the smallest spacing by default, the slab at that step.
absl::StatusOr<SlicePlane> ResolvePlane(const Study& study, const PlaneSpec& spec);

// Index <-> patient position of a study's grid.
Vec3 IndexToPatient(const Study& study, const Vec3& index);
Vec3 PatientToIndex(const Study& study, const Vec3& p);

// A slice's samples: stored values (slab combined), NaN where the plane leaves the volume
// (beyond half a voxel of its outer centres).
struct SliceSamples {
  int width = 0, height = 0;
  std::vector<float> stored;
  int64_t bricks_needed = 0;  // bricks the slab crosses (brick sources)
  int64_t bricks_total = 0;
};

// The bricks of `layout` that the samples of `plane` read (one flag per brick).
std::vector<uint8_t> BricksCrossed(const SlicePlane& plane, const BrickLayout& layout);
// The voxel box the samples of `plane` read (trilinear neighbours included), for a decoder
// asked for a region; empty when the plane misses the volume.
Box VoxelsCrossed(const SlicePlane& plane, const Dims& dims);

// Samples frame `t` from `source`, loading only the bricks the slab crosses (in parallel,
// `threads` 0: all cores). Errors are the source's, naming the brick.
absl::StatusOr<SliceSamples> SampleSlice(const SlicePlane& plane, BrickSource& source, int64_t t, int threads = 0);
// Samples frame `t` of `voxels`, which holds the box `box` of the study's frame (the
// whole frame when `box` is WholeFrame, or a decoded region: VoxelsCrossed). `dims` is the
// whole frame's. Samples outside `box` but inside the volume are an error (Internal).
absl::StatusOr<SliceSamples> SampleSlice(const SlicePlane& plane, const Study& voxels, int64_t t, const Box& box,
                                         const Dims& dims);

// The stored value at index position `index` (trilinear; NaN outside the volume).
absl::StatusOr<double> SampleAt(BrickSource& source, int64_t t, const Vec3& index);
double SampleAt(const Study& voxels, int64_t t, const Vec3& index);

// The length of the path through `points` (mm), and the area of the planar polygon they
// close (mm^2, by the vector form of the shoelace formula: half the norm of the sum of the
// consecutive cross products, exact for any plane). Area: InvalidArgument for fewer than
// three points.
double PathLengthMm(const std::vector<Vec3>& points);
absl::StatusOr<double> PolygonAreaMm2(const std::vector<Vec3>& points);

}  // namespace voxcast::mpr

#endif  // VOXCAST_COMMON_MPR_SLICE_H_
