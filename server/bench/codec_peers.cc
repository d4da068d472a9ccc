#include "server/bench/codec_peers.h"

#include <charls/charls.h>
#include <openjpeg.h>
#include <zfp.h>
#include <zstd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"

namespace voxcast::bench {
namespace {

using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Tells the compiler `v` is read, so a timed loop whose result is otherwise unused stays.
template <typename T>
void KeepAlive(const T& v) {
  asm volatile("" : : "r,m"(v) : "memory");
}

// Brick timings: the median of this many repeats.
constexpr int kBrickRepeats = 7;

// Bytes of the seek-table entry a file needs per independently stored slice or frame.
constexpr uint64_t kSliceTableEntryBytes = 4;
constexpr uint64_t kFrameTableEntryBytes = 8;

struct ValueRange {
  int64_t lo = 0, hi = 0;
};

ValueRange IntegerRange(const Study& s) {
  const auto [lo, hi] = s.StoredRange();
  return {std::llround(lo), std::llround(hi)};
}

// Bits needed to hold the unsigned value v (at least 1).
int BitsFor(uint64_t v) {
  int b = 1;
  while (b < 64 && (v >> b) != 0) ++b;
  return b;
}

absl::Status CheckSupported(const Study& s, absl::string_view codec) {
  if (s.type() == VoxelType::kF32) {
    return absl::InvalidArgumentError(absl::StrCat(codec, ": f32 studies are not supported (integer voxels only)"));
  }
  const Dims& d = s.dims();
  if (d.x <= 0 || d.y <= 0 || d.z <= 0 || d.t <= 0) {
    return absl::InvalidArgumentError(absl::StrCat(codec, ": empty study"));
  }
  return absl::OkStatus();
}

// Calls f(T{}) with T the study's integer voxel type.
template <typename F>
decltype(auto) WithIntType(VoxelType type, F&& f) {
  switch (type) {
    case VoxelType::kU8: return f(uint8_t{});
    case VoxelType::kI16: return f(int16_t{});
    default: return f(uint16_t{});
  }
}

template <typename T>
T ClampTo(int64_t v) {
  return static_cast<T>(std::clamp<int64_t>(v, std::numeric_limits<T>::min(), std::numeric_limits<T>::max()));
}

// A zeroed study with the dims, type and every metadata field of `s`.
absl::StatusOr<Study> EmptyLike(const Study& s) {
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create(s.dims(), s.type()));
  out.bits_stored = s.bits_stored;
  out.rescale_slope = s.rescale_slope;
  out.rescale_intercept = s.rescale_intercept;
  out.spacing = s.spacing;
  out.origin = s.origin;
  out.direction = s.direction;
  out.acquisition = s.acquisition;
  out.modality = s.modality;
  out.patient_id = s.patient_id;
  out.study_uid = s.study_uid;
  out.series_uid = s.series_uid;
  out.series_description = s.series_description;
  out.source_format = s.source_format;
  out.frame_times_s = s.frame_times_s;
  return out;
}

// The brick block_decode_us times: kPeerBrickEdge^3 clipped to the volume, in the middle
// frame, its origin the multiple of kPeerBrickEdge nearest below the centred position (so
// it sits on the renderer's brick grid and on zfp's 4^3 grid).
struct Brick {
  int64_t x0 = 0, y0 = 0, z0 = 0, nx = 0, ny = 0, nz = 0, t = 0;
  int64_t Voxels() const { return nx * ny * nz; }
  int64_t Index(int64_t x, int64_t y, int64_t z) const { return ((z - z0) * ny + (y - y0)) * nx + (x - x0); }
};

Brick InteriorBrick(const Dims& d) {
  Brick b;
  auto axis = [](int64_t n, int64_t& start, int64_t& len) {
    len = std::min(kPeerBrickEdge, n);
    start = (n - len) / 2 / kPeerBrickEdge * kPeerBrickEdge;
  };
  axis(d.x, b.x0, b.nx);
  axis(d.y, b.y0, b.ny);
  axis(d.z, b.z0, b.nz);
  b.t = d.t / 2;
  return b;
}

// Largest |brick - decoded| over the brick: the random-access path must yield what the
// whole-study decode did.
template <typename T>
int64_t BrickMismatch(const std::vector<T>& brick, const Brick& b, const Study& decoded) {
  const auto frame = decoded.Frame<T>(b.t);
  int64_t worst = 0;
  for (int64_t z = b.z0; z < b.z0 + b.nz; ++z)
    for (int64_t y = b.y0; y < b.y0 + b.ny; ++y)
      for (int64_t x = b.x0; x < b.x0 + b.nx; ++x) {
        const int64_t d = int64_t{brick[b.Index(x, y, z)]} - int64_t{frame[decoded.Index(x, y, z)]};
        worst = std::max(worst, d < 0 ? -d : d);
      }
  return worst;
}

// Runs `fetch` (which fills a brick) kBrickRepeats times; the median in microseconds.
template <typename Fetch>
absl::StatusOr<double> TimeBrick(Fetch&& fetch) {
  std::vector<double> us;
  for (int r = 0; r < kBrickRepeats; ++r) {
    const auto t0 = Clock::now();
    VOXCAST_RETURN_IF_ERROR(fetch());
    us.push_back(1e6 * SecondsSince(t0));
  }
  return Median(us);
}

// ----- OpenJPEG ---------------------------------------------------------------------------

struct OpjCodecDeleter {
  void operator()(opj_codec_t* c) const { opj_destroy_codec(c); }
};
struct OpjStreamDeleter {
  void operator()(opj_stream_t* s) const { opj_stream_destroy(s); }
};
struct OpjImageDeleter {
  void operator()(opj_image_t* i) const { opj_image_destroy(i); }
};
using OpjCodec = std::unique_ptr<opj_codec_t, OpjCodecDeleter>;
using OpjStream = std::unique_ptr<opj_stream_t, OpjStreamDeleter>;
using OpjImage = std::unique_ptr<opj_image_t, OpjImageDeleter>;

// The first error message OpenJPEG reports, kept for the Status.
void OpjKeepFirst(const char* msg, void* user) {
  auto* s = static_cast<std::string*>(user);
  if (!s->empty() || msg == nullptr) return;
  *s = msg;
  while (!s->empty() && (s->back() == '\n' || s->back() == '\r')) s->pop_back();
}
void OpjQuiet(const char*, void*) {}

void OpjHandlers(opj_codec_t* codec, std::string* error) {
  opj_set_error_handler(codec, OpjKeepFirst, error);
  opj_set_warning_handler(codec, OpjQuiet, nullptr);
  opj_set_info_handler(codec, OpjQuiet, nullptr);
  // One thread whatever OPJ_NUM_THREADS says: the bench times single-core work.
  opj_codec_set_threads(codec, 0);
}

// Output stream into a growable buffer; the encoder skips and seeks back to patch markers.
struct OpjSink {
  std::vector<uint8_t> bytes;
  size_t pos = 0;
  void Reach(size_t end) {
    if (end > bytes.size()) bytes.resize(end);
  }
};
OPJ_SIZE_T OpjSinkWrite(void* buffer, OPJ_SIZE_T n, void* user) {
  auto* s = static_cast<OpjSink*>(user);
  s->Reach(s->pos + n);
  std::memcpy(s->bytes.data() + s->pos, buffer, n);
  s->pos += n;
  return n;
}
OPJ_OFF_T OpjSinkSkip(OPJ_OFF_T n, void* user) {
  auto* s = static_cast<OpjSink*>(user);
  if (static_cast<OPJ_OFF_T>(s->pos) + n < 0) return -1;
  s->pos = static_cast<size_t>(static_cast<OPJ_OFF_T>(s->pos) + n);
  s->Reach(s->pos);
  return n;
}
OPJ_BOOL OpjSinkSeek(OPJ_OFF_T to, void* user) {
  auto* s = static_cast<OpjSink*>(user);
  if (to < 0) return OPJ_FALSE;
  s->pos = static_cast<size_t>(to);
  s->Reach(s->pos);
  return OPJ_TRUE;
}

// Input stream over one codestream in memory.
struct OpjSource {
  const uint8_t* data;
  size_t size;
  size_t pos = 0;
};
OPJ_SIZE_T OpjSourceRead(void* buffer, OPJ_SIZE_T n, void* user) {
  auto* s = static_cast<OpjSource*>(user);
  if (s->pos >= s->size) return static_cast<OPJ_SIZE_T>(-1);
  const size_t k = std::min<size_t>(n, s->size - s->pos);
  std::memcpy(buffer, s->data + s->pos, k);
  s->pos += k;
  return k;
}
OPJ_OFF_T OpjSourceSkip(OPJ_OFF_T n, void* user) {
  auto* s = static_cast<OpjSource*>(user);
  const OPJ_OFF_T k = std::clamp<OPJ_OFF_T>(n, -static_cast<OPJ_OFF_T>(s->pos), static_cast<OPJ_OFF_T>(s->size - s->pos));
  s->pos = static_cast<size_t>(static_cast<OPJ_OFF_T>(s->pos) + k);
  return k;
}
OPJ_BOOL OpjSourceSeek(OPJ_OFF_T to, void* user) {
  auto* s = static_cast<OpjSource*>(user);
  if (to < 0 || static_cast<size_t>(to) > s->size) return OPJ_FALSE;
  s->pos = static_cast<size_t>(to);
  return OPJ_TRUE;
}

struct J2kSetup {
  int prec = 0;
  bool sgnd = false;
  bool lossless = true;
  float rate = 0;  // OpenJPEG's tcp_rates[0]: ratio to the raw size at `prec` bits; 0 = no truncation
  int resolutions = 6;
};

// `what` names frame and slice in errors.
absl::StatusOr<std::vector<uint8_t>> EncodeJ2k(opj_image_t* image, const J2kSetup& setup, const std::string& what) {
  opj_cparameters_t p;
  opj_set_default_encoder_parameters(&p);
  p.tcp_numlayers = 1;
  p.cp_disto_alloc = 1;
  p.tcp_rates[0] = setup.lossless ? 0.0f : setup.rate;
  p.irreversible = setup.lossless ? 0 : 1;
  p.numresolution = setup.resolutions;
  std::string error;
  OpjCodec codec(opj_create_compress(OPJ_CODEC_J2K));
  if (!codec) return absl::InternalError(absl::StrCat("openjpeg: ", what, ": cannot create the encoder"));
  OpjHandlers(codec.get(), &error);
  if (!opj_setup_encoder(codec.get(), &p, image)) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": encoder setup failed: ", error));
  }
  OpjSink sink;
  sink.bytes.reserve(static_cast<size_t>(image->x1) * image->y1 * 2);
  OpjStream stream(opj_stream_create(1 << 16, OPJ_FALSE));
  opj_stream_set_user_data(stream.get(), &sink, nullptr);
  opj_stream_set_write_function(stream.get(), OpjSinkWrite);
  opj_stream_set_skip_function(stream.get(), OpjSinkSkip);
  opj_stream_set_seek_function(stream.get(), OpjSinkSeek);
  if (!opj_start_compress(codec.get(), image, stream.get()) || !opj_encode(codec.get(), stream.get()) ||
      !opj_end_compress(codec.get(), stream.get())) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": encoding failed: ", error));
  }
  stream.reset();  // flushes what the stream still buffers
  return std::move(sink.bytes);
}

