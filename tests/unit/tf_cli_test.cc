// `tf auto` and cluster transfer functions end to end (server/tf/tf_cli.h): the files it
// writes, the per-voxel classification read back from them (equal to the design's own),
// rendering with it on the CPU ray caster, edits of tf.json, malformed inputs; and the
// real chest CT's air/soft-tissue and soft-tissue/bone boundaries as distinct clusters.
#include "server/tf/tf_cli.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "common/base/cli.h"
#include "common/tf/auto_tf.h"
#include "common/volume/bricks.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/render_cli.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;

// `tf auto`'s flags through the strict parser of both binaries (common/base/cli.h).
CliArgs Args(const std::vector<std::string>& raw) {
  std::set<std::string> valued = TfValuedOptions();
  valued.insert({"out", "frame"});
  CommandSpec spec("tf auto", "");
  spec.Text(valued).Switches(TfFlagOptions());
  return spec.Parse(raw).value();
}

std::string Slurp(const std::string& path) { return testing::ReadBytes(path); }

class ClusterTf : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    study_ = new Study(testing::NestedSpheresPhantom(23));
    dir_ = new std::string(testing::MakeTempDir("tf_cli"));
    auto summary = RunTfAuto(*study_, Args({"--out", *dir_ + "/tf.json", "--labels", *dir_ + "/labels.nrrd",
                                            "--histogram", *dir_ + "/lh.png", "--clusters", "3", "--bins", "256"}));
    ASSERT_TRUE(summary.ok()) << summary.status();
    summary_ = new nlohmann::json(nlohmann::json::parse(*summary));
  }
  static void TearDownTestSuite() {
    delete study_;
    delete dir_;
    delete summary_;
  }
  static Study* study_;
  static std::string* dir_;
  static nlohmann::json* summary_;
};
Study* ClusterTf::study_ = nullptr;
std::string* ClusterTf::dir_ = nullptr;
nlohmann::json* ClusterTf::summary_ = nullptr;

TEST_F(ClusterTf, WritesTfJsonLabelsAndHistogram) {
  EXPECT_EQ((*summary_)["clusters"], 3);
  for (const char* stage : {"gradients", "lh_tracking", "histogram", "mean_shift_lh", "neighbours", "hierarchy", "visual"}) {
    EXPECT_TRUE((*summary_)["ms"].contains(stage)) << stage;
  }
  ASSERT_TRUE(IsClusterTfFile(*dir_ + "/tf.json"));
  const nlohmann::json j = nlohmann::json::parse(Slurp(*dir_ + "/tf.json"));
  EXPECT_EQ(j["labels"], "labels.nrrd") << "relative to tf.json";
  EXPECT_EQ(j["clusters"].size(), 3u);
  for (const auto& c : j["clusters"]) {
    EXPECT_GE(c["polygon"].size(), 3u);
    EXPECT_GT(c["voxels"].get<int64_t>(), 0);
  }
  auto labels = LoadStudy(*dir_ + "/labels.nrrd");
  ASSERT_TRUE(labels.ok()) << labels.status();
  EXPECT_EQ(labels->type(), VoxelType::kU16);
  EXPECT_EQ(labels->dims().x, study_->dims().x);
  EXPECT_EQ(labels->StoredRange().second, 3);
  EXPECT_EQ(Slurp(*dir_ + "/lh.png").substr(1, 3), "PNG");
  EXPECT_FALSE(IsClusterTfFile(*dir_ + "/labels.nrrd"));
}

TEST_F(ClusterTf, TheClassificationReadBackIsTheDesignsOwn) {
  AutoTfOptions o;
  o.clusters = 3;
  o.bins = 256;
  auto tf = AutoTf::Design(*study_, 0, o);
  ASSERT_TRUE(tf.ok());
  auto rgba = ApplyClusterTf(*dir_ + "/tf.json", *study_, 0);
  ASSERT_TRUE(rgba.ok()) << rgba.status();
  EXPECT_TRUE(*rgba == (*tf)->VoxelColours()) << "eqs. 4.15-4.16 from the files equal the design's";
}

