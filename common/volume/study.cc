#include "common/volume/study.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#include "absl/strings/str_cat.h"

namespace voxcast {

size_t VoxelSize(VoxelType type) {
  switch (type) {
    case VoxelType::kU8: return 1;
    case VoxelType::kI16: return 2;
    case VoxelType::kU16: return 2;
    case VoxelType::kF32: return 4;
  }
  return 1;
}

absl::string_view VoxelTypeName(VoxelType type) {
  switch (type) {
    case VoxelType::kU8: return "u8";
    case VoxelType::kI16: return "i16";
    case VoxelType::kU16: return "u16";
    case VoxelType::kF32: return "f32";
  }
  return "?";
}

namespace {

// The code point of the valid UTF-8 sequence at `s[i]` and its length; length 0 when none
// starts there (overlong forms, surrogates and code points past U+10FFFF are invalid).
std::pair<uint32_t, size_t> DecodeUtf8(absl::string_view s, size_t i) {
  const auto b = [&](size_t k) { return static_cast<uint8_t>(s[k]); };
  const uint8_t c = b(i);
  if (c < 0x80) return {c, 1};
  size_t n = 0;
  uint32_t cp = 0, min = 0;
  if ((c & 0xE0) == 0xC0) n = 2, cp = c & 0x1F, min = 0x80;
  else if ((c & 0xF0) == 0xE0) n = 3, cp = c & 0x0F, min = 0x800;
  else if ((c & 0xF8) == 0xF0) n = 4, cp = c & 0x07, min = 0x10000;
  else return {0, 0};
  if (i + n > s.size()) return {0, 0};
  for (size_t k = 1; k < n; ++k) {
    if ((b(i + k) & 0xC0) != 0x80) return {0, 0};
    cp = (cp << 6) | (b(i + k) & 0x3F);
  }
  if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return {0, 0};
  return {cp, n};
}

void AppendUtf8(uint32_t cp, std::string& out) {
  if (cp < 0x80) {
    out += static_cast<char>(cp);
  } else if (cp < 0x800) {
    out += static_cast<char>(0xC0 | (cp >> 6));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else if (cp < 0x10000) {
    out += static_cast<char>(0xE0 | (cp >> 12));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  } else {
    out += static_cast<char>(0xF0 | (cp >> 18));
    out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
    out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
    out += static_cast<char>(0x80 | (cp & 0x3F));
  }
}

bool AllDigits(absl::string_view s) {
  for (char c : s) {
    if (c < '0' || c > '9') return false;
  }
  return true;
}

}  // namespace

std::string CleanIdentityText(absl::string_view raw) {
  std::string out;
  out.reserve(std::min(raw.size(), kMaxIdentityBytes));
  size_t keep = 0;  // bytes of `out` that end a whole character within the bound
  for (size_t i = 0; i < raw.size() && out.size() <= kMaxIdentityBytes;) {
    auto [cp, n] = DecodeUtf8(raw, i);
    if (n == 0) {  // not UTF-8 here: the byte as ISO 8859-1
      cp = static_cast<uint8_t>(raw[i]);
      n = 1;
    }
    i += n;
    if (cp < 0x20 || (cp >= 0x7F && cp < 0xA0)) cp = ' ';
    AppendUtf8(cp, out);
    if (out.size() <= kMaxIdentityBytes) keep = out.size();
  }
  out.resize(keep);
  const size_t first = out.find_first_not_of(' ');
  if (first == std::string::npos) return "";
  return out.substr(first, out.find_last_not_of(' ') - first + 1);
}

bool IsDicomDate(absl::string_view date) {
  if (date.size() != 8 || !AllDigits(date)) return false;
  const int year = std::stoi(std::string(date.substr(0, 4)));
  const int month = std::stoi(std::string(date.substr(4, 2)));
  const int day = std::stoi(std::string(date.substr(6, 2)));
  if (year < 1 || month < 1 || month > 12 || day < 1) return false;
  static constexpr int kDays[] = {31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
  const bool leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
  return day <= kDays[month - 1] + (month == 2 && leap ? 1 : 0);
}

std::string NormalizeDicomDate(absl::string_view raw) {
  std::string d(raw);
  if (d.size() == 10 && d[4] == '.' && d[7] == '.') d = d.substr(0, 4) + d.substr(5, 2) + d.substr(8, 2);
  return IsDicomDate(d) ? d : "";
}

absl::StatusOr<VoxelType> ParseVoxelType(absl::string_view name) {
  if (name == "u8") return VoxelType::kU8;
  if (name == "i16") return VoxelType::kI16;
  if (name == "u16") return VoxelType::kU16;
  if (name == "f32") return VoxelType::kF32;
  return absl::InvalidArgumentError(absl::StrCat("unknown voxel type '", name, "'"));
}

Study Study::Shell(const Study& metadata, Dims dims, VoxelType type) {
  Study s = metadata;
  s.frames_.clear();
  s.dims_ = dims;
  s.type_ = type;
  if (s.frame_times_s.size() != static_cast<size_t>(dims.t)) s.frame_times_s.clear();
  return s;
}

FrameBuffer::FrameBuffer(size_t bytes, bool zeroed)
    : data_(zeroed ? std::make_unique<std::byte[]>(bytes) : std::make_unique_for_overwrite<std::byte[]>(bytes)),
      size_(bytes) {}

FrameBuffer::FrameBuffer(const FrameBuffer& o) : size_(o.size_) {
  if (o.data_) {
    data_ = std::make_unique_for_overwrite<std::byte[]>(size_);
    std::memcpy(data_.get(), o.data_.get(), size_);
  }
}

FrameBuffer& FrameBuffer::operator=(const FrameBuffer& o) {
  if (this != &o) *this = FrameBuffer(o);
  return *this;
}

absl::StatusOr<Study> Study::Create(Dims dims, VoxelType type) { return Allocate(dims, type, /*zeroed=*/true); }

absl::StatusOr<Study> Study::CreateUninitialized(Dims dims, VoxelType type) {
  return Allocate(dims, type, /*zeroed=*/false);
}

absl::StatusOr<Study> Study::Allocate(Dims dims, VoxelType type, bool zeroed) {
  if (dims.x <= 0 || dims.y <= 0 || dims.z <= 0 || dims.t <= 0) {
    return absl::InvalidArgumentError(absl::StrCat("study dims must be positive, got ", dims.x,
                                                   "x", dims.y, "x", dims.z, "x", dims.t));
  }
  // 2^40 bytes is far beyond any scan; it keeps the products below from overflowing.
  constexpr int64_t kMaxBytes = int64_t{1} << 40;
  const double bytes = static_cast<double>(dims.x) * dims.y * dims.z * dims.t * VoxelSize(type);
  if (bytes > static_cast<double>(kMaxBytes)) {
    return absl::ResourceExhaustedError(absl::StrCat("study of ", dims.x, "x", dims.y, "x",
                                                     dims.z, "x", dims.t, " voxels is too large"));
  }
  Study s;
  s.dims_ = dims;
  s.type_ = type;
  s.bits_stored = static_cast<int>(VoxelSize(type) * 8);
  s.frames_.reserve(dims.t);
  for (int64_t t = 0; t < dims.t; ++t) s.frames_.emplace_back(s.FrameBytes(), zeroed);
  s.frame_times_s.assign(dims.t, 0.0);
  return s;
}

double Study::StoredValue(int64_t x, int64_t y, int64_t z, int64_t t) const {
  const int64_t i = Index(x, y, z);
  switch (type_) {
    case VoxelType::kU8: return Frame<uint8_t>(t)[i];
    case VoxelType::kI16: return Frame<int16_t>(t)[i];
    case VoxelType::kU16: return Frame<uint16_t>(t)[i];
    case VoxelType::kF32: return Frame<float>(t)[i];
  }
  return 0;
}

namespace {
template <typename T>
void Extend(std::span<const T> v, double& lo, double& hi) {
  if constexpr (std::is_floating_point_v<T>) {
    for (T x : v) {
      if (std::isnan(x)) continue;
      lo = std::min<double>(lo, x);
      hi = std::max<double>(hi, x);
    }
  } else {
    T a = std::numeric_limits<T>::max(), b = std::numeric_limits<T>::lowest();
    for (T x : v) {
      a = x < a ? x : a;
      b = x > b ? x : b;
    }
    if (!v.empty()) {
      lo = std::min<double>(lo, a);
      hi = std::max<double>(hi, b);
    }
  }
}
}  // namespace

std::pair<double, double> Study::StoredRange(int64_t t) const {
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  switch (type_) {
    case VoxelType::kU8: Extend(Frame<uint8_t>(t), lo, hi); break;
    case VoxelType::kI16: Extend(Frame<int16_t>(t), lo, hi); break;
    case VoxelType::kU16: Extend(Frame<uint16_t>(t), lo, hi); break;
    case VoxelType::kF32: Extend(Frame<float>(t), lo, hi); break;
  }
  if (lo > hi) return {0.0, 0.0};  // all NaN
  return {lo, hi};
}

std::pair<double, double> Study::StoredRange() const {
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (int64_t t = 0; t < dims_.t; ++t) {
    auto [a, b] = StoredRange(t);
    lo = std::min(lo, a);
    hi = std::max(hi, b);
  }
  if (lo > hi) return {0.0, 0.0};
  return {lo, hi};
}

absl::Status ValidateGeometry(const Study& s, absl::string_view what) {
  for (int i = 0; i < 3; ++i) {
    if (!(std::isfinite(s.spacing[i]) && s.spacing[i] > 0)) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": spacing ", s.spacing[i], " along axis ", i,
                                                     " (spacings must be finite and positive)"));
    }
    if (!std::isfinite(s.origin[i])) return absl::InvalidArgumentError(absl::StrCat(what, ": origin is not finite"));
  }
  const auto& d = s.direction;
  for (int i = 0; i < 3; ++i) {
    const double l = std::sqrt(d[3 * i] * d[3 * i] + d[3 * i + 1] * d[3 * i + 1] + d[3 * i + 2] * d[3 * i + 2]);
    if (!(std::abs(l - 1) < 1e-3)) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": direction axis ", i, " is not a unit vector"));
    }
  }
  const double det = d[0] * (d[4] * d[8] - d[5] * d[7]) - d[1] * (d[3] * d[8] - d[5] * d[6]) +
                     d[2] * (d[3] * d[7] - d[4] * d[6]);
  if (!(std::abs(det) > 1e-6)) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": direction axes are parallel (degenerate geometry)"));
  }
  if (!(std::isfinite(s.rescale_slope) && s.rescale_slope != 0)) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": rescale slope ", s.rescale_slope, " (must be finite and not 0)"));
  }
  if (!std::isfinite(s.rescale_intercept)) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": rescale intercept ", s.rescale_intercept, " is not finite"));
  }
  for (double t : s.frame_times_s) {
    if (!std::isfinite(t)) return absl::InvalidArgumentError(absl::StrCat(what, ": a frame time is not finite"));
  }
  return absl::OkStatus();
}