// Decodes one codestream, all of it or only the [x0,x1) x [y0,y1) area.
absl::StatusOr<OpjImage> DecodeJ2k(const std::vector<uint8_t>& cs, const Brick* area, const std::string& what) {
  std::string error;
  OpjCodec codec(opj_create_decompress(OPJ_CODEC_J2K));
  if (!codec) return absl::InternalError(absl::StrCat("openjpeg: ", what, ": cannot create the decoder"));
  OpjHandlers(codec.get(), &error);
  opj_dparameters_t p;
  opj_set_default_decoder_parameters(&p);
  if (!opj_setup_decoder(codec.get(), &p)) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": decoder setup failed: ", error));
  }
  OpjSource source{cs.data(), cs.size()};
  OpjStream stream(opj_stream_create(1 << 16, OPJ_TRUE));
  opj_stream_set_user_data(stream.get(), &source, nullptr);
  opj_stream_set_user_data_length(stream.get(), cs.size());
  opj_stream_set_read_function(stream.get(), OpjSourceRead);
  opj_stream_set_skip_function(stream.get(), OpjSourceSkip);
  opj_stream_set_seek_function(stream.get(), OpjSourceSeek);
  opj_image_t* raw = nullptr;
  if (!opj_read_header(stream.get(), codec.get(), &raw) || raw == nullptr) {
    if (raw) opj_image_destroy(raw);
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": cannot read the header: ", error));
  }
  OpjImage image(raw);
  if (area != nullptr &&
      !opj_set_decode_area(codec.get(), image.get(), static_cast<OPJ_INT32>(area->x0), static_cast<OPJ_INT32>(area->y0),
                           static_cast<OPJ_INT32>(area->x0 + area->nx), static_cast<OPJ_INT32>(area->y0 + area->ny))) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": cannot set the decode area: ", error));
  }
  if (!opj_decode(codec.get(), stream.get(), image.get()) || !opj_end_decompress(codec.get(), stream.get())) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": decoding failed: ", error));
  }
  if (image->numcomps != 1 || image->comps[0].data == nullptr) {
    return absl::InternalError(absl::StrCat("openjpeg: ", what, ": decoder returned no component"));
  }
  return image;
}

