#include "server/render/trails.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace voxcast {
namespace {

double Dot(const Vec3d& a, const Vec3d& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

struct Projected {
  double x, y, depth, px_per_mm;
  bool ok;
};

}  // namespace

std::vector<TrailQuad> ProjectTrails(const VolumeGeometry& g, const ViewSetup& view, int width, int height,
                                     const std::vector<TrailSegment>& segments, const TrailStyle& style) {
  // Index -> world: p = origin + axes * i (as MakeView).
  std::array<double, 9> axes;
  for (int row = 0; row < 3; ++row)
    for (int col = 0; col < 3; ++col) axes[row * 3 + col] = g.direction[3 * col + row] * g.spacing[col];
  const double aspect = static_cast<double>(width) / height;
  // The inverse of ViewSetup::Ray: pixel coordinates of a world point, the depth along the
  // view, and the pixels per millimetre of a length across the view there.
  auto project = [&](const Vec3d& index) {
    Vec3d w;
    for (int r = 0; r < 3; ++r) w[r] = g.origin[r] + axes[r * 3] * index[0] + axes[r * 3 + 1] * index[1] + axes[r * 3 + 2] * index[2];
    const Vec3d v = {w[0] - view.eye[0], w[1] - view.eye[1], w[2] - view.eye[2]};
    Projected p{};
    p.depth = Dot(v, view.forward);
    double sx, sy;
    if (view.perspective) {
      if (p.depth <= 1e-6) return p;
      sx = Dot(v, view.right) / (p.depth * view.tan_half_fov * aspect);
      sy = Dot(v, view.up) / (p.depth * view.tan_half_fov);
      p.px_per_mm = height / (2 * p.depth * view.tan_half_fov);
    } else {
      sx = Dot(v, view.right) / view.half_width;
      sy = Dot(v, view.up) / view.half_height;
      p.px_per_mm = height / (2 * view.half_height);
    }
    p.x = (sx + 1) / 2 * width;
    p.y = (1 - sy) / 2 * height;
    p.ok = std::isfinite(p.x) && std::isfinite(p.y);
    return p;
  };
  struct Keyed {
    TrailQuad q;
    double age, depth;
  };
  std::vector<Keyed> out;
  out.reserve(segments.size());
  // Unit screen direction from p to q, or (0, 0) when they coincide on screen.
  auto direction = [](const Projected& p, const Projected& q) {
    const double dx = q.x - p.x, dy = q.y - p.y, len = std::hypot(dx, dy);
    return len > 1e-9 ? std::array<double, 2>{dx / len, dy / len} : std::array<double, 2>{0, 0};
  };
  for (const TrailSegment& s : segments) {
    const Projected pa = project(s.a), pb = project(s.b);
    if (!pa.ok || !pb.ok) continue;
    const std::array<double, 2> u = direction(pa, pb);
    const bool end_on = u[0] == 0 && u[1] == 0;
    const double ux = end_on ? 1 : u[0], uy = end_on ? 0 : u[1];
    // The directions across each end: the segment's own normal, or at a joint the normal of
    // the mean of the two directions meeting there (a mitre, limited so a sharp bend does
    // not throw a corner far out).
    auto across = [&](const Vec3d* other, bool other_first) {
      std::array<double, 2> n = {-uy, ux};
      if (!s.joined || end_on || !other) return std::pair<std::array<double, 2>, double>{n, 1.0};
      const Projected po = project(*other);
      if (!po.ok) return std::pair<std::array<double, 2>, double>{n, 1.0};
      const std::array<double, 2> v = other_first ? direction(po, pa) : direction(pb, po);
      const double mx = ux + v[0], my = uy + v[1], ml = std::hypot(mx, my);
      if ((v[0] == 0 && v[1] == 0) || ml < 1e-6) return std::pair<std::array<double, 2>, double>{n, 1.0};
      n = {-my / ml, mx / ml};
      const double cosine = n[0] * -uy + n[1] * ux;  // how far the mitre turns from the normal
      return std::pair<std::array<double, 2>, double>{n, 1 / std::max(0.5, cosine)};
    };
    const auto [na, sa] = across(&s.before, true);
    const auto [nb, sb] = across(&s.after, false);
    const double wa = std::max<double>(style.min_width_px / 2, s.ra * pa.px_per_mm) * sa;
    const double wb = std::max<double>(style.min_width_px / 2, s.rb * pb.px_per_mm) * sb;
    // End on, the quad spans the vessel's width along u as well.
    const double ea = end_on ? wa : 0, eb = end_on ? wb : 0;
    TrailQuad q;
    q.xy = {static_cast<float>(pa.x + na[0] * wa - ux * ea), static_cast<float>(pa.y + na[1] * wa - uy * ea),
            static_cast<float>(pb.x + nb[0] * wb + ux * eb), static_cast<float>(pb.y + nb[1] * wb + uy * eb),
            static_cast<float>(pb.x - nb[0] * wb + ux * eb), static_cast<float>(pb.y - nb[1] * wb + uy * eb),
            static_cast<float>(pa.x - na[0] * wa - ux * ea), static_cast<float>(pa.y - na[1] * wa - uy * ea)};
    // Washing out: grey falls linearly with the fluid's age from the head to the tail grey.
    const double f = style.wash_steps > 0 ? std::clamp(s.age / style.wash_steps, 0.0, 1.0) : 0.0;
    q.grey = static_cast<float>(style.head_grey + (style.tail_grey - style.head_grey) * f);
    q.alpha = style.opacity;
    out.push_back({q, s.age, (pa.depth + pb.depth) / 2});
  }
  std::stable_sort(out.begin(), out.end(), [](const Keyed& a, const Keyed& b) {
    return a.age != b.age ? a.age > b.age : a.depth > b.depth;
  });
  std::vector<TrailQuad> quads;
  quads.reserve(out.size());
  for (Keyed& k : out) quads.push_back(k.q);
  return quads;
}

void DrawTrailsCpu(const std::vector<TrailQuad>& quads, RenderImage& image) {
  const int w = image.width, h = image.height;
  for (const TrailQuad& q : quads) {
    // Orient the corners counter-clockwise in a y-up sense (positive area in x-right,
    // y-down pixel space means clockwise on screen; either way, one sign for all edges).
    std::array<float, 8> c = q.xy;
    double area = 0;
    for (int k = 0; k < 4; ++k) {
      const int j = (k + 1) % 4;
      area += static_cast<double>(c[2 * k]) * c[2 * j + 1] - static_cast<double>(c[2 * j]) * c[2 * k + 1];
    }
    if (!(std::abs(area) > 1e-12)) continue;
    if (area < 0) {
      std::swap(c[2], c[6]);
      std::swap(c[3], c[7]);
    }
    float lo_x = c[0], hi_x = c[0], lo_y = c[1], hi_y = c[1];
    for (int k = 1; k < 4; ++k) {
      lo_x = std::min(lo_x, c[2 * k]);
      hi_x = std::max(hi_x, c[2 * k]);
      lo_y = std::min(lo_y, c[2 * k + 1]);
      hi_y = std::max(hi_y, c[2 * k + 1]);
    }
    const int x0 = std::max(0, static_cast<int>(std::floor(lo_x - 0.5f)));
    const int x1 = std::min(w - 1, static_cast<int>(std::ceil(hi_x - 0.5f)));
    const int y0 = std::max(0, static_cast<int>(std::floor(lo_y - 0.5f)));
    const int y1 = std::min(h - 1, static_cast<int>(std::ceil(hi_y - 0.5f)));
    if (x0 > x1 || y0 > y1) continue;
    // Edge functions E_k(p) = (b - a) x (p - a); inside where all are positive, or zero on
    // a "top-left" edge (so a pixel centre on an edge shared by two quads goes to one).
    struct Edge {
      double a, b, c;  // E = a x + b y + c
      bool inclusive;
    };
    std::array<Edge, 4> e;
    for (int k = 0; k < 4; ++k) {
      const int j = (k + 1) % 4;
      const double ax = c[2 * k], ay = c[2 * k + 1], bx = c[2 * j], by = c[2 * j + 1];
      e[k].a = -(by - ay);
      e[k].b = bx - ax;
      e[k].c = -(e[k].a * ax + e[k].b * ay);
      e[k].inclusive = e[k].a > 0 || (e[k].a == 0 && e[k].b < 0);
    }
    const float src = q.grey * q.alpha, keep = 1 - q.alpha;
    for (int y = y0; y <= y1; ++y) {
      const double py = y + 0.5;
      float* row = &image.rgba[static_cast<size_t>(y) * w * 4];
      for (int x = x0; x <= x1; ++x) {
        const double px = x + 0.5;
        bool inside = true;
        for (const Edge& ed : e) {
          const double v = ed.a * px + ed.b * py + ed.c;
          if (v < 0 || (v == 0 && !ed.inclusive)) {
            inside = false;
            break;
          }
        }
        if (!inside) continue;
        float* p = row + 4 * x;
        p[0] = src + p[0] * keep;
        p[1] = src + p[1] * keep;
        p[2] = src + p[2] * keep;
        p[3] = q.alpha + p[3] * keep;
      }
    }
  }
}

}  // namespace voxcast
