#include "client/slice.h"

#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <limits>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "client/lib/fetch.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/format.h"
#include "common/codec/keyblock/decoder.h"
#include "common/mpr/slice.h"
#include "common/mpr/window.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/api/source_facts.h"
#include "server/engine/frame_encoding.h"
#include "server/render/image_io.h"
#include "server/render/overlay.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;
double MsSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

int Fail(const absl::Status& s) {
  std::cerr << "voxcast: " << s.message() << "\n";
  return 1;
}

absl::StatusOr<mpr::Vec3> Vec3Flag(const CliArgs& a, const std::string& name) {
  std::vector<std::string> parts = absl::StrSplit(a.Get(name), ',');
  mpr::Vec3 v;
  bool ok = parts.size() == 3;
  for (size_t i = 0; ok && i < 3; ++i) ok = absl::SimpleAtod(parts[i], &v[i]) && std::isfinite(v[i]);
  if (!ok) return absl::InvalidArgumentError(absl::StrCat("--", name, " takes x,y,z (mm, LPS)"));
  return v;
}

// What the slice flags ask for, as the render call the server would get.
absl::StatusOr<RenderCall> SliceCallFromFlags(const CliArgs& a, const std::string& study_id) {
  RenderCall call;
  call.study_id = study_id;
  mpr::PlaneSpec s;
  if (a.Has("plane")) {
    VOXCAST_ASSIGN_OR_RETURN(mpr::NamedPlane p, mpr::ParseNamedPlane(a.Get("plane")));
    s.named = p;
    if (!a.Has("index") && !a.Has("centre")) return absl::InvalidArgumentError("--plane needs --index N (or --centre)");
    if (a.Has("index") && !absl::SimpleAtoi(a.Get("index"), &s.index)) return absl::InvalidArgumentError("--index N");
    if (a.Has("normal") || a.Has("up")) return absl::InvalidArgumentError("--plane takes no --normal or --up");
  } else {
    if (!a.Has("normal") || !a.Has("up")) {
      return absl::InvalidArgumentError("slice needs --plane axial|coronal|sagittal --index N, or --normal and --up");
    }
    VOXCAST_ASSIGN_OR_RETURN(s.normal, Vec3Flag(a, "normal"));
    VOXCAST_ASSIGN_OR_RETURN(s.up, Vec3Flag(a, "up"));
  }
  if (a.Has("centre")) {
    VOXCAST_ASSIGN_OR_RETURN(mpr::Vec3 c, Vec3Flag(a, "centre"));
    s.centre = c;
  }
  if (a.Has("pixel-mm") && !absl::SimpleAtod(a.Get("pixel-mm"), &s.pixel_mm)) return absl::InvalidArgumentError("--pixel-mm MM");
  if (a.Has("slab") && !absl::SimpleAtod(a.Get("slab"), &s.slab_mm)) return absl::InvalidArgumentError("--slab MM");
  if (a.Has("size")) {
    std::vector<std::string> wh = absl::StrSplit(a.Get("size"), 'x');
    if (wh.size() != 2 || !absl::SimpleAtoi(wh[0], &s.width) || !absl::SimpleAtoi(wh[1], &s.height) || s.width < 1 ||
        s.height < 1) {
      return absl::InvalidArgumentError("--size WxH");
    }
  }
  const std::string mode = a.Get("mode", "avg");
  s.mode = mode == "mip" ? mpr::SlabMode::kMip : mode == "minip" ? mpr::SlabMode::kMinIp : mpr::SlabMode::kAverage;
  call.view.mode = mode == "mip" ? RenderMode::kMip : mode == "minip" ? RenderMode::kMinIp : RenderMode::kAverage;
  if (a.Has("frame") && !absl::SimpleAtoi(a.Get("frame"), &call.view.frame)) return absl::InvalidArgumentError("--frame T");
  if (a.Has("window") != a.Has("level")) return absl::InvalidArgumentError("--window and --level go together");
  if (a.Has("window")) {
    double w = 0, l = 0;
    if (!absl::SimpleAtod(a.Get("window"), &w) || !absl::SimpleAtod(a.Get("level"), &l)) {
      return absl::InvalidArgumentError("--window W --level L (real units, HU for CT)");
    }
    call.view.window = w;
    call.view.level = l;
  }
  call.window_preset = a.Get("preset");
  call.burn_in.lossy_label = !a.Has("no-lossy-label");
  call.burn_in.orientation = a.Has("burn-orientation");
  call.burn_in.scale_bar = a.Has("burn-scale");
  call.burn_in.source_label = a.Has("burn-source");
  if (a.Has("quality") && !absl::SimpleAtoi(a.Get("quality"), &call.jpeg_quality)) return absl::InvalidArgumentError("--quality");
  const std::string out = a.Get("out");
  call.format = out.ends_with(".jpg") || out.ends_with(".jpeg") ? FrameFormat::kJpeg : FrameFormat::kPng;
  call.slice = s;
  VOXCAST_RETURN_IF_ERROR(ValidateRenderView(call));
  return call;
}