std::string SliceName(int64_t t, int64_t z) { return absl::StrCat("frame ", t, " slice ", z); }

template <typename T>
absl::Status RunOpenJpegTyped(const Study& s, const J2kSetup& setup, PeerResult& r) {
  const Dims& d = s.dims();
  const int64_t plane = d.x * d.y;
  std::vector<std::vector<uint8_t>> streams(static_cast<size_t>(d.t * d.z));

  // Encode. A fresh image per slice: OpenJPEG 2.5 encodes a single-tile image in place
  // and releases its sample buffer.
  opj_image_cmptparm_t cp;
  std::memset(&cp, 0, sizeof(cp));
  cp.dx = cp.dy = 1;
  cp.w = static_cast<OPJ_UINT32>(d.x);
  cp.h = static_cast<OPJ_UINT32>(d.y);
  cp.prec = static_cast<OPJ_UINT32>(setup.prec);
  cp.sgnd = setup.sgnd ? 1 : 0;
  auto t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    const auto frame = s.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z) {
      OpjImage image(opj_image_create(1, &cp, OPJ_CLRSPC_GRAY));
      if (!image || image->comps[0].data == nullptr) {
        return absl::InternalError(absl::StrCat("openjpeg: ", SliceName(t, z), ": cannot create the image"));
      }
      image->x0 = image->y0 = 0;
      image->x1 = cp.w;
      image->y1 = cp.h;
      const T* src = frame.data() + z * plane;
      OPJ_INT32* dst = image->comps[0].data;
      for (int64_t i = 0; i < plane; ++i) dst[i] = src[i];
      VOXCAST_ASSIGN_OR_RETURN(streams[t * d.z + z], EncodeJ2k(image.get(), setup, SliceName(t, z)));
    }
  }
  r.encode_s = SecondsSince(t0);
  r.bytes_out = 0;
  for (const auto& cs : streams) r.bytes_out += cs.size() + kSliceTableEntryBytes;

  // Decode the whole study.
  VOXCAST_ASSIGN_OR_RETURN(r.decoded, EmptyLike(s));
  t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    auto frame = r.decoded.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z) {
      VOXCAST_ASSIGN_OR_RETURN(OpjImage out, DecodeJ2k(streams[t * d.z + z], nullptr, SliceName(t, z)));
      const opj_image_comp_t& c = out->comps[0];
      if (c.w != cp.w || c.h != cp.h) {
        return absl::InternalError(absl::StrCat("openjpeg: ", SliceName(t, z), ": decoded ", c.w, "x", c.h));
      }
      T* dst = frame.data() + z * plane;
      for (int64_t i = 0; i < plane; ++i) dst[i] = ClampTo<T>(c.data[i]);
    }
  }
  r.decode_s = SecondsSince(t0);

  // One brick: its area of each of its slices.
  const Brick b = InteriorBrick(d);
  std::vector<T> brick(static_cast<size_t>(b.Voxels()));
  auto fetch = [&]() -> absl::Status {
    for (int64_t z = b.z0; z < b.z0 + b.nz; ++z) {
      VOXCAST_ASSIGN_OR_RETURN(OpjImage out, DecodeJ2k(streams[b.t * d.z + z], &b, SliceName(b.t, z)));
      const opj_image_comp_t& c = out->comps[0];
      if (c.w != b.nx || c.h != b.ny) {
        return absl::InternalError(absl::StrCat("openjpeg: ", SliceName(b.t, z), ": decoded area ", c.w, "x", c.h));
      }
      T* dst = brick.data() + (z - b.z0) * b.nx * b.ny;
      for (int64_t i = 0; i < b.nx * b.ny; ++i) dst[i] = ClampTo<T>(c.data[i]);
    }
    return absl::OkStatus();
  };
  VOXCAST_ASSIGN_OR_RETURN(r.block_decode_us, TimeBrick(fetch));
  r.params["brick_vs_full_max_abs_diff"] = BrickMismatch(brick, b, r.decoded);
  return absl::OkStatus();
}