TEST_F(ClusterTf, RendersAndFollowsEditsOfTfJson) {
  auto rgba = ApplyClusterTf(*dir_ + "/tf.json", *study_, 0);
  ASSERT_TRUE(rgba.ok());
  RenderRequest req;
  req.width = req.height = 64;
  req.classification = MakeVoxelClassification(study_->dims(), *rgba).value();
  CpuRayCaster cpu(2);
  StudyBrickSource bricks(*study_);
  auto image = cpu.Render(*study_, bricks, req);
  ASSERT_TRUE(image.ok()) << image.status();
  double alpha = 0;
  for (size_t p = 0; p < image->rgba.size(); p += 4) alpha += image->rgba[p + 3];
  EXPECT_GT(alpha, 64 * 64 * 0.05) << "the boundaries show";
  EXPECT_EQ(image->rgba[3], 0) << "the corner sees past the spheres";

  // All opacities 0 in tf.json: nothing shows, and no brick is sampled.
  nlohmann::json j = nlohmann::json::parse(Slurp(*dir_ + "/tf.json"));
  for (auto& c : j["clusters"]) c["opacity"] = 0;
  const std::string edited = *dir_ + "/clear.json";
  testing::WriteBytes(edited, j.dump());
  auto clear = ApplyClusterTf(edited, *study_, 0);
  ASSERT_TRUE(clear.ok()) << clear.status();
  req.classification = MakeVoxelClassification(study_->dims(), *clear).value();
  auto none = cpu.Render(*study_, bricks, req);
  ASSERT_TRUE(none.ok());
  for (float v : none->rgba) ASSERT_EQ(v, 0);
  EXPECT_EQ(none->stats.bricks_skipped, none->stats.bricks_total);
  // A classification is for DVR.
  req.mode = RenderMode::kMip;
  EXPECT_EQ(cpu.Render(*study_, bricks, req).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(ClusterTf, MalformedFilesAreClearErrors) {
  nlohmann::json j = nlohmann::json::parse(Slurp(*dir_ + "/tf.json"));
  auto write = [&](const std::string& name, const nlohmann::json& v) {
    testing::WriteBytes(*dir_ + "/" + name, v.dump());
    return *dir_ + "/" + name;
  };
  nlohmann::json no_labels = j;
  no_labels.erase("labels");
  absl::Status s = ApplyClusterTf(write("a.json", no_labels), *study_, 0).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(absl::StrContains(s.message(), "a.json")) << s;
  nlohmann::json missing_cluster = j;
  missing_cluster["clusters"].erase(missing_cluster["clusters"].begin());
  s = ApplyClusterTf(write("b.json", missing_cluster), *study_, 0).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "labels.nrrd")) << s;
  nlohmann::json bad_opacity = j;
  bad_opacity["clusters"][0]["opacity"] = 3;
  EXPECT_EQ(ApplyClusterTf(write("c.json", bad_opacity), *study_, 0).status().code(), absl::StatusCode::kInvalidArgument);
  testing::WriteBytes(*dir_ + "/d.json", "{\"kind\": \"lh-clusters\", \"clusters\": ");
  EXPECT_FALSE(ApplyClusterTf(*dir_ + "/d.json", *study_, 0).ok());
  // Labels of another grid.
  Study other = Study::Create({10, 10, 10, 1}, VoxelType::kU16).value();
  s = ApplyClusterTf(*dir_ + "/tf.json", other, 0).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  EXPECT_EQ(ApplyClusterTf(*dir_ + "/tf.json", *study_, 5).status().code(), absl::StatusCode::kInvalidArgument);
  // Bad flags name themselves.
  for (const std::vector<std::string>& bad : std::vector<std::vector<std::string>>{
           {"--out", "x.json", "--clusters", "0"},
           {"--out", "x.json", "--bandwidth-lh", "150"},
           {"--out", "x.json", "--bins", "3"},
           {"--clusters", "3"}}) {
    s = RunTfAuto(*study_, Args(bad)).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  }
}

// §4.4's claim on real data: the chest CT's boundaries of air with soft tissue and of soft
// tissue with bone come out as clusters of their own.
TEST(ClusterTfSharedData, ChestCtAirSoftTissueAndSoftTissueBoneAreDistinct) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto chest = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(chest.ok()) << chest.status();
  AutoTfOptions o;  // the defaults: 512 bins, B_LH 8%, N_C 8
  auto tf = AutoTf::Design(*chest, 0, o);
  ASSERT_TRUE(tf.ok()) << tf.status();
  ASSERT_EQ(chest->modality, "CT");
  auto stored = [&](double hu) { return (hu - chest->rescale_intercept) / chest->rescale_slope; };
  std::vector<LhPolygon> polygons;
  for (const TfCluster& c : (*tf)->clusters()) polygons.push_back(c.polygon);
  const int air_soft = Locate(polygons, {stored(-950), stored(40)});
  const int soft_bone = Locate(polygons, {stored(40), stored(700)});
  ASSERT_GE(air_soft, 0) << "no cluster at air/soft tissue";
  ASSERT_GE(soft_bone, 0) << "no cluster at soft tissue/bone";
  EXPECT_NE(air_soft, soft_bone);
  EXPECT_GT((*tf)->clusters()[air_soft].opacity, 0);
  EXPECT_GT((*tf)->clusters()[soft_bone].opacity, 0);
}

}  // namespace
}  // namespace voxcast