// The window the flags name (window/level, or a preset but "auto").
absl::StatusOr<std::optional<mpr::Window>> GivenWindow(const RenderCall& call, const std::string& modality) {
  if (!call.window_preset.empty()) VOXCAST_RETURN_IF_ERROR(mpr::FindWindowPreset(call.window_preset, modality).status());
  return NamedWindow(call);
}

// Voxels of one frame and where they sit: a local file read whole, or the box a plane
// crosses decoded from compressed units (a local .esw / .kbk, or units fetched from a server).
struct SliceSource {
  Study geometry;  // the whole frame's grid (no voxels needed)
  SourceFacts facts;  // what the voxels are (the catalog's measured error, or a file's bound)
  // Every frame's voxels in memory (a file read whole), or else `decode`: the box of frame t
  // the plane reads, decoded from compressed units.
  std::shared_ptr<const Study> voxels;
  std::function<absl::StatusOr<Study>(int64_t t, const Box& box)> decode;
  uint64_t bytes_received = 0;
};

absl::StatusOr<SliceSource> LocalSource(const std::string& path, const std::string& series) {
  SliceSource src;
  if (esw::IsEswFile(path)) {
    VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<esw::EswReader> r, esw::EswReader::OpenFile(path));
    src.geometry = Study::Shell(r->metadata(), r->dims(), r->type());
    src.facts = FileSourceFacts(StoredCodec::kEsw, esw::MaxErrorBound(r->index()), src.geometry.rescale_slope,
                                src.geometry.modality);
    src.decode = [r](int64_t t, const Box& b) { return r->DecodeRegion(t, b); };
    return src;
  }
  if (keyblock::IsKeyBlockFile(path)) {
    VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<keyblock::KeyBlockReader> r, keyblock::KeyBlockReader::OpenFile(path));
    src.geometry = Study::Shell(r->metadata(), r->index().dims, r->index().type);
    src.facts = FileSourceFacts(StoredCodec::kKeyBlock, std::nullopt, src.geometry.rescale_slope, src.geometry.modality);
    src.decode = [r](int64_t t, const Box& b) { return r->DecodeRegion(t, b); };
    return src;
  }
  LoadOptions o;
  o.dicom.series_uid = series;
  VOXCAST_ASSIGN_OR_RETURN(Study study, LoadStudy(path, o));
  // In memory already: sampled where it lies, neither copied nor cut.
  auto whole = std::make_shared<const Study>(std::move(study));
  src.geometry = Study::Shell(*whole, whole->dims(), whole->type());
  src.facts = FileSourceFacts(StoredCodec::kOriginal, std::nullopt, whole->rescale_slope, whole->modality);
  src.voxels = std::move(whole);
  return src;
}