// ----- zfp --------------------------------------------------------------------------------

// zfp's int32 path wants values in [-2^30, 2^30) (its decorrelating transform needs the
// headroom), and codes bit planes from the top: data left in the low bits would spend
// part of each block's fixed budget on empty planes. So, like zfp_promote_int16_to_int32,
// the p-bit span of the data is centred on zero and shifted up to fill 31 bits.
struct ZfpMapping {
  int64_t centre = 0;  // lo + 2^(p-1)
  int shift = 0;       // 31 - p
  int64_t lo = 0, hi = 0;  // decoded values are clamped to [lo, lo + 2^p - 1]

  int32_t Promote(int64_t v) const { return static_cast<int32_t>((v - centre) * (int64_t{1} << shift)); }
  int64_t Demote(int32_t x) const {
    const int64_t rounded = (int64_t{x} + (int64_t{1} << (shift - 1))) >> shift;  // round to nearest
    return std::clamp<int64_t>(rounded + centre, lo, hi);
  }
};

struct ZfpStreamDeleter {
  void operator()(zfp_stream* z) const { zfp_stream_close(z); }
};
struct BitStreamDeleter {
  void operator()(bitstream* b) const { stream_close(b); }
};
struct ZfpFieldDeleter {
  void operator()(zfp_field* f) const { zfp_field_free(f); }
};
using ZfpStream = std::unique_ptr<zfp_stream, ZfpStreamDeleter>;
using BitStream = std::unique_ptr<bitstream, BitStreamDeleter>;
using ZfpField = std::unique_ptr<zfp_field, ZfpFieldDeleter>;

// One frame's stream: header then fixed-size blocks. Words keep the buffer 64-bit aligned
// for zfp's bit stream.
struct ZfpFrame {
  std::vector<uint64_t> words;
  size_t bytes = 0;
};

