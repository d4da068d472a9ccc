#include "server/render/overlay.h"

#include <ft2build.h>
#include FT_FREETYPE_H

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <optional>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"

namespace voxcast {
namespace {

using Rgb = std::array<float, 3>;
constexpr Rgb kWhite = {1, 1, 1};
constexpr Rgb kAmber = {1.0f, 0.72f, 0.0f};  // the colour viewers give warnings
constexpr float kOutlineOpacity = 0.85f;

// Coverage 0..1 of a shape, row-major, `w` x `h`.
struct Mask {
  int w = 0, h = 0;
  std::vector<float> a;
};

// The one FreeType library and face of the process: FreeType objects are not thread-safe, so
// every use holds the lock (text is a few glyphs per frame; compositing happens outside it).
class Font {
 public:
  absl::StatusOr<Mask> Text(const std::string& path, const std::string& text, int px) {
    std::lock_guard<std::mutex> lock(mu_);
    VOXCAST_RETURN_IF_ERROR(Load(path));
    if (FT_Error e = FT_Set_Pixel_Sizes(face_, 0, static_cast<FT_UInt>(px))) {
      return absl::InternalError(absl::StrCat("overlay font ", path, ": no ", px, " px size (FreeType error ", e, ")"));
    }
    const FT_Size_Metrics& m = face_->size->metrics;
    const int ascent = static_cast<int>((m.ascender + 63) >> 6), descent = static_cast<int>((-m.descender + 63) >> 6);
    struct Glyph {
      int x, y, w, h;
      std::vector<uint8_t> gray;
    };
    std::vector<Glyph> glyphs;
    int pen = 0, lo = 0, hi = 0;
    FT_UInt previous = 0;
    for (unsigned char c : text) {
      const FT_UInt index = FT_Get_Char_Index(face_, c);
      if (previous && index && FT_HAS_KERNING(face_)) {
        FT_Vector k;
        if (FT_Get_Kerning(face_, previous, index, FT_KERNING_DEFAULT, &k) == 0) pen += static_cast<int>(k.x >> 6);
      }
      previous = index;
      // Outlines only: an embedded bitmap strike may be 1 bit a pixel, which the copy below
      // does not read. A glyph that does not render is a gap.
      if (FT_Load_Glyph(face_, index, FT_LOAD_RENDER | FT_LOAD_NO_BITMAP) != 0) continue;
      const FT_GlyphSlot g = face_->glyph;
      const FT_Bitmap& b = g->bitmap;
      if (b.pixel_mode != FT_PIXEL_MODE_GRAY || b.pitch < static_cast<int>(b.width)) continue;
      Glyph out{pen + g->bitmap_left, ascent - g->bitmap_top, static_cast<int>(b.width), static_cast<int>(b.rows), {}};
      out.gray.resize(static_cast<size_t>(out.w) * out.h);
      for (int y = 0; y < out.h; ++y) {
        for (int x = 0; x < out.w; ++x) out.gray[y * out.w + x] = b.buffer[y * b.pitch + x];
      }
      lo = std::min(lo, out.x);
      hi = std::max(hi, out.x + out.w);
      pen += static_cast<int>(g->advance.x >> 6);
      glyphs.push_back(std::move(out));
    }
    hi = std::max(hi, pen);
    Mask mask;
    mask.w = hi - lo;
    mask.h = ascent + descent;
    mask.a.assign(static_cast<size_t>(mask.w) * mask.h, 0.0f);
    for (const Glyph& g : glyphs) {
      for (int y = 0; y < g.h; ++y) {
        for (int x = 0; x < g.w; ++x) {
          const int mx = g.x - lo + x, my = g.y + y;
          if (mx < 0 || my < 0 || mx >= mask.w || my >= mask.h) continue;
          float& v = mask.a[static_cast<size_t>(my) * mask.w + mx];
          v = std::max(v, g.gray[y * g.w + x] / 255.0f);
        }
      }
    }
    return mask;
  }

 private:
  absl::Status Load(const std::string& path) {
    if (!library_ && FT_Init_FreeType(&library_) != 0) {
      library_ = nullptr;
      return absl::InternalError("overlay: FreeType does not initialise");
    }
    if (face_ && path == path_) return absl::OkStatus();
    if (face_) FT_Done_Face(face_), face_ = nullptr;
    if (FT_Error e = FT_New_Face(library_, path.c_str(), 0, &face_)) {
      face_ = nullptr;
      return absl::FailedPreconditionError(
          absl::StrCat("overlay font ", path, " cannot be loaded (FreeType error ", e,
                       "): install fonts-dejavu-core or name a TrueType font in VOXCAST_FONT"));
    }
    path_ = path;
    return absl::OkStatus();
  }