// Units fetched from the server (the newest compressed encoding, or --codec), decoded here.
absl::StatusOr<SliceSource> RemoteSource(VoxcastClient& c, const std::string& study_id, v1::Codec codec,
                                         std::shared_ptr<uint64_t> received) {
  VOXCAST_ASSIGN_OR_RETURN(v1::StudyInfo info, c.GetStudy(study_id));
  // The grid: one voxel fetched carries the encoding's metadata (origin at voxel 0).
  FetchStats st;
  auto prepare = [&c](grpc::ClientContext& ctx) { c.PrepareContext(ctx); };
  VOXCAST_ASSIGN_OR_RETURN(Study corner, FetchFrame(c.blocks(), study_id, codec, 0, Box{{0, 0, 0}, {1, 1, 1}},
                                                    std::chrono::minutes(1), &st, prepare));
  *received += st.bytes_received;
  SliceSource src;
  src.geometry = Study::Shell(corner, Dims{info.dims(0), info.dims(1), info.dims(2), info.dims(3)}, corner.type());
  // The encoding fetched, with the error the server measured when it encoded it.
  StoredEncoding fetched_encoding;
  fetched_encoding.codec = st.codec == v1::CODEC_KEYBLOCK ? StoredCodec::kKeyBlock : StoredCodec::kEsw;
  for (const v1::Encoding& e : info.encodings()) {
    if (e.codec() != st.codec) continue;
    fetched_encoding.params = {e.params().begin(), e.params().end()};
    fetched_encoding.max_abs_err = e.max_abs_err();
    fetched_encoding.psnr_range_db = e.psnr_range_db();
  }
  src.facts = SourceFactsOf(fetched_encoding, src.geometry.rescale_slope, src.geometry.modality);
  VoxcastClient* client = &c;
  const v1::Codec fetched = st.codec;
  src.decode = [client, study_id, fetched, received](int64_t t, const Box& b) -> absl::StatusOr<Study> {
    FetchStats fs;
    absl::StatusOr<Study> s = FetchFrame(client->blocks(), study_id, fetched, t, b, std::chrono::minutes(5), &fs,
                                         [client](grpc::ClientContext& ctx) { client->PrepareContext(ctx); });
    *received += fs.bytes_received;
    return s;
  };
  return src;
}

// The slice image file (grey PNG or JPEG) or its values (NRRD: float stored values on the
// plane's own grid, the rescale kept; pixels outside the volume get the slice's minimum).
absl::Status WriteSlice(const std::string& out, const RenderCall& call, const mpr::SlicePlane& plane,
                        const mpr::SliceSamples& samples, const Study& geometry, const std::vector<uint8_t>& grey,
                        const SourceFacts& facts) {
  if (out.ends_with(".nrrd") || out.ends_with(".nrrd.gz")) {
    VOXCAST_ASSIGN_OR_RETURN(Study s, Study::Create(Dims{plane.width, plane.height, 1, 1}, VoxelType::kF32));
    float lowest = std::numeric_limits<float>::max();
    for (float v : samples.stored)
      if (!std::isnan(v)) lowest = std::min(lowest, v);
    std::span<float> f = s.Frame<float>(0);
    for (size_t i = 0; i < samples.stored.size(); ++i) f[i] = std::isnan(samples.stored[i]) ? lowest : samples.stored[i];
    s.rescale_slope = geometry.rescale_slope;
    s.rescale_intercept = geometry.rescale_intercept;
    s.modality = geometry.modality;
    s.bits_stored = 32;
    s.spacing = {plane.column_mm, plane.row_mm, std::max(plane.slab_mm, plane.slab_step_mm)};
    s.direction = {plane.right[0], plane.down[0], plane.normal[0], plane.right[1], plane.down[1],
                   plane.normal[1], plane.right[2], plane.down[2], plane.normal[2]};
    s.origin = plane.PixelToPatient(0, 0);
    return WriteNrrd(s, out, {.gzip = out.ends_with(".gz")});
  }
  // PNG: 8-bit grey, the windowed values themselves, unless something is burned in (the
  // LOSSY label is amber): then RGB; JPEG through the frame encoder.
  RenderImage image = GreyRenderImage(plane.width, plane.height, grey);
  const FrameAnnotations annotations =
      AnnotationsOf(facts, ImagePlacement{plane.right, {-plane.down[0], -plane.down[1], -plane.down[2]}, plane.column_mm});
  const BurnIn& b = call.burn_in;
  const bool burns = (b.lossy_label && facts.lossy) || b.orientation || b.scale_bar || b.source_label;
  if (burns) VOXCAST_RETURN_IF_ERROR(BurnInAnnotations(image, annotations, b));
  std::string bytes;
  if (call.format == FrameFormat::kPng && !burns) {
    VOXCAST_ASSIGN_OR_RETURN(bytes, EncodeGreyPng(grey.data(), plane.width, plane.height));
  } else {
    FrameFormat format;
    VOXCAST_ASSIGN_OR_RETURN(bytes, EncodeFrame(image, call, false, format));
  }
  std::ofstream file(out, std::ios::binary | std::ios::trunc);
  file.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!file) return absl::PermissionDeniedError(absl::StrCat(out, ": cannot write"));
  return absl::OkStatus();
}