template <typename T>
absl::Status RunZfpTyped(const Study& s, double rate, PeerResult& r) {
  const Dims& d = s.dims();
  const ValueRange range = IntegerRange(s);
  const int p = BitsFor(static_cast<uint64_t>(range.hi - range.lo));
  ZfpMapping map;
  map.lo = range.lo;
  map.centre = range.lo + (int64_t{1} << (p - 1));
  map.shift = 31 - p;
  map.hi = std::min<int64_t>(range.lo + (int64_t{1} << p) - 1, std::numeric_limits<T>::max());
  const auto nx = static_cast<size_t>(d.x), ny = static_cast<size_t>(d.y), nz = static_cast<size_t>(d.z);
  const size_t voxels = nx * ny * nz;

  std::vector<ZfpFrame> frames(static_cast<size_t>(d.t));
  std::vector<int32_t> values(voxels);
  size_t header_bits = 0;
  unsigned block_bits = 0;
  double actual_rate = 0;
  auto t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    const auto frame = s.Frame<T>(t);
    for (size_t i = 0; i < voxels; ++i) values[i] = map.Promote(frame[i]);
    ZfpField field(zfp_field_3d(values.data(), zfp_type_int32, nx, ny, nz));
    ZfpStream zfp(zfp_stream_open(nullptr));
    if (!field || !zfp) return absl::InternalError(absl::StrCat("zfp: frame ", t, ": cannot allocate the stream"));
    actual_rate = zfp_stream_set_rate(zfp.get(), rate, zfp_type_int32, 3, zfp_false);
    block_bits = zfp->maxbits;
    ZfpFrame& out = frames[t];
    out.words.resize((zfp_stream_maximum_size(zfp.get(), field.get()) + 7) / 8);
    BitStream bits(stream_open(out.words.data(), out.words.size() * 8));
    if (!bits) return absl::InternalError(absl::StrCat("zfp: frame ", t, ": cannot open the bit stream"));
    zfp_stream_set_bit_stream(zfp.get(), bits.get());
    zfp_stream_rewind(zfp.get());
    header_bits = zfp_write_header(zfp.get(), field.get(), ZFP_HEADER_FULL);
    if (header_bits == 0) return absl::InternalError(absl::StrCat("zfp: frame ", t, ": cannot write the header"));
    out.bytes = zfp_compress(zfp.get(), field.get());
    if (out.bytes == 0) return absl::InternalError(absl::StrCat("zfp: frame ", t, ": compression failed"));
    out.words.resize((out.bytes + 7) / 8);
  }
  r.encode_s = SecondsSince(t0);
  // Frames are of equal, known size: no table. Side data: lo (4 bytes) and the shift (1).
  r.bytes_out = 4 + 1;
  for (const ZfpFrame& f : frames) r.bytes_out += f.bytes;
  r.params["actual_rate"] = actual_rate;
  r.params["value_bits"] = p;
  r.params["shift"] = map.shift;

  VOXCAST_ASSIGN_OR_RETURN(r.decoded, EmptyLike(s));
  t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    BitStream bits(stream_open(frames[t].words.data(), frames[t].bytes));
    ZfpStream zfp(zfp_stream_open(bits.get()));
    ZfpField field(zfp_field_alloc());
    if (!bits || !zfp || !field) return absl::InternalError(absl::StrCat("zfp: frame ", t, ": cannot allocate the stream"));
    if (zfp_read_header(zfp.get(), field.get(), ZFP_HEADER_FULL) == 0 || field->type != zfp_type_int32 ||
        field->nx != nx || field->ny != ny || field->nz != nz) {
      return absl::InternalError(absl::StrCat("zfp: frame ", t, ": bad header"));
    }
    zfp_field_set_pointer(field.get(), values.data());
    if (zfp_decompress(zfp.get(), field.get()) == 0) {
      return absl::InternalError(absl::StrCat("zfp: frame ", t, ": decompression failed"));
    }
    auto frame = r.decoded.Frame<T>(t);
    for (size_t i = 0; i < voxels; ++i) frame[i] = static_cast<T>(map.Demote(values[i]));
  }
  r.decode_s = SecondsSince(t0);

  // Random access. A reader keeps the stream open with the parameters from the header;
  // one block is a seek to header + index * block_bits and one block decode.
  const Brick b = InteriorBrick(d);
  ZfpFrame& f = frames[b.t];
  BitStream bits(stream_open(f.words.data(), f.bytes));
  ZfpStream zfp(zfp_stream_open(bits.get()));
  if (!bits || !zfp) return absl::InternalError("zfp: cannot open the stream for random access");
  zfp_stream_set_rate(zfp.get(), rate, zfp_type_int32, 3, zfp_false);
  const size_t bx_count = (nx + 3) / 4, by_count = (ny + 3) / 4;
  auto seek_block = [&](int64_t bx, int64_t by, int64_t bz) {
    const uint64_t index = (static_cast<uint64_t>(bz) * by_count + by) * bx_count + bx;
    stream_rseek(bits.get(), header_bits + index * block_bits);
  };
  std::vector<T> brick(static_cast<size_t>(b.Voxels()));
  auto fetch = [&]() -> absl::Status {
    int32_t block[64];
    for (int64_t bz = b.z0 / 4; bz <= (b.z0 + b.nz - 1) / 4; ++bz)
      for (int64_t by = b.y0 / 4; by <= (b.y0 + b.ny - 1) / 4; ++by)
        for (int64_t bx = b.x0 / 4; bx <= (b.x0 + b.nx - 1) / 4; ++bx) {
          seek_block(bx, by, bz);
          zfp_decode_block_int32_3(zfp.get(), block);
          // Only the block's voxels inside the brick (and so inside the volume).
          for (int k = 0; k < 4; ++k) {
            const int64_t z = bz * 4 + k;
            if (z < b.z0 || z >= b.z0 + b.nz) continue;
            for (int j = 0; j < 4; ++j) {
              const int64_t y = by * 4 + j;
              if (y < b.y0 || y >= b.y0 + b.ny) continue;
              for (int i = 0; i < 4; ++i) {
                const int64_t x = bx * 4 + i;
                if (x < b.x0 || x >= b.x0 + b.nx) continue;
                brick[b.Index(x, y, z)] = static_cast<T>(map.Demote(block[(k * 4 + j) * 4 + i]));
              }
            }
          }
        }
    return absl::OkStatus();
  };
  VOXCAST_ASSIGN_OR_RETURN(r.block_decode_us, TimeBrick(fetch));
  r.params["brick_vs_full_max_abs_diff"] = BrickMismatch(brick, b, r.decoded);

  // One 4^3 block: too short to time alone, so a batch per repeat.
  constexpr int kCubesPerRepeat = 1000;
  T cube[64];
  std::vector<double> us;
  for (int rep = 0; rep < kBrickRepeats; ++rep) {
    const auto c0 = Clock::now();
    for (int n = 0; n < kCubesPerRepeat; ++n) {
      int32_t block[64];
      seek_block(b.x0 / 4, b.y0 / 4, b.z0 / 4);
      zfp_decode_block_int32_3(zfp.get(), block);
      for (int i = 0; i < 64; ++i) cube[i] = static_cast<T>(map.Demote(block[i]));
      KeepAlive(cube);
    }
    us.push_back(1e6 * SecondsSince(c0) / kCubesPerRepeat);
  }
  r.cube_decode_us = Median(us);
  return absl::OkStatus();
}