  std::mutex mu_;
  FT_Library library_ = nullptr;
  FT_Face face_ = nullptr;
  std::string path_;
};

Font& TheFont() {
  static Font* font = new Font;  // for the process's life, as FreeType's own state
  return *font;
}

// `m` grown by `r` pixels on every side, each pixel the largest coverage within distance r.
Mask Dilate(const Mask& m, int r) {
  Mask out;
  out.w = m.w + 2 * r;
  out.h = m.h + 2 * r;
  out.a.assign(static_cast<size_t>(out.w) * out.h, 0.0f);
  for (int y = 0; y < m.h; ++y) {
    for (int x = 0; x < m.w; ++x) {
      const float v = m.a[static_cast<size_t>(y) * m.w + x];
      if (v <= 0) continue;
      for (int dy = -r; dy <= r; ++dy) {
        for (int dx = -r; dx <= r; ++dx) {
          if (dx * dx + dy * dy > r * r) continue;
          float& o = out.a[static_cast<size_t>(y + r + dy) * out.w + (x + r + dx)];
          o = std::max(o, v);
        }
      }
    }
  }
  return out;
}

// `colour` at `opacity` times the mask's coverage over the premultiplied image, with the
// mask's top-left at (x0, y0); what falls outside the image is dropped.
void Paint(RenderImage& image, const Mask& m, int x0, int y0, const Rgb& colour, float opacity) {
  for (int y = std::max(0, -y0); y < m.h && y0 + y < image.height; ++y) {
    for (int x = std::max(0, -x0); x < m.w && x0 + x < image.width; ++x) {
      const float a = opacity * m.a[static_cast<size_t>(y) * m.w + x];
      if (a <= 0) continue;
      float* p = &image.rgba[(static_cast<size_t>(y0 + y) * image.width + (x0 + x)) * 4];
      for (int c = 0; c < 3; ++c) p[c] = colour[c] * a + p[c] * (1 - a);
      p[3] = a + p[3] * (1 - a);
    }
  }
}

// A shape placed on the image: drawn as its dark outline, then itself.
struct Mark {
  Mask mask;
  int x = 0, y = 0;
  Rgb colour = kWhite;
  int outline = 1;
  // Its extent with the outline: [x0, x1) x [y0, y1).
  int x0() const { return x - outline; }
  int y0() const { return y - outline; }
  int x1() const { return x + mask.w + outline; }
  int y1() const { return y + mask.h + outline; }
  bool Meets(const Mark& o) const { return x0() < o.x1() && o.x0() < x1() && y0() < o.y1() && o.y0() < y1(); }
};

void Draw(RenderImage& image, const Mark& mark) {
  Paint(image, Dilate(mark.mask, mark.outline), mark.x0(), mark.y0(), {0, 0, 0}, kOutlineOpacity);
  Paint(image, mark.mask, mark.x, mark.y, mark.colour, 1.0f);
}

int OutlineFor(int px) { return std::max(1, static_cast<int>(std::lround(px / 12.0))); }

// The scale bar's shape: a bar `thickness` high along the bottom with a tick of `tick`
// height at each end.
Mask BarMask(int length, int thickness, int tick) {
  Mask m;
  m.w = length;
  m.h = tick;
  m.a.assign(static_cast<size_t>(m.w) * m.h, 0.0f);
  for (int y = 0; y < m.h; ++y) {
    for (int x = 0; x < m.w; ++x) {
      if (y >= tick - thickness || x < thickness || x >= length - thickness) m.a[static_cast<size_t>(y) * m.w + x] = 1;
    }
  }
  return m;
}

}  // namespace

std::string OverlayFontPath() {
  const char* env = std::getenv("VOXCAST_FONT");
  return env && *env ? std::string(env) : std::string(kDefaultOverlayFont);
}

double ScaleBarMm(double target_mm) {
  if (!(target_mm > 0) || !std::isfinite(target_mm)) return 0;
  const double decade = std::floor(std::log10(target_mm));
  double best = 0, best_ratio = 0;
  for (double e = decade - 1; e <= decade + 1; ++e) {
    for (double f : {1.0, 2.0, 5.0}) {
      const double c = f * std::pow(10.0, e);
      const double ratio = std::abs(std::log(c / target_mm));
      if (best == 0 || ratio < best_ratio) best = c, best_ratio = ratio;
    }
  }
  return best;
}

absl::Status BurnInAnnotations(RenderImage& image, const FrameAnnotations& a, const BurnIn& what) {
  const bool label = !a.source_label.empty() && (what.source_label || (a.lossy && what.lossy_label));
  const bool bar = what.scale_bar && a.mm_per_pixel > 0 && std::isfinite(a.mm_per_pixel);
  if ((!label && !what.orientation && !bar) || image.width < 1 || image.height < 1) return absl::OkStatus();
  const std::string font = OverlayFontPath();
  auto text = [&](const std::string& s, int px, const Rgb& colour) -> absl::StatusOr<Mark> {
    Mark m;
    VOXCAST_ASSIGN_OR_RETURN(m.mask, TheFont().Text(font, s, px));
    m.colour = colour;
    m.outline = OutlineFor(px);
    return m;
  };
  // Sizes by the smaller side: 13 px letters on a 256 px frame, 51 px on 1024, never below
  // 10; the label and the bar's length a little smaller, as they say more.
  const int side = std::min(image.width, image.height);
  const int letter_px = std::clamp(static_cast<int>(std::lround(side / 20.0)), 10, 96);
  const int label_px = std::clamp(static_cast<int>(std::lround(side / 24.0)), 9, 80);
  const int margin = std::max(2, static_cast<int>(std::lround(letter_px * 0.4)));
  const int w = image.width, h = image.height;
  // Everything is laid out (and the font loaded) before a pixel changes: a failure leaves
  // the image as it was.
  std::vector<Mark> marks;
  std::optional<Mark> top, bottom;
  if (what.orientation) {
    const mpr::EdgeLabels& e = a.edges;
    for (const auto& [letters, edge] : {std::pair{&e.left, 'l'}, {&e.right, 'r'}, {&e.top, 't'}, {&e.bottom, 'b'}}) {
      if (letters->empty()) continue;
      VOXCAST_ASSIGN_OR_RETURN(Mark m, text(*letters, letter_px, kWhite));
      switch (edge) {
        case 'l': m.x = margin, m.y = (h - m.mask.h) / 2; break;
        case 'r': m.x = w - margin - m.mask.w, m.y = (h - m.mask.h) / 2; break;
        case 't': m.x = (w - m.mask.w) / 2, m.y = margin; break;
        default: m.x = (w - m.mask.w) / 2, m.y = h - margin - m.mask.h; break;
      }
      if (edge == 't') top = std::move(m);
      else if (edge == 'b') bottom = std::move(m);
      else marks.push_back(std::move(m));
    }
  }
  if (label) {
    const Rgb colour = a.lossy ? kAmber : kWhite;
    VOXCAST_ASSIGN_OR_RETURN(Mark m, text(a.source_label, label_px, colour));
    // Too wide for the frame (a small coarse frame): smaller, down to 6 px.
    const int room = w - 2 * margin;
    if (m.mask.w > room && room > 0) {
      const int px = std::max(6, label_px * room / m.mask.w);
      VOXCAST_ASSIGN_OR_RETURN(m, text(a.source_label, px, colour));
    }
    m.x = margin;
    m.y = margin;
    if (top && m.Meets(*top)) m.y = top->y1() + m.outline + margin / 2;
    marks.push_back(std::move(m));
  }
  if (bar) {
    const double mm = ScaleBarMm(0.2 * w * a.mm_per_pixel);
    const int length = static_cast<int>(std::lround(mm / a.mm_per_pixel));
    const int thickness = std::max(2, static_cast<int>(std::lround(label_px / 5.0)));
    if (length >= 3 * thickness && length <= w - 2 * margin) {
      Mark b;
      b.mask = BarMask(length, thickness, 3 * thickness);
      b.outline = OutlineFor(label_px);
      b.x = w - margin - length;
      b.y = h - margin - b.mask.h;
      VOXCAST_ASSIGN_OR_RETURN(Mark t, text(absl::StrCat(mm, " mm"), label_px, kWhite));
      // Above the bottom edge's letter where they would meet.
      if (bottom) {
        Mark both = b;
        both.y -= t.mask.h;
        if (both.Meets(*bottom)) b.y = bottom->y0() - b.outline - b.mask.h;
      }
      t.x = b.x + (length - t.mask.w) / 2;
      t.x = std::min(t.x, w - margin - t.mask.w);
      t.y = b.y - b.outline - t.mask.h;
      marks.push_back(std::move(b));
      marks.push_back(std::move(t));
    }
  }
  if (top) marks.push_back(*std::move(top));
  if (bottom) marks.push_back(*std::move(bottom));
  for (const Mark& m : marks) Draw(image, m);
  return absl::OkStatus();
}

}  // namespace voxcast
