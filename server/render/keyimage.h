// KeyImage rendering of a KeyBlock file (thesis §2.2.2). Each KeyBlock is ray cast once
// into a KeyImage; a frame is the composition of the KeyImages its Volume-KeyBlock table
// names, front to back with the over operator. While the view and the transfer function
// stay what they were for the previous frame, only KeyBlocks not seen before are rendered
// (Rules 1 and 2); KeyImages of KeyBlocks past their last-volume number are released with
// them.
//
// The step list of §2.2.2 maps onto Render as follows:
//   1. release KeyImages whose KeyBlock's LVN is below the frame number q;
//   2. load the frame's KeyBlocks; render those without a valid KeyImage (all of them on
//      the first frame or after the view or transfer function changed);
//   3. visit the blocks front to back (per axis in the direction the rays travel, so a
//      block is composed before any block behind it) and compose each KeyImage at its
//      block's projection, resampled at the sub-pixel offset, skipping opaque pixels.
// Blocks outside the crop box or transparent under the transfer function are neither
// rendered nor composed.
//
// KeyImages need parallel rays: under a perspective camera, for MIP/MinIP/average (which
// are not the over operator), for depth output, or on a backend without KeyImageOps, the
// frame is decoded and rendered regularly, and RenderStats::note says why.
#ifndef VOXCAST_SERVER_RENDER_KEYIMAGE_H_
#define VOXCAST_SERVER_RENDER_KEYIMAGE_H_

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/keyblock/decoder.h"
#include "server/render/keyimage_ops.h"
#include "server/render/render_backend.h"

namespace voxcast {

// What a KeyImage may be reused for.
enum class KeyImageReuse {
  // Wherever its KeyBlock recurs (thesis §2.2.2): the most reuse; a place whose neighbours
  // differ from the first place's sees that place's faces (its apron).
  kKeyBlock,
  // Only where its KeyBlock recurs among the same 26 neighbouring KeyBlocks (one place over
  // time, uniform regions): the frame is then the regular render of the decoded blocks.
  kNeighbourhood,
};

struct KeyImageOptions {
  // Stored range the transfer function is baked over (and the default MIP window); unset:
  // the range of the file's KeyBlocks. Give the source series' range to compare with
  // renders of the original frames.
  std::optional<std::pair<double, double>> range;
  KeyImageReuse reuse = KeyImageReuse::kKeyBlock;
};

class KeyImageRenderer {
 public:
  // `reader` and `backend` must outlive the renderer. One render at a time.
  KeyImageRenderer(keyblock::KeyBlockReader& reader, RenderBackend& backend, KeyImageOptions options = {});

  // Frame request.frame (any order; in-order playback reuses the most).
  absl::StatusOr<RenderImage> Render(const RenderRequest& request);

  int64_t resident_keyimages() const { return static_cast<int64_t>(slot_of_.size()); }
  uint64_t resident_bytes() const;
  const VolumeGeometry& geometry() const { return geometry_; }

 private:
  struct KeyBlockData {
    const char* voxels = nullptr;  // the reader's record: the file's type, x fastest
    float min = 0, max = 0;
    uint32_t lvn = 0;
  };
  // A KeyImage is a KeyBlock seen through one clip box (whole blocks share one; blocks at
  // the volume's upper edges or cut by the crop box have their own; half-voxel units) among
  // its 26 neighbours' KeyBlocks (its faces interpolate into them; kNoBlock beyond the
  // volume). Where the same KeyBlock recurs among the same neighbours - one place over time,
  // or uniform regions anywhere - the KeyImage is reused.
  static constexpr uint32_t kNoBlock = 0xFFFFFFFFu;
  struct ImageKey {
    uint32_t keyblock;
    std::array<int16_t, 6> clip2;
    std::array<uint32_t, 26> neighbours;
    bool operator==(const ImageKey& o) const {
      return keyblock == o.keyblock && clip2 == o.clip2 && neighbours == o.neighbours;
    }
  };
  struct ImageKeyHash {
    size_t operator()(const ImageKey& k) const;
  };
  struct Slot {
    ImageKey key;
    uint32_t lvn;
  };

  struct FramePlan;  // keyimage.cc

  absl::StatusOr<RenderImage> RenderRegular(const RenderRequest& request, std::string note);
  // Render's stages. Why the request is rendered from the decoded frame instead (nullopt:
  // it is not), or why it cannot be rendered at all.
  absl::StatusOr<std::optional<std::string>> RegularReason(const RenderRequest& request) const;
  // Rule 2 (§2.2.2): a new view, transfer function or backend releases every KeyImage.
  absl::Status ApplyRule2(const RenderRequest& request, const ViewSetup& view, std::shared_ptr<const TransferLut> lut,
                          KeyImageOps* ops);
  // Step 1: KeyImages of another group's KeyBlocks, or past their LVN, are released.
  void ApplyStep1(int64_t frame);
  // Steps 2 and 3: the blocks front to back; Rule 1 (render only KeyImages not held).
  absl::StatusOr<FramePlan> PlanFrame(int64_t frame);
  absl::Status PlanBlock(const std::array<int64_t, 3>& block, FramePlan& plan);
  absl::Status PlanKeyImage(const std::array<int64_t, 3>& block, const std::array<double, 3>& origin,
                            const std::array<double, 3>& lo, const std::array<double, 3>& hi, int slot,
                            FramePlan& plan);
  // The new KeyImages' voxels with their aprons, a batch at a time, rendered by ops_.
  absl::Status GatherAndRender(const FramePlan& plan);
  absl::StatusOr<std::pair<double, double>> Range();
  // Camera::visible over every frame of the file (render_backend.h: VisibleBoxOfFrames).
  absl::StatusOr<std::optional<IndexBox>> VisibleBox(const RenderRequest& request);
  // KeyBlock k of the group with its range; kept for the group (keep) or only until the
  // next call.
  absl::StatusOr<const KeyBlockData*> Data(size_t group, uint32_t k, bool keep = true);
  bool SameSetup(const RenderRequest& request, const TransferLut& lut) const;
  void ReleaseAll();

  keyblock::KeyBlockReader& reader_;
  RenderBackend& backend_;
  KeyImageOptions options_;
  VolumeGeometry geometry_;
  std::optional<std::pair<double, double>> range_;
  std::vector<std::vector<BrickRange>> frame_ranges_;  // per frame; empty until a fit needs them

  KeyImageOps* ops_ = nullptr;  // the ops the held KeyImages live in
  bool have_setup_ = false;
  KeyImageSetup setup_;
  size_t group_ = SIZE_MAX;
  std::unordered_map<uint32_t, KeyBlockData> keyblocks_;  // of group_
  KeyBlockData scratch_data_;
  // Padded voxels of the KeyImage jobs being rendered, kGatherBatch jobs (at most 8 MiB)
  // at a time; kept between frames so the first touch of its pages is paid once.
  static constexpr size_t kGatherBatch = 64;
  std::vector<float> scratch_;
  std::unordered_map<ImageKey, int, ImageKeyHash> slot_of_;
  std::vector<std::optional<Slot>> slots_;
  std::vector<int> free_slots_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_KEYIMAGE_H_