// ----- CharLS -----------------------------------------------------------------------------

struct CharlsEncoderDeleter {
  void operator()(charls_jpegls_encoder* e) const { charls_jpegls_encoder_destroy(e); }
};
struct CharlsDecoderDeleter {
  void operator()(charls_jpegls_decoder* d) const { charls_jpegls_decoder_destroy(d); }
};

absl::Status CharlsError(charls_jpegls_errc e, absl::string_view step, const std::string& what) {
  return absl::InternalError(absl::StrCat("charls: ", what, ": ", step, ": ", charls_get_error_message(e)));
}

#define VOXCAST_CHARLS_CHECK(call, step, what)                  \
  do {                                                          \
    const charls_jpegls_errc voxcast_charls_e = (call);         \
    if (voxcast_charls_e != charls_jpegls_errc::success) {      \
      return CharlsError(voxcast_charls_e, step, what);         \
    }                                                           \
  } while (false)

// `pixels` holds w*h samples of `bits` bits (uint8 for <= 8 bits, else uint16).
absl::StatusOr<std::vector<uint8_t>> EncodeJpegLs(const void* pixels, size_t pixel_bytes, uint32_t w, uint32_t h,
                                                  int bits, int near, const std::string& what) {
  std::unique_ptr<charls_jpegls_encoder, CharlsEncoderDeleter> enc(charls_jpegls_encoder_create());
  if (!enc) return absl::InternalError(absl::StrCat("charls: ", what, ": cannot create the encoder"));
  const charls_frame_info info{w, h, bits, 1};
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_set_frame_info(enc.get(), &info), "frame info", what);
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_set_near_lossless(enc.get(), near), "near-lossless", what);
  size_t capacity = 0;
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_get_estimated_destination_size(enc.get(), &capacity), "size", what);
  std::vector<uint8_t> out(capacity);
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_set_destination_buffer(enc.get(), out.data(), out.size()), "destination",
                       what);
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_encode_from_buffer(enc.get(), pixels, pixel_bytes, 0), "encode", what);
  size_t written = 0;
  VOXCAST_CHARLS_CHECK(charls_jpegls_encoder_get_bytes_written(enc.get(), &written), "bytes written", what);
  out.resize(written);
  return out;
}

absl::Status DecodeJpegLs(const std::vector<uint8_t>& cs, void* pixels, size_t pixel_bytes, const std::string& what) {
  std::unique_ptr<charls_jpegls_decoder, CharlsDecoderDeleter> dec(charls_jpegls_decoder_create());
  if (!dec) return absl::InternalError(absl::StrCat("charls: ", what, ": cannot create the decoder"));
  VOXCAST_CHARLS_CHECK(charls_jpegls_decoder_set_source_buffer(dec.get(), cs.data(), cs.size()), "source", what);
  VOXCAST_CHARLS_CHECK(charls_jpegls_decoder_read_header(dec.get()), "header", what);
  VOXCAST_CHARLS_CHECK(charls_jpegls_decoder_decode_to_buffer(dec.get(), pixels, pixel_bytes, 0), "decode", what);
  return absl::OkStatus();
}