nlohmann::json EdgesJson(const mpr::EdgeLabels& e) {
  return {{"left", e.left}, {"right", e.right}, {"top", e.top}, {"bottom", e.bottom}};
}

// A slice decoded here from `src`.
int LocalSlice(const CliArgs& a, RenderCall call, SliceSource src, const std::string& name,
               const std::shared_ptr<uint64_t>& received) {
  const auto t0 = Clock::now();
  const Study& g = src.geometry;
  if (absl::Status s = CheckFrame(g.dims(), call.view.frame); !s.ok()) return Fail(s);
  absl::StatusOr<std::optional<mpr::Window>> given = GivenWindow(call, g.modality);
  if (!given.ok()) return Fail(given.status());
  absl::StatusOr<mpr::SlicePlane> plane = mpr::ResolvePlane(g, *call.slice);
  if (!plane.ok()) return Fail(plane.status());
  const Box box = mpr::VoxelsCrossed(*plane, g.dims());
  Dims whole = g.dims();
  whole.t = 1;
  absl::StatusOr<mpr::SliceSamples> samples;
  if (src.voxels) {
    samples = mpr::SampleSlice(*plane, *src.voxels, call.view.frame, WholeFrame(whole), whole);
  } else if (box.empty()) {
    samples = mpr::SliceSamples{plane->width, plane->height,
                                std::vector<float>(static_cast<size_t>(plane->width) * plane->height, NAN)};
  } else {
    absl::StatusOr<Study> voxels = src.decode(call.view.frame, box);
    if (!voxels.ok()) return Fail(voxels.status());
    samples = mpr::SampleSlice(*plane, *voxels, 0, box, whole);
  }
  if (!samples.ok()) return Fail(samples.status());
  const mpr::Window w =
      mpr::ChooseSliceWindow(*given, call.window_preset, g.modality, samples->stored, g.rescale_slope, g.rescale_intercept);
  const std::vector<uint8_t> grey = mpr::GreyPixels(samples->stored, w, g.rescale_slope, g.rescale_intercept);
  const std::string out = a.Get("out");
  if (absl::Status s = WriteSlice(out, call, *plane, *samples, g, grey, src.facts); !s.ok()) return Fail(s);
  nlohmann::json j = {{"input", name},
                      {"path", a.Has("server") ? "local decode of fetched units" : "local"},
                      {"backend", "cpu"},
                      {"renderer", "voxcast MPR sampler"},
                      {"source", StoredCodecName(src.facts.codec)},
                      {"lossy", src.facts.lossy},
                      {"source_label", src.facts.label},
                      {"frame", call.view.frame},
                      {"width", plane->width},
                      {"height", plane->height},
                      {"column_mm", plane->column_mm},
                      {"row_mm", plane->row_mm},
                      {"slab_samples", plane->slab_samples},
                      {"window", w.width},
                      {"level", w.centre},
                      {"edges", EdgesJson(plane->edges())},
                      {"region", {box.lo[0], box.lo[1], box.lo[2], box.hi[0], box.hi[1], box.hi[2]}},
                      {"ms", MsSince(t0)},
                      {"out", out}};
  if (src.facts.lossy && src.facts.max_abs_err > 0) j["max_abs_err"] = src.facts.max_abs_err;
  if (src.facts.psnr_range_db > 0) j["psnr_range_db"] = src.facts.psnr_range_db;
  if (received) j["bytes_received"] = *received;
  std::cout << j.dump() << std::endl;
  return 0;
}

absl::StatusOr<v1::Codec> CodecOf(const CliArgs& a) {
  const std::string c = a.Get("codec", "auto");
  if (c == "esw") return v1::CODEC_ESW;
  if (c == "keyblock") return v1::CODEC_KEYBLOCK;
  if (c == "original") return v1::CODEC_ORIGINAL;
  return v1::CODEC_UNSPECIFIED;
}