absl::Status ValidateStudy(const Study& s, absl::string_view what) {
  if (absl::Status g = ValidateGeometry(s, what); !g.ok()) return g;
  if (s.type() != VoxelType::kF32 || !s.has_voxels()) return absl::OkStatus();
  int64_t bad = 0, first_t = -1, first_i = 0;
  float first = 0;
  for (int64_t t = 0; t < s.dims().t; ++t) {
    const std::span<const float> f = s.Frame<float>(t);
    for (size_t i = 0; i < f.size(); ++i) {
      if (std::isfinite(f[i])) continue;
      if (bad++ == 0) {
        first_t = t;
        first_i = static_cast<int64_t>(i);
        first = f[i];
      }
    }
  }
  if (bad == 0) return absl::OkStatus();
  const Dims& d = s.dims();
  return absl::InvalidArgumentError(absl::StrCat(what, ": ", bad, bad == 1 ? " voxel is" : " voxels are",
                                                 " not finite (the first, ", std::isnan(first) ? "NaN" : first > 0 ? "+inf" : "-inf",
                                                 ", at frame ", first_t, " voxel (", first_i % d.x, ",", (first_i / d.x) % d.y, ",",
                                                 first_i / (d.x * d.y), ")); float volumes must hold finite values"));
}

absl::Status SetGridAxes(Study& study, const std::array<std::array<double, 3>, 3>& axes,
                         absl::string_view what) {
  std::array<std::array<double, 3>, 3> a = axes;
  auto norm = [](const std::array<double, 3>& v) {
    return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
  };
  for (const auto& v : a) {
    for (double c : v) {
      if (!std::isfinite(c)) {
        return absl::InvalidArgumentError(absl::StrCat(what, ": axis vector is not finite"));
      }
    }
  }
  if (norm(a[2]) == 0 && norm(a[0]) > 0 && norm(a[1]) > 0) {
    const auto& u = a[0];
    const auto& v = a[1];
    std::array<double, 3> n = {u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2],
                               u[0] * v[1] - u[1] * v[0]};
    const double l = norm(n);
    if (l > 0) a[2] = {n[0] / l, n[1] / l, n[2] / l};
  }
  for (int i = 0; i < 3; ++i) {
    const double l = norm(a[i]);
    if (l <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": axis ", i, " has zero length (degenerate geometry)"));
    }
    study.spacing[i] = l;
    for (int k = 0; k < 3; ++k) study.direction[3 * i + k] = a[i][k] / l;
  }
  const auto& d = study.direction;
  const double det = d[0] * (d[4] * d[8] - d[5] * d[7]) - d[1] * (d[3] * d[8] - d[5] * d[6]) +
                     d[2] * (d[3] * d[7] - d[4] * d[6]);
  if (std::abs(det) < 1e-6) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": axis vectors are parallel (degenerate geometry)"));
  }
  return absl::OkStatus();
}

namespace {
template <typename Out>
std::vector<Out> FrameAs(const Study& study, int64_t t) {
  std::vector<Out> out(study.dims().VoxelsPerFrame());
  auto copy = [&](auto span) {
    for (size_t i = 0; i < out.size(); ++i) out[i] = static_cast<Out>(span[i]);
  };
  switch (study.type()) {
    case VoxelType::kU8: copy(study.Frame<uint8_t>(t)); break;
    case VoxelType::kI16: copy(study.Frame<int16_t>(t)); break;
    case VoxelType::kU16: copy(study.Frame<uint16_t>(t)); break;
    case VoxelType::kF32: copy(study.Frame<float>(t)); break;
  }
  return out;
}
}  // namespace

std::vector<double> FrameAsDouble(const Study& study, int64_t t) { return FrameAs<double>(study, t); }
std::vector<float> FrameAsFloat(const Study& study, int64_t t) { return FrameAs<float>(study, t); }

}  // namespace voxcast