template <typename T, typename S>  // S: the JPEG-LS sample container (uint8_t or uint16_t)
absl::Status RunCharlsTyped(const Study& s, int near, int bits, int64_t offset, PeerResult& r) {
  const Dims& d = s.dims();
  const int64_t plane = d.x * d.y;
  const auto w = static_cast<uint32_t>(d.x), h = static_cast<uint32_t>(d.y);
  std::vector<std::vector<uint8_t>> streams(static_cast<size_t>(d.t * d.z));
  std::vector<S> samples(static_cast<size_t>(plane));
  const size_t sample_bytes = samples.size() * sizeof(S);

  auto t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    const auto frame = s.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z) {
      const T* src = frame.data() + z * plane;
      for (int64_t i = 0; i < plane; ++i) samples[i] = static_cast<S>(int64_t{src[i]} - offset);
      VOXCAST_ASSIGN_OR_RETURN(streams[t * d.z + z],
                               EncodeJpegLs(samples.data(), sample_bytes, w, h, bits, near, SliceName(t, z)));
    }
  }
  r.encode_s = SecondsSince(t0);
  r.bytes_out = 4;  // the offset
  for (const auto& cs : streams) r.bytes_out += cs.size() + kSliceTableEntryBytes;

  VOXCAST_ASSIGN_OR_RETURN(r.decoded, EmptyLike(s));
  t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    auto frame = r.decoded.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z) {
      VOXCAST_RETURN_IF_ERROR(DecodeJpegLs(streams[t * d.z + z], samples.data(), sample_bytes, SliceName(t, z)));
      T* dst = frame.data() + z * plane;
      for (int64_t i = 0; i < plane; ++i) dst[i] = ClampTo<T>(int64_t{samples[i]} + offset);
    }
  }
  r.decode_s = SecondsSince(t0);

  // JPEG-LS has no random access inside a slice: a brick costs its whole slices.
  const Brick b = InteriorBrick(d);
  std::vector<T> brick(static_cast<size_t>(b.Voxels()));
  auto fetch = [&]() -> absl::Status {
    for (int64_t z = b.z0; z < b.z0 + b.nz; ++z) {
      VOXCAST_RETURN_IF_ERROR(DecodeJpegLs(streams[b.t * d.z + z], samples.data(), sample_bytes, SliceName(b.t, z)));
      for (int64_t y = b.y0; y < b.y0 + b.ny; ++y)
        for (int64_t x = b.x0; x < b.x0 + b.nx; ++x)
          brick[b.Index(x, y, z)] = ClampTo<T>(int64_t{samples[y * d.x + x]} + offset);
    }
    return absl::OkStatus();
  };
  VOXCAST_ASSIGN_OR_RETURN(r.block_decode_us, TimeBrick(fetch));
  r.params["brick_vs_full_max_abs_diff"] = BrickMismatch(brick, b, r.decoded);
  return absl::OkStatus();
}

// ----- zstd -------------------------------------------------------------------------------

struct ZstdCCtxDeleter {
  void operator()(ZSTD_CCtx* c) const { ZSTD_freeCCtx(c); }
};
struct ZstdDCtxDeleter {
  void operator()(ZSTD_DCtx* c) const { ZSTD_freeDCtx(c); }
};

template <typename T>
absl::Status RunZstdTyped(const Study& s, int level, PeerResult& r) {
  const Dims& d = s.dims();
  const size_t frame_bytes = s.FrameBytes();
  std::unique_ptr<ZSTD_CCtx, ZstdCCtxDeleter> cctx(ZSTD_createCCtx());
  std::unique_ptr<ZSTD_DCtx, ZstdDCtxDeleter> dctx(ZSTD_createDCtx());
  if (!cctx || !dctx) return absl::InternalError("zstd: cannot create the contexts");
  std::vector<std::vector<uint8_t>> streams(static_cast<size_t>(d.t));

  auto t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) {
    std::vector<uint8_t>& out = streams[t];
    out.resize(ZSTD_compressBound(frame_bytes));
    const auto src = s.FrameBytesView(t);
    const size_t n = ZSTD_compressCCtx(cctx.get(), out.data(), out.size(), src.data(), src.size(), level);
    if (ZSTD_isError(n)) return absl::InternalError(absl::StrCat("zstd: frame ", t, ": ", ZSTD_getErrorName(n)));
    out.resize(n);
  }
  r.encode_s = SecondsSince(t0);
  r.bytes_out = 0;
  for (const auto& f : streams) r.bytes_out += f.size() + kFrameTableEntryBytes;

  VOXCAST_ASSIGN_OR_RETURN(r.decoded, EmptyLike(s));
  auto decode_frame = [&](int64_t t, std::byte* dst) -> absl::Status {
    const size_t n = ZSTD_decompressDCtx(dctx.get(), dst, frame_bytes, streams[t].data(), streams[t].size());
    if (ZSTD_isError(n)) return absl::InternalError(absl::StrCat("zstd: frame ", t, ": ", ZSTD_getErrorName(n)));
    if (n != frame_bytes) {
      return absl::InternalError(absl::StrCat("zstd: frame ", t, ": ", n, " bytes, expected ", frame_bytes));
    }
    return absl::OkStatus();
  };
  t0 = Clock::now();
  for (int64_t t = 0; t < d.t; ++t) VOXCAST_RETURN_IF_ERROR(decode_frame(t, r.decoded.FrameBytesMutable(t).data()));
  r.decode_s = SecondsSince(t0);

  // One zstd frame per study frame: a brick costs its whole frame.
  const Brick b = InteriorBrick(d);
  std::vector<T> scratch(static_cast<size_t>(d.VoxelsPerFrame()));
  std::vector<T> brick(static_cast<size_t>(b.Voxels()));
  auto fetch = [&]() -> absl::Status {
    VOXCAST_RETURN_IF_ERROR(decode_frame(b.t, reinterpret_cast<std::byte*>(scratch.data())));
    for (int64_t z = b.z0; z < b.z0 + b.nz; ++z)
      for (int64_t y = b.y0; y < b.y0 + b.ny; ++y)
        std::memcpy(&brick[b.Index(b.x0, y, z)], &scratch[s.Index(b.x0, y, z)], b.nx * sizeof(T));
    return absl::OkStatus();
  };
  VOXCAST_ASSIGN_OR_RETURN(r.block_decode_us, TimeBrick(fetch));
  r.params["brick_vs_full_max_abs_diff"] = BrickMismatch(brick, b, r.decoded);
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<PeerResult> RunOpenJpeg(const Study& s, double target_cr) {
  VOXCAST_RETURN_IF_ERROR(CheckSupported(s, "openjpeg"));
  if (!std::isfinite(target_cr)) return absl::InvalidArgumentError("openjpeg: target_cr must be finite");
  const Dims& d = s.dims();
  if (d.x > std::numeric_limits<OPJ_INT32>::max() / 2 || d.y > std::numeric_limits<OPJ_INT32>::max() / 2) {
    return absl::InvalidArgumentError("openjpeg: slice too large");
  }
  const ValueRange range = IntegerRange(s);
  J2kSetup setup;
  // Signed data: the smallest two's-complement precision holding [lo, hi]; else unsigned.
  setup.sgnd = range.lo < 0;
  setup.prec = setup.sgnd ? 1 + BitsFor(static_cast<uint64_t>(std::max(-range.lo - 1, range.hi)))
                          : BitsFor(static_cast<uint64_t>(range.hi));
  setup.lossless = target_cr <= 1;
  // OpenJPEG's rate is relative to the raw size at `prec` bits per sample; the target is
  // relative to the container (8 * VoxelSize bits), so scale it by prec / container bits.
  // A rate at or below 1 asks for no truncation.
  const double container_bits = 8.0 * VoxelSize(s.type());
  const double rate = target_cr * setup.prec / container_bits;
  setup.rate = setup.lossless || rate <= 1 ? 0.0f : static_cast<float>(rate);
  // Up to 6 resolution levels, fewer where the slice is too small for them.
  const int64_t shortest = std::min(d.x, d.y);
  while (setup.resolutions > 1 && (int64_t{1} << (setup.resolutions - 1)) > shortest) --setup.resolutions;

  PeerResult r;
  r.codec = "openjpeg";
  if (setup.lossless) {
    r.params = {{"mode", "lossless"}};
  } else {
    r.params = {{"mode", "lossy"}, {"target_cr", target_cr}, {"opj_rate", setup.rate}};
  }
  r.params["prec"] = setup.prec;
  r.params["sgnd"] = setup.sgnd;
  r.params["resolutions"] = setup.resolutions;
  VOXCAST_RETURN_IF_ERROR(
      WithIntType(s.type(), [&](auto tag) { return RunOpenJpegTyped<decltype(tag)>(s, setup, r); }));
  return r;
}