// The server renders the slice (--on-server, or a study with no compressed encoding).
int ServerSlice(VoxcastClient& c, const CliArgs& a, RenderCall call, const std::string& why) {
  const auto t0 = Clock::now();
  absl::StatusOr<v1::RenderedFrame> f = c.Render(ToProto(call));
  if (!f.ok()) return Fail(f.status());
  const std::string out = a.Get("out");
  if (out.ends_with(".nrrd") || out.ends_with(".nrrd.gz")) {
    return Fail(absl::InvalidArgumentError("a server-rendered slice is an image: --out FILE.png|.jpg"));
  }
  std::ofstream file(out, std::ios::binary | std::ios::trunc);
  file.write(f->image().data(), static_cast<std::streamsize>(f->image().size()));
  if (!file) return Fail(absl::PermissionDeniedError(absl::StrCat(out, ": cannot write")));
  const v1::SourceInfo& src = f->source();
  nlohmann::json j = {{"input", call.study_id},
                      {"path", "server"},
                      {"backend", f->backend()},
                      {"renderer", f->renderer()},
                      {"source", src.codec() == v1::CODEC_ESW        ? "esw"
                                 : src.codec() == v1::CODEC_KEYBLOCK ? "keyblock"
                                                                     : "original"},
                      {"lossy", src.lossy()},
                      {"frame", f->frame()},
                      {"width", f->width()},
                      {"height", f->height()},
                      {"column_mm", f->slice().column_mm()},
                      {"row_mm", f->slice().row_mm()},
                      {"window", f->window()},
                      {"level", f->level()},
                      {"edges", {{"left", f->edges().left()}, {"right", f->edges().right()}, {"top", f->edges().top()},
                                 {"bottom", f->edges().bottom()}}},
                      {"bricks_total", f->bricks_total()},
                      {"bricks_skipped", f->bricks_skipped()},
                      {"bytes", f->image().size()},
                      {"ms", MsSince(t0)},
                      {"out", out}};
  if (src.lossy()) j["max_abs_err"] = src.max_abs_err();
  if (!why.empty()) j["note"] = why;
  std::cout << j.dump() << std::endl;
  return 0;
}

int Slice(const CliArgs& a) {
  const std::string& target = a.positional[1];
  absl::StatusOr<RenderCall> call = SliceCallFromFlags(a, target);
  if (!call.ok()) return ReportUsageError("voxcast", "slice", call.status());
  if (!a.Has("server")) {
    absl::StatusOr<SliceSource> src = LocalSource(target, a.Get("series"));
    if (!src.ok()) return Fail(src.status());
    return LocalSlice(a, *std::move(call), *std::move(src), target, nullptr);
  }
  VoxcastClient c(a.Get("server"), ClientOptions{a.Get("tls-ca"), TokenFromFlagOrEnvironment(a.Get("token"))});
  if (!c.status().ok()) return Fail(c.status());
  absl::StatusOr<v1::Codec> codec = CodecOf(a);
  if (a.Has("on-server") || *codec == v1::CODEC_ORIGINAL) {
    call->codec = *EncodingChoiceFromProto(*codec);
    return ServerSlice(c, a, *std::move(call), "");
  }
  auto received = std::make_shared<uint64_t>(0);
  absl::StatusOr<SliceSource> src = RemoteSource(c, target, *codec, received);
  if (!src.ok()) {
    // No compressed encoding to fetch (the original alone): the server draws it.
    if (src.status().code() == absl::StatusCode::kFailedPrecondition && *codec == v1::CODEC_UNSPECIFIED) {
      return ServerSlice(c, a, *std::move(call), absl::StrCat("rendered by the server: ", src.status().message()));
    }
    return Fail(src.status());
  }
  return LocalSlice(a, *std::move(call), *std::move(src), target, received);
}

// `measure`: values at points and the distance (or area) they span, on the server's voxels.
int Measure(const CliArgs& a) {
  absl::StatusOr<RenderCall> call = SliceCallFromFlags(a, a.positional[1]);
  if (!call.ok()) return ReportUsageError("voxcast", "measure", call.status());
  v1::MeasureRequest q;
  q.set_study_id(a.positional[1]);
  absl::StatusOr<v1::Codec> codec = CodecOf(a);
  q.set_codec(*codec);
  q.set_frame(call->view.frame);
  *q.mutable_on() = ToProto(*call);
  for (absl::string_view v : absl::StrSplit(a.Get("pixels"), ',', absl::SkipEmpty())) {
    double x;
    if (!absl::SimpleAtod(v, &x)) return ReportUsageError("voxcast", "measure", absl::InvalidArgumentError("--pixels x0,y0,x1,y1,..."));
    q.add_pixels(x);
  }
  q.set_polygon(a.Has("polygon"));
  VoxcastClient c(a.Get("server"), ClientOptions{a.Get("tls-ca"), TokenFromFlagOrEnvironment(a.Get("token"))});
  if (!c.status().ok()) return Fail(c.status());
  grpc::ClientContext ctx;
  c.PrepareContext(ctx);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(1));
  v1::MeasureResult r;
  grpc::Status s = c.renderer().Measure(&ctx, q, &r);
  if (!s.ok()) return Fail(absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message()));
  nlohmann::json points = nlohmann::json::array();
  for (int i = 0; i < r.values_size(); ++i) {
    points.push_back({{"mm", {r.patient_points(3 * i), r.patient_points(3 * i + 1), r.patient_points(3 * i + 2)}},
                      {"stored", r.stored_values(i)},
                      {"value", r.values(i)}});
  }
  nlohmann::json j = {{"study_id", a.positional[1]}, {"points", points}, {"unit", r.unit()}, {"distance_mm", r.distance_mm()}};
  if (q.polygon()) j["area_mm2"] = r.area_mm2();
  std::cout << j.dump() << std::endl;
  return 0;
}

CommandSpec& WithSliceFlags(CommandSpec& c) {
  return c.Choices("plane", {"axial", "coronal", "sagittal"})
      .Integers({"index", "frame", "quality"})
      .Text({"centre", "normal", "up", "size", "preset", "series", "server", "tls-ca", "token"})
      .Numbers({"pixel-mm", "slab", "window", "level"})
      .Choices("mode", {"avg", "mip", "minip"})
      .Choices("codec", {"esw", "keyblock", "original", "auto"});
}

}  // namespace

std::vector<CommandSpec> SliceCommands() {
  std::vector<CommandSpec> out;
  {
    CommandSpec c("slice",
                  "[--server ADDR] slice STUDY|FILE --plane axial|coronal|sagittal --index N | --normal X,Y,Z --up X,Y,Z\n"
                  "      [--centre X,Y,Z (mm)] [--pixel-mm MM (default native)] [--size WxH] [--slab MM --mode avg|mip|minip]\n"
                  "      [--window W --level L | --preset lung|mediastinum|bone|brain|abdomen|liver|auto] [--frame T]\n"
                  "      [--codec esw|keyblock|original] [--on-server] --out FILE.png|.jpg|.nrrd\n"
                  "      [--no-lossy-label] [--burn-orientation] [--burn-scale] [--burn-source]\n"
                  "      a slice at native spacing: of a local FILE (any input format, .esw/.kbk decoded region by\n"
                  "      region), or of a stored STUDY from the compressed units the slab crosses, decoded here\n"
                  "      (--on-server: rendered by the server)\n");
    WithSliceFlags(c).Positionals("a STUDY id or FILE", 1, 1)
        .Switches({"on-server", "no-lossy-label", "burn-orientation", "burn-scale", "burn-source"})
        .Extensions("out", {".png", ".jpg", ".jpeg", ".nrrd", ".nrrd.gz"})
        .Required("out", "--out FILE.png|.jpg|.nrrd");
    out.push_back(std::move(c));
  }
  {
    CommandSpec c("measure",
                  "--server ADDR measure STUDY (slice flags) --pixels X0,Y0,X1,Y1[,...] [--polygon]\n"
                  "      values (HU for CT) at pixels of that slice, the distance along them or the polygon's area (mm)\n");
    WithSliceFlags(c).Positionals("a STUDY id", 1, 1).Switches({"polygon"}).Text({"pixels", "out"})
        .Required("pixels", "--pixels X0,Y0,...")
        .Required("server", "--server ADDR");
    out.push_back(std::move(c));
  }
  return out;
}

int RunSliceCommand(const CliArgs& a) {
  const std::string& cmd = a.positional[0];
  if (cmd == "slice") return Slice(a);
  if (cmd == "measure") return Measure(a);
  return -1;
}

}  // namespace voxcast