absl::StatusOr<PeerResult> RunZfpFixedRate(const Study& s, double rate) {
  VOXCAST_RETURN_IF_ERROR(CheckSupported(s, "zfp"));
  if (!(rate > 0) || rate > 32) {
    return absl::InvalidArgumentError(absl::StrCat("zfp: rate must be in (0, 32] bits per value, got ", rate));
  }
  if (rate * 64 < 1) return absl::InvalidArgumentError(absl::StrCat("zfp: rate ", rate, " leaves no bit per block"));
  PeerResult r;
  r.codec = "zfp";
  r.params = {{"rate", rate}};
  VOXCAST_RETURN_IF_ERROR(WithIntType(s.type(), [&](auto tag) { return RunZfpTyped<decltype(tag)>(s, rate, r); }));
  return r;
}

absl::StatusOr<PeerResult> RunCharls(const Study& s, int near_lossless) {
  VOXCAST_RETURN_IF_ERROR(CheckSupported(s, "charls"));
  const Dims& d = s.dims();
  if (d.x > 65535 || d.y > 65535) return absl::InvalidArgumentError("charls: JPEG-LS slices are at most 65535 wide");
  const ValueRange range = IntegerRange(s);
  // JPEG-LS samples are unsigned: code v - lo, at the bits that span needs (2..16).
  const int bits = std::max(2, BitsFor(static_cast<uint64_t>(range.hi - range.lo)));
  const int max_near = std::min(255, ((1 << bits) - 1) / 2);
  if (near_lossless < 0 || near_lossless > max_near) {
    return absl::InvalidArgumentError(
        absl::StrCat("charls: near must be in [0, ", max_near, "] for ", bits, "-bit data, got ", near_lossless));
  }
  PeerResult r;
  r.codec = "charls";
  r.params = {{"near", near_lossless}, {"bits", bits}, {"offset", range.lo}};
  VOXCAST_RETURN_IF_ERROR(WithIntType(s.type(), [&](auto tag) {
    using T = decltype(tag);
    return bits <= 8 ? RunCharlsTyped<T, uint8_t>(s, near_lossless, bits, range.lo, r)
                     : RunCharlsTyped<T, uint16_t>(s, near_lossless, bits, range.lo, r);
  }));
  return r;
}

absl::StatusOr<PeerResult> RunZstd(const Study& s, int level) {
  VOXCAST_RETURN_IF_ERROR(CheckSupported(s, "zstd"));
  if (level < ZSTD_minCLevel() || level > ZSTD_maxCLevel()) {
    return absl::InvalidArgumentError(
        absl::StrCat("zstd: level must be in [", ZSTD_minCLevel(), ", ", ZSTD_maxCLevel(), "], got ", level));
  }
  PeerResult r;
  r.codec = "zstd";
  r.params = {{"level", level}};
  VOXCAST_RETURN_IF_ERROR(WithIntType(s.type(), [&](auto tag) { return RunZstdTyped<decltype(tag)>(s, level, r); }));
  return r;
}

}  // namespace voxcast::bench
