// KeyImage rendering and composition on GL (thesis §2.2.2). Every rule is the one of
// keyimage_ops.h as keyimage_cpu.cc writes it; this file only moves the work to the GPU:
//
// - KeyImages stay resident in one RGBA32F 2-D array texture (the atlas): each slot holds a
//   tile of a layer, allocated by a shelf packer; freed tiles are reused and the atlas
//   doubles its layers when it runs out. A pixel whose ray misses the clip box is stored
//   with alpha -1, so one texel carries both the premultiplied colour and the hit mask the
//   composition needs (a hit pixel has alpha in [0, 1]).
// - RenderKeyImages puts the voxels of up to a few thousand jobs into one buffer texture and
//   draws one instanced quad per job and atlas layer; the fragment shader is the CPU ray.
// - Compose bins the placements into 16x16-pixel screen tiles (front-to-back order kept) and
//   draws one full-screen triangle whose fragments walk their tile's list. The accumulation
//   stays in registers, so early termination is exact (blending could not stop a pixel),
//   and the taps, weights and sub-pixel snapping come from the same double arithmetic as
//   the CPU's.
//
// Ray geometry (the regular renderer's ray and its entry into the view box, the segments
// through the clip box, the sample indices, the own-ray test) runs in double precision
// (ARB_gpu_shader_fp64, core in GL 4.0): the CPU decides these with 1e-9 tolerances on
// parameters of hundreds of millimetres, and a ray grazing a face must decide as it does
// there. Samples, gradients, classification and shading are single precision on both sides;
// voxels are fetched one by one (texelFetch) so interpolation weights are full float, not
// the fixed-point fractions some texture units use.
#include "server/render/gl/gl_keyimage.h"

#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/render/gl/gl_raycaster.h"
#include "server/render/ray_box.h"
#include "server/render/render_backend.h"

namespace voxcast {
namespace {

// Texture units: the ray caster uses 0..7 and rebinds them on every render, so these never
// disturb it (GL 3.3 guarantees 16 fragment units).
constexpr int kUnitVoxels = 8, kUnitLut = 9, kUnitParamsI = 10, kUnitDoubles = 11, kUnitAtlas = 12,
              kUnitTiles = 13, kUnitList = 14;
constexpr int kScreenTile = 16;      // composition bins, pixels
constexpr int kShelfRound = 8;       // tile heights round up to this (shelf classes)
constexpr int kWidthRound = 4;       // tile widths round up to this (fewer slivers)
constexpr int kSetupDoubles = 32;  // kSetup in kCommon
constexpr int kJobTexelsI = 3, kJobDoubles = 11;
constexpr int kPlaceTexelsI = 3, kPlaceDoubles = 10;

// Declarations shared by both programs. Doubles cross into GL exactly, as their bit
// patterns in a buffer texture (one per texel; little-endian words, as packDouble2x32 takes
// them): first the setup's (kSetupDoubles, see SetupDoubles), then 11 per job or 10 per
// placement. Not as double uniforms: libOSMesa exports no glUniform*d.
constexpr char kCommon[] = R"(
uniform usamplerBuffer u_doubles;
double Dbl(int k) { return packDouble2x32(texelFetch(u_doubles, k).xy); }
dvec3 Dbl3(int k) { return dvec3(Dbl(k), Dbl(k + 1), Dbl(k + 2)); }

const int kSetup = 32;
dvec3 u_pixel_x, u_pixel_y, u_dir;
// ViewSetup::Ray as an affine map of the final pixel: origin of pixel (0, 0), change per +x
// and +y pixel, direction; the view box; the sample step (mm).
dvec3 u_ray_o, u_ray_x, u_ray_y, u_ray_d, u_box_lo, u_box_hi;
double u_step;
void LoadSetup() {
  u_pixel_x = Dbl3(0);
  u_pixel_y = Dbl3(3);
  u_dir = Dbl3(6);
  u_ray_o = Dbl3(9);
  u_ray_x = Dbl3(12);
  u_ray_y = Dbl3(15);
  u_ray_d = Dbl3(18);
  u_box_lo = Dbl3(21);
  u_box_hi = Dbl3(24);
  u_step = Dbl(27);
}

)";

constexpr char kRenderVertex[] = R"(
uniform isamplerBuffer u_jobs_i;  // per job: (tile x, tile y, x0, y0), (w, h, voxel base, 0), (px0, py0, 0, 0)
uniform int u_first;
uniform vec2 u_target;
flat out int v_job;
void main() {
  int job = u_first + gl_InstanceID;
  ivec4 a = texelFetch(u_jobs_i, 3 * job), b = texelFetch(u_jobs_i, 3 * job + 1);
  vec2 corner = vec2(gl_VertexID & 1, gl_VertexID >> 1);  // triangle strip over the tile
  vec2 p = vec2(a.xy) + corner * vec2(b.xy);
  gl_Position = vec4(p / u_target * 2.0 - 1.0, 0.0, 1.0);
  v_job = job;
}
)";

// RenderOne of keyimage_cpu.cc for one KeyImage pixel.
constexpr char kRenderFragment[] = R"(
uniform isamplerBuffer u_jobs_i;
// u_doubles, 11 per job: phase x, phase y, clip lo (3), clip hi (3), origin (3)
uniform samplerBuffer u_voxels;
uniform samplerBuffer u_lut;
uniform ivec3 u_n;  // padded edge lengths, m + 2 A
uniform int u_apron;
uniform float u_lut_lo, u_lut_scale;
uniform int u_lut_last;
uniform mat3 u_inv_axes;  // world -> index, as written (row-major uploaded transposed)
uniform vec3 u_light;
uniform int u_shading;
uniform float u_ert;
uniform float u_ambient, u_diffuse, u_specular;
flat in int v_job;
layout(location = 0) out vec4 o_color;

int g_base;

// BlockSampler::At: trilinear in the KeyBlock with its apron (u_n voxels per axis, the
// KeyBlock's voxel (0, 0, 0) at (A, A, A)), as the regular renderer reads a brick.
float At(vec3 p) {
  vec3 q = p + float(u_apron);
  ivec3 i = clamp(ivec3(floor(q)), ivec3(0), u_n - 2);
  vec3 f = clamp(q - vec3(i), 0.0, 1.0);
  int sy = u_n.x, sz = u_n.x * u_n.y;
  int c = g_base + i.z * sz + i.y * sy + i.x;
  float v000 = texelFetch(u_voxels, c).r, v100 = texelFetch(u_voxels, c + 1).r;
  float v010 = texelFetch(u_voxels, c + sy).r, v110 = texelFetch(u_voxels, c + sy + 1).r;
  float v001 = texelFetch(u_voxels, c + sz).r, v101 = texelFetch(u_voxels, c + sz + 1).r;
  float v011 = texelFetch(u_voxels, c + sz + sy).r, v111 = texelFetch(u_voxels, c + sz + sy + 1).r;
  float c00 = v000 + f.x * (v100 - v000), c10 = v010 + f.x * (v110 - v010);
  float c01 = v001 + f.x * (v101 - v001), c11 = v011 + f.x * (v111 - v011);
  float c0 = c00 + f.y * (c10 - c00), c1 = c01 + f.y * (c11 - c01);
  return c0 + f.z * (c1 - c0);
}

// TransferLut::Lookup.
vec4 Lut(float v) {
  float x = (v - u_lut_lo) * u_lut_scale;
  if (!(x > 0.0)) x = 0.0;
  if (x >= float(u_lut_last)) return texelFetch(u_lut, u_lut_last);
  int i = int(x);
  float f = x - float(i);
  vec4 a = texelFetch(u_lut, i), b = texelFetch(u_lut, i + 1);
  return a + f * (b - a);
}

void main() {
  ivec4 ja = texelFetch(u_jobs_i, 3 * v_job), jb = texelFetch(u_jobs_i, 3 * v_job + 1);
  ivec4 jc = texelFetch(u_jobs_i, 3 * v_job + 2);
  LoadSetup();
  int d0 = kSetup + 11 * v_job;
  dvec3 lo = Dbl3(d0 + 2), hi = Dbl3(d0 + 5), origin = Dbl3(d0 + 8);
  g_base = jb.z;
  ivec2 ij = ivec2(gl_FragCoord.xy) - ja.xy;
  // The pixel's own ray decides the hit mask.
  double u = double(ja.z + ij.x) + Dbl(d0), v = double(ja.w + ij.y) + Dbl(d0 + 1);
  dvec3 o = u * u_pixel_x + v * u_pixel_y;
  double t0, t1;
  if (!IntersectBox(o, u_dir, lo, hi, t0, t1)) {
    o_color = vec4(0.0, 0.0, 0.0, -1.0);  // the ray misses the clip box
    return;
  }
  o_color = vec4(0.0);
  // The regular renderer's samples on the ray of final pixel (px0 + i, py0 + j).
  dvec2 fp = dvec2(jc.xy + ij);
  dvec3 go = u_ray_o + fp.x * u_ray_x + fp.y * u_ray_y;
  dvec3 gd = u_ray_d;
  double g0, g1;
  if (!IntersectBox(go, gd, u_box_lo, u_box_hi, g0, g1) || g1 < 0.0lf) return;
  g0 = max(g0, 0.0lf);
  dvec3 lo_origin = go - origin;
  double l0, l1;
  if (!IntersectBox(lo_origin, gd, lo, hi, l0, l1)) return;
  double step = u_step;
  int k_first = max(0, int(SampleAtOrAfter(g0, max(l0, g0), step)));
  int k_end = int(SampleAtOrAfter(g0, min(l1, g1), step));
  vec3 p0 = vec3(lo_origin + (g0 + double(k_first) * step) * gd);
  vec3 dp = vec3(step * gd);
  int n = k_end - k_first;
  vec4 acc = vec4(0.0);
  for (int i = 0; i < n; ++i) {
    vec3 p = p0 + float(i) * dp;
    vec4 col = Lut(At(p));
    if (!(col.a > 0.0)) continue;
    float alpha = col.a;
    vec3 rgb = col.rgb;
    if (u_shading != 0) {
      // Central differences one voxel either side (the apron holds the far taps).
      vec3 g = vec3(At(p + vec3(1, 0, 0)) - At(p - vec3(1, 0, 0)), At(p + vec3(0, 1, 0)) - At(p - vec3(0, 1, 0)),
                    At(p + vec3(0, 0, 1)) - At(p - vec3(0, 0, 1))) * 0.5;
      vec3 w = g * u_inv_axes;  // inv_axes^T g: the world gradient
      float glen = length(w);
      float lit = u_ambient + u_diffuse, spec = 0.0;
      if (glen > 1e-6) {
        float ndl = abs(dot(w, u_light) / glen);
        lit = u_ambient + u_diffuse * ndl;
        float n2 = ndl * ndl, n4 = n2 * n2, n8 = n4 * n4;
        spec = u_specular * n8 * n8 * n8;
      }
      rgb = min(vec3(1.0), rgb * lit + spec);
    }
    float wgt = (1.0 - acc.a) * alpha;
    acc.rgb += wgt * rgb;
    acc.a += wgt;
    if (acc.a >= u_ert) break;
  }
  o_color = acc;
}
)";

constexpr char kComposeVertex[] = R"(
void main() {
  // One triangle covering the viewport.
  vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
)";

// ComposeOne of keyimage_cpu.cc, all placements of one pixel in order. The framebuffer's row
// r is the image's row r (top down), so the read-back needs no flip.
constexpr char kComposeFragment[] = R"(
uniform isamplerBuffer u_place_i;  // (px lo, px hi, py lo, py hi), (i base, j base, tile x, tile y), (layer, w, h, 0)
// u_doubles, 10 per placement: a, b, dx, dy, clip lo (3), clip hi (3)
uniform isamplerBuffer u_tiles;    // per screen tile: (first list entry, count)
uniform isamplerBuffer u_list;     // placement indices, front to back within each tile
uniform sampler2DArray u_atlas;
uniform int u_tiles_x;
uniform int u_tile;  // screen tile edge, pixels
uniform float u_ert;
layout(location = 0) out vec4 o_color;

const vec4 kMiss = vec4(0.0, 0.0, 0.0, -1.0);

void main() {
  ivec2 pix = ivec2(gl_FragCoord.xy);
  ivec2 range = texelFetch(u_tiles, (pix.y / u_tile) * u_tiles_x + pix.x / u_tile).xy;
  LoadSetup();
  vec4 acc = vec4(0.0);
  for (int e = range.x; e < range.x + range.y; ++e) {
    if (acc.a >= u_ert) break;  // early ray termination during composition
    int p = texelFetch(u_list, e).r;
    ivec4 A = texelFetch(u_place_i, 3 * p);
    if (pix.x < A.x || pix.x > A.y || pix.y < A.z || pix.y > A.w) continue;
    ivec4 B = texelFetch(u_place_i, 3 * p + 1), C = texelFetch(u_place_i, 3 * p + 2);
    int d0 = kSetup + 10 * p;
    float a = float(Dbl(d0)), b = float(Dbl(d0 + 1));
    float w00 = (1.0 - a) * (1.0 - b), w10 = a * (1.0 - b), w01 = (1.0 - a) * b, w11 = a * b;
    int i = B.x + (pix.x - A.x), j = B.y + (pix.y - A.z);
    bool in_i1 = i + 1 < C.y, in_j1 = j + 1 < C.z, in_i0 = i >= 0, in_j0 = j >= 0;
    ivec3 t = ivec3(B.z + i, B.w + j, C.x);
    vec4 t00 = in_i0 && in_j0 ? texelFetch(u_atlas, t, 0) : kMiss;
    vec4 t10 = in_i1 && in_j0 ? texelFetch(u_atlas, t + ivec3(1, 0, 0), 0) : kMiss;
    vec4 t01 = in_i0 && in_j1 ? texelFetch(u_atlas, t + ivec3(0, 1, 0), 0) : kMiss;
    vec4 t11 = in_i1 && in_j1 ? texelFetch(u_atlas, t + ivec3(1, 1, 0), 0) : kMiss;
    float h00 = t00.a >= 0.0 ? w00 : 0.0, h10 = t10.a >= 0.0 ? w10 : 0.0;
    float h01 = t01.a >= 0.0 ? w01 : 0.0, h11 = t11.a >= 0.0 ? w11 : 0.0;
    float sum = h00 + h10 + h01 + h11;
    if (!(sum > 1e-6)) continue;
    // The own ray, tested only at the outline (interior taps all hit, and so does the ray).
    if (sum < 0.999999 || h00 == 0.0 || h10 == 0.0 || h01 == 0.0 || h11 == 0.0) {
      double ux = double(pix.x) - Dbl(d0 + 2), uy = double(pix.y) - Dbl(d0 + 3);
      dvec3 o = ux * u_pixel_x + uy * u_pixel_y;
      double t0, t1;
      if (!IntersectBox(o, u_dir, Dbl3(d0 + 4), Dbl3(d0 + 7), t0, t1)) continue;
    }
    vec4 src = vec4(0.0);
    if (h00 > 0.0) src += h00 * t00;
    if (h10 > 0.0) src += h10 * t10;
    if (h01 > 0.0) src += h01 * t01;
    if (h11 > 0.0) src += h11 * t11;
    src *= 1.0 / sum;
    acc += (1.0 - acc.a) * src;
  }
  o_color = acc;
}
)";

void Push3(std::vector<double>& out, const std::array<double, 3>& v) { out.insert(out.end(), v.begin(), v.end()); }

// The smallest float f with f >= x, so that `float >= f` decides as `double(float) >= x`.
float FloatAtLeast(double x) {
  float f = static_cast<float>(x);
  if (static_cast<double>(f) < x) f = std::nextafter(f, std::numeric_limits<float>::infinity());
  return f;
}

int RoundUp(int v, int to) { return (v + to - 1) / to * to; }

std::string GlError(GLenum e) { return absl::StrCat("GL error 0x", absl::Hex(e)); }

// Tiles of the atlas: shelves of one rounded height per layer, tiles left to right on a
// shelf, freed spans merged and reused first.
class AtlasAllocator {
 public:
  struct Tile {
    int layer = -1, x = 0, y = 0, w = 0, h = 0;  // w, h: as allocated (rounded)
  };

  void Reset(int page) {
    page_ = page;
    layers_.clear();
  }
  int page() const { return page_; }
  int layers() const { return static_cast<int>(layers_.size()); }

  // False when the tile cannot fit any page (larger than a page).
  bool Allocate(int w, int h, Tile& out) {
    const int tw = RoundUp(w, kWidthRound), th = RoundUp(h, kShelfRound);
    if (tw > page_ || th > page_) return false;
    for (int l = 0; l < layers(); ++l) {
      if (AllocateIn(l, tw, th, out)) return true;
    }
    layers_.emplace_back();
    return AllocateIn(layers() - 1, tw, th, out);
  }

  void Free(const Tile& t) {
    Layer& layer = layers_[t.layer];
    for (size_t s = 0; s < layer.shelves.size(); ++s) {
      Shelf& shelf = layer.shelves[s];
      if (shelf.y != t.y) continue;
      shelf.free.push_back({t.x, t.w});
      std::sort(shelf.free.begin(), shelf.free.end(), [](const Span& a, const Span& b) { return a.x < b.x; });
      std::vector<Span> merged;
      for (const Span& sp : shelf.free) {
        if (!merged.empty() && merged.back().x + merged.back().w == sp.x) merged.back().w += sp.w;
        else merged.push_back(sp);
      }
      if (!merged.empty() && merged.back().x + merged.back().w == shelf.cursor) {
        shelf.cursor = merged.back().x;
        merged.pop_back();
      }
      shelf.free = std::move(merged);
      // An empty shelf at the top of the layer goes back to the layer.
      while (!layer.shelves.empty() && layer.shelves.back().cursor == 0) {
        layer.top = layer.shelves.back().y;
        layer.shelves.pop_back();
      }
      return;
    }
  }

 private:
  struct Span {
    int x, w;
  };
  struct Shelf {
    int y = 0, h = 0, cursor = 0;
    std::vector<Span> free;
  };
  struct Layer {
    int top = 0;
    std::vector<Shelf> shelves;
  };

  bool AllocateIn(int l, int tw, int th, Tile& out) {
    Layer& layer = layers_[l];
    auto take = [&](Shelf& shelf, int x) {
      out = {l, x, shelf.y, tw, th};
      return true;
    };
    for (Shelf& shelf : layer.shelves) {
      // An emptied shelf below the top may take another height that fits it.
      if (shelf.cursor == 0 && shelf.free.empty() && th <= shelf.h) {
        shelf.cursor = tw;
        return take(shelf, 0);
      }
      if (shelf.h != th) continue;
      for (size_t k = 0; k < shelf.free.size(); ++k) {
        Span& sp = shelf.free[k];
        if (sp.w < tw) continue;
        const int x = sp.x;
        sp.x += tw;
        sp.w -= tw;
        if (sp.w == 0) shelf.free.erase(shelf.free.begin() + static_cast<std::ptrdiff_t>(k));
        return take(shelf, x);
      }
      if (page_ - shelf.cursor >= tw) {
        const int x = shelf.cursor;
        shelf.cursor += tw;
        return take(shelf, x);
      }
    }
    if (page_ - layer.top < th) return false;
    layer.shelves.push_back({layer.top, th, tw, {}});
    layer.top += th;
    return take(layer.shelves.back(), 0);
  }

  int page_ = 0;
  std::vector<Layer> layers_;
};

class GlKeyImageOps final : public KeyImageOps {
 public:
  explicit GlKeyImageOps(GlContext* context) : context_(context) {}

  ~GlKeyImageOps() override {
    if (!context_->MakeCurrent()) return;
    for (GLuint p : {render_program_, compose_program_}) {
      if (p) glDeleteProgram(p);
    }
    GLuint textures[] = {voxels_tex_, lut_tex_, params_i_tex_, params_d_tex_, tiles_tex_, list_tex_, atlas_tex_,
                         compose_tex_};
    glDeleteTextures(8, textures);
    GLuint buffers[] = {voxels_buf_, lut_buf_, params_i_buf_, params_d_buf_, tiles_buf_, list_buf_};
    glDeleteBuffers(6, buffers);
    GLuint fbos[] = {render_fbo_, compose_fbo_, copy_fbo_};
    glDeleteFramebuffers(3, fbos);
    if (vao_) glDeleteVertexArrays(1, &vao_);
  }

  // Compiles the programs and creates the objects; the status says what is missing.
  absl::Status Init() {
    if (!context_->MakeCurrent()) return absl::UnavailableError("GL KeyImage ops: cannot make the context current");
    if (!HasGlExtension("GL_ARB_gpu_shader_fp64")) {
      return absl::UnimplementedError("GL KeyImage ops need GL_ARB_gpu_shader_fp64");
    }
    const std::string prelude = "#version 330 core\n#extension GL_ARB_gpu_shader_fp64 : require\n";
    // kRayBoxGlsl: IntersectBox and SampleAtOrAfter, the text of ray_box.h's C++ ones.
    VOXCAST_ASSIGN_OR_RETURN(render_program_, Link("KeyImage render", prelude + kRenderVertex,
                                                   prelude + kRayBoxGlsl + kCommon + kRenderFragment));
    VOXCAST_ASSIGN_OR_RETURN(compose_program_, Link("KeyImage compose", prelude + kComposeVertex,
                                                    prelude + kRayBoxGlsl + kCommon + kComposeFragment));
    GLint v = 0;
    glGetIntegerv(GL_MAX_TEXTURE_BUFFER_SIZE, &v);
    max_buffer_texels_ = v;
    glGetIntegerv(GL_MAX_ARRAY_TEXTURE_LAYERS, &v);
    max_layers_ = v;
    glGetIntegerv(GL_MAX_TEXTURE_SIZE, &v);
    page_ = std::min(2048, v);
    allocator_.Reset(page_);
    glGenVertexArrays(1, &vao_);
    glGenFramebuffers(1, &render_fbo_);
    glGenFramebuffers(1, &compose_fbo_);
    glGenFramebuffers(1, &copy_fbo_);
    auto buffer_texture = [](GLuint& buf, GLuint& tex) {
      glGenBuffers(1, &buf);
      glGenTextures(1, &tex);
    };
    buffer_texture(voxels_buf_, voxels_tex_);
    buffer_texture(lut_buf_, lut_tex_);
    buffer_texture(params_i_buf_, params_i_tex_);
    buffer_texture(params_d_buf_, params_d_tex_);
    buffer_texture(tiles_buf_, tiles_tex_);
    buffer_texture(list_buf_, list_tex_);
    glUseProgram(render_program_);
    glUniform1i(Loc(render_program_, "u_jobs_i"), kUnitParamsI);
    glUniform1i(Loc(render_program_, "u_doubles"), kUnitDoubles);
    glUniform1i(Loc(render_program_, "u_voxels"), kUnitVoxels);
    glUniform1i(Loc(render_program_, "u_lut"), kUnitLut);
    glUseProgram(compose_program_);
    glUniform1i(Loc(compose_program_, "u_place_i"), kUnitParamsI);
    glUniform1i(Loc(compose_program_, "u_doubles"), kUnitDoubles);
    glUniform1i(Loc(compose_program_, "u_tiles"), kUnitTiles);
    glUniform1i(Loc(compose_program_, "u_list"), kUnitList);
    glUniform1i(Loc(compose_program_, "u_atlas"), kUnitAtlas);
    glUseProgram(0);
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      return absl::InternalError(absl::StrCat("GL KeyImage ops: setup failed (", GlError(e), ")"));
    }
    return absl::OkStatus();
  }

  absl::Status Reset(const KeyImageSetup& setup) override {
    if (!setup.lut) return absl::InvalidArgumentError("KeyImage setup without a transfer table");
    if (setup.view.perspective) return absl::InvalidArgumentError("KeyImages need an orthographic camera");
    for (int a = 0; a < 3; ++a) {
      if (setup.block[a] < 1 || setup.block[a] > 1024) {
        return absl::InvalidArgumentError(absl::StrCat("KeyImage block size ", setup.block[0], "x", setup.block[1], "x",
                                                       setup.block[2], " outside 1..1024"));
      }
    }
    VOXCAST_RETURN_IF_ERROR(Current());
    setup_ = setup;
    have_setup_ = true;
    slots_.clear();
    bytes_ = 0;
    allocator_.Reset(page_);
    const TransferLut& lut = *setup.lut;
    const std::vector<Rgba>& table = lut.table();
    glBindBuffer(GL_TEXTURE_BUFFER, lut_buf_);
    glBufferData(GL_TEXTURE_BUFFER, static_cast<GLsizeiptr>(table.size() * sizeof(Rgba)), table.data(), GL_STATIC_DRAW);
    glBindBuffer(GL_TEXTURE_BUFFER, 0);
    const double lut_scale =
        lut.stored_max() > lut.stored_min() ? (table.size() - 1) / (lut.stored_max() - lut.stored_min()) : 0.0;
    {
      // The layout LoadSetup() reads. ViewSetup::Ray is affine in the pixel under an
      // orthographic camera.
      const int w = setup.request.width, h = setup.request.height;
      Vec3d o00, o10, o01, d;
      setup.view.Ray(0, 0, w, h, o00, d);
      setup.view.Ray(1, 0, w, h, o10, d);
      setup.view.Ray(0, 1, w, h, o01, d);
      setup_doubles_.clear();
      for (const Vec3d& v : {setup.pixel_x, setup.pixel_y, setup.dir, o00,
                             Vec3d{o10[0] - o00[0], o10[1] - o00[1], o10[2] - o00[2]},
                             Vec3d{o01[0] - o00[0], o01[1] - o00[1], o01[2] - o00[2]}, d,
                             Vec3d(setup.view.box_lo), Vec3d(setup.view.box_hi)}) {
        Push3(setup_doubles_, v);
      }
      setup_doubles_.push_back(setup.view.step_mm);
      setup_doubles_.resize(kSetupDoubles, 0.0);
    }
    glUseProgram(render_program_);
    const int a2 = 2 * kKeyImageApron;
    glUniform3i(Loc(render_program_, "u_n"), setup.block[0] + a2, setup.block[1] + a2, setup.block[2] + a2);
    glUniform1i(Loc(render_program_, "u_apron"), kKeyImageApron);
    glUniform1f(Loc(render_program_, "u_lut_lo"), static_cast<float>(lut.stored_min()));
    glUniform1f(Loc(render_program_, "u_lut_scale"), static_cast<float>(lut_scale));
    glUniform1i(Loc(render_program_, "u_lut_last"), static_cast<GLint>(table.size() - 1));
    float m[9];
    for (int i = 0; i < 9; ++i) m[i] = static_cast<float>(setup.view.inv_axes[i]);
    glUniformMatrix3fv(Loc(render_program_, "u_inv_axes"), 1, GL_TRUE, m);
    glUniform3f(Loc(render_program_, "u_light"), static_cast<float>(setup.light_world[0]),
                static_cast<float>(setup.light_world[1]), static_cast<float>(setup.light_world[2]));
    glUniform1i(Loc(render_program_, "u_shading"), setup.request.shading ? 1 : 0);
    // Within a KeyImage the CPU compares the float opacity with the double threshold; in
    // composition with the threshold rounded to float.
    glUniform1f(Loc(render_program_, "u_ert"), FloatAtLeast(setup.request.early_termination));
    glUniform1f(Loc(render_program_, "u_ambient"), kAmbient);
    glUniform1f(Loc(render_program_, "u_diffuse"), kDiffuse);
    glUniform1f(Loc(render_program_, "u_specular"), kSpecular);
    glUseProgram(compose_program_);
    glUniform1f(Loc(compose_program_, "u_ert"), static_cast<float>(setup.request.early_termination));
    glUseProgram(0);
    return CheckGl("KeyImage setup");
  }

  absl::Status RenderKeyImages(const std::vector<KeyImageJob>& jobs) override {
    if (!have_setup_) return absl::FailedPreconditionError("KeyImages rendered before Reset");
    const int a2 = 2 * kKeyImageApron;
    const size_t voxels = static_cast<size_t>(setup_.block[0] + a2) * (setup_.block[1] + a2) * (setup_.block[2] + a2);
    for (const KeyImageJob& j : jobs) {
      if (j.slot < 0 || j.w <= 0 || j.h <= 0 || !j.voxels || static_cast<int64_t>(j.w) * j.h > (1 << 24)) {
        return absl::InvalidArgumentError(absl::StrCat("KeyImage job for slot ", j.slot, " is malformed"));
      }
      if (j.w > page_ || j.h > page_) {
        return absl::ResourceExhaustedError(absl::StrCat("KeyImage for slot ", j.slot, " is ", j.w, "x", j.h,
                                                         " pixels, larger than an atlas page (", page_, "x", page_, ")"));
      }
    }
    {
      std::vector<int> seen;
      for (const KeyImageJob& j : jobs) seen.push_back(j.slot);
      std::sort(seen.begin(), seen.end());
      if (std::adjacent_find(seen.begin(), seen.end()) != seen.end()) {
        return absl::InvalidArgumentError("two KeyImage jobs of one call name the same slot");
      }
    }
    if (jobs.empty()) return absl::OkStatus();
    VOXCAST_RETURN_IF_ERROR(Current());
    // A slot given twice takes its last job.
    std::vector<size_t> order;
    {
      int max_slot = 0;
      for (const KeyImageJob& j : jobs) max_slot = std::max(max_slot, j.slot);
      std::vector<int64_t> last(static_cast<size_t>(max_slot) + 1, -1);
      for (size_t i = 0; i < jobs.size(); ++i) last[jobs[i].slot] = static_cast<int64_t>(i);
      for (size_t i = 0; i < jobs.size(); ++i) {
        if (last[jobs[i].slot] == static_cast<int64_t>(i)) order.push_back(i);
      }
    }
    // Tiles first: the old KeyImages of the slots go, and their tiles may serve the new ones.
    for (size_t i : order) Release(jobs[i].slot);
    for (size_t i : order) {
      const KeyImageJob& j = jobs[i];
      if (static_cast<size_t>(j.slot) >= slots_.size()) slots_.resize(static_cast<size_t>(j.slot) + 1);
      Slot& s = slots_[j.slot];
      if (!allocator_.Allocate(j.w, j.h, s.tile)) {
        for (size_t k : order) Release(jobs[k].slot);
        return absl::ResourceExhaustedError(absl::StrCat("KeyImage atlas exhausted at slot ", j.slot));
      }
      s.held = true;
      s.x0 = j.x0;
      s.y0 = j.y0;
      s.w = j.w;
      s.h = j.h;
      s.phase_x = j.phase_x;
      s.phase_y = j.phase_y;
      s.lo = j.clip_lo;
      s.hi = j.clip_hi;
      bytes_ += TileBytes(s.tile);
    }
    if (absl::Status st = EnsureLayers(allocator_.layers()); !st.ok()) {
      for (size_t k : order) Release(jobs[k].slot);
      return st;
    }
    // Batches bounded by the buffer texture size and a 64 MiB staging budget.
    const size_t per_batch = std::max<size_t>(
        1, std::min<size_t>(static_cast<size_t>(max_buffer_texels_), (size_t{64} << 20) / sizeof(float)) / voxels);
    std::stable_sort(order.begin(), order.end(),
                     [&](size_t a, size_t b) { return slots_[jobs[a].slot].tile.layer < slots_[jobs[b].slot].tile.layer; });
    for (size_t first = 0; first < order.size(); first += per_batch) {
      const size_t count = std::min(per_batch, order.size() - first);
      absl::Status st = RenderBatch(jobs, order.data() + first, count, voxels);
      if (!st.ok()) {
        for (size_t k : order) Release(jobs[k].slot);
        return st;
      }
    }
    return absl::OkStatus();
  }

  void Release(int slot) override {
    if (slot < 0 || static_cast<size_t>(slot) >= slots_.size() || !slots_[slot].held) return;
    Slot& s = slots_[slot];
    allocator_.Free(s.tile);
    bytes_ -= TileBytes(s.tile);
    s = Slot{};
  }

  absl::Status Compose(const std::vector<KeyImagePlacement>& placements, RenderImage& out) override {
    if (!have_setup_) return absl::FailedPreconditionError("KeyImages composed before Reset");
    for (const KeyImagePlacement& p : placements) {
      if (p.slot < 0 || static_cast<size_t>(p.slot) >= slots_.size() || !slots_[p.slot].held) {
        return absl::InvalidArgumentError(absl::StrCat("placement refers to KeyImage slot ", p.slot, ", not rendered"));
      }
    }
    const int width = out.width, height = out.height;
    if (width < 1 || height < 1 || width > page_ * 8 || height > page_ * 8) {
      return absl::InvalidArgumentError(absl::StrCat("KeyImage composition into a ", width, "x", height, " image"));
    }
    VOXCAST_RETURN_IF_ERROR(Current());
    VOXCAST_RETURN_IF_ERROR(PrepareTarget(width, height));
    // Per placement what ComposeOne works out before its pixel loop, in the same double
    // arithmetic, so taps, weights and the 1e-6 snapping agree exactly.
    std::vector<int32_t> pi;
    std::vector<double> pd = setup_doubles_;
    std::vector<std::array<int, 4>> ranges;  // px lo, px hi, py lo, py hi
    pi.reserve(placements.size() * kPlaceTexelsI * 4);
    pd.reserve(kSetupDoubles + placements.size() * kPlaceDoubles);
    for (const KeyImagePlacement& p : placements) {
      const Slot& k = slots_[p.slot];
      const double ox = p.dx + k.x0 + k.phase_x, oy = p.dy + k.y0 + k.phase_y;
      const int px_lo = std::max(0, static_cast<int>(std::ceil(ox - 1e-9)));
      const int px_hi = std::min(width - 1, static_cast<int>(std::floor(ox + k.w - 1 + 1e-9)));
      const int py_lo = std::max(0, static_cast<int>(std::ceil(oy - 1e-9)));
      const int py_hi = std::min(height - 1, static_cast<int>(std::floor(oy + k.h - 1 + 1e-9)));
      if (px_lo > px_hi || py_lo > py_hi) {
        ranges.push_back({1, 0, 1, 0});
      } else {
        ranges.push_back({px_lo, px_hi, py_lo, py_hi});
      }
      const double fx0 = px_lo - ox, fy0 = py_lo - oy;
      int i_base = static_cast<int>(std::floor(fx0)), j_base = static_cast<int>(std::floor(fy0));
      float a = static_cast<float>(fx0 - i_base), b = static_cast<float>(fy0 - j_base);
      if (a > 1 - 1e-6f) {
        a = 0;
        ++i_base;
      }
      if (b > 1 - 1e-6f) {
        b = 0;
        ++j_base;
      }
      if (a < 1e-6f) a = 0;
      if (b < 1e-6f) b = 0;
      pi.insert(pi.end(), {px_lo, px_hi, py_lo, py_hi, i_base, j_base, k.tile.x, k.tile.y, k.tile.layer, k.w, k.h, 0});
      pd.insert(pd.end(), {a, b, p.dx, p.dy});
      Push3(pd, k.lo);
      Push3(pd, k.hi);
    }
    // Screen tiles: counts, then first entries, then the lists in placement order.
    const int tiles_x = (width + kScreenTile - 1) / kScreenTile, tiles_y = (height + kScreenTile - 1) / kScreenTile;
    std::vector<int32_t> tiles(static_cast<size_t>(tiles_x) * tiles_y * 2, 0);
    for (const auto& r : ranges) {
      if (r[0] > r[1]) continue;
      for (int ty = r[2] / kScreenTile; ty <= r[3] / kScreenTile; ++ty)
        for (int tx = r[0] / kScreenTile; tx <= r[1] / kScreenTile; ++tx) ++tiles[(ty * tiles_x + tx) * 2 + 1];
    }
    int64_t total = 0;
    for (size_t t = 0; t < tiles.size(); t += 2) {
      tiles[t] = static_cast<int32_t>(total);
      total += tiles[t + 1];
    }
    if (total > max_buffer_texels_ || total > std::numeric_limits<int32_t>::max()) {
      return absl::ResourceExhaustedError(absl::StrCat("KeyImage composition: ", total, " tile entries exceed the GL limit"));
    }
    std::vector<int32_t> list(static_cast<size_t>(std::max<int64_t>(total, 1)), 0);
    {
      std::vector<int32_t> fill(tiles.size() / 2, 0);
      for (size_t p = 0; p < ranges.size(); ++p) {
        const auto& r = ranges[p];
        if (r[0] > r[1]) continue;
        for (int ty = r[2] / kScreenTile; ty <= r[3] / kScreenTile; ++ty)
          for (int tx = r[0] / kScreenTile; tx <= r[1] / kScreenTile; ++tx) {
            const size_t t = static_cast<size_t>(ty) * tiles_x + tx;
            list[tiles[t * 2] + fill[t]++] = static_cast<int32_t>(p);
          }
      }
    }
    if (pi.empty()) pi.assign(kPlaceTexelsI * 4, 0);  // buffer textures may not be empty
    BufferTexture(params_i_buf_, params_i_tex_, kUnitParamsI, GL_RGBA32I, pi.data(), pi.size() * sizeof(int32_t));
    BufferTexture(params_d_buf_, params_d_tex_, kUnitDoubles, GL_RG32UI, pd.data(), pd.size() * sizeof(double));
    BufferTexture(tiles_buf_, tiles_tex_, kUnitTiles, GL_RG32I, tiles.data(), tiles.size() * sizeof(int32_t));
    BufferTexture(list_buf_, list_tex_, kUnitList, GL_R32I, list.data(), list.size() * sizeof(int32_t));
    glActiveTexture(GL_TEXTURE0 + kUnitAtlas);
    glBindTexture(GL_TEXTURE_2D_ARRAY, atlas_tex_);
    glUseProgram(compose_program_);
    glUniform1i(Loc(compose_program_, "u_tiles_x"), tiles_x);
    glUniform1i(Loc(compose_program_, "u_tile"), kScreenTile);
    glBindFramebuffer(GL_FRAMEBUFFER, compose_fbo_);
    const GLenum buf = GL_COLOR_ATTACHMENT0;
    glDrawBuffers(1, &buf);
    glViewport(0, 0, width, height);
    glDisable(GL_BLEND);
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_SCISSOR_TEST);
    glBindVertexArray(vao_);
    glDrawArrays(GL_TRIANGLES, 0, 3);
    out.rgba.resize(static_cast<size_t>(width) * height * 4);
    glReadBuffer(GL_COLOR_ATTACHMENT0);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    // Framebuffer row r holds image row r (see kComposeFragment): no flip.
    glReadPixels(0, 0, width, height, GL_RGBA, GL_FLOAT, out.rgba.data());
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    glBindVertexArray(0);
    glUseProgram(0);
    glActiveTexture(GL_TEXTURE0);
    return CheckGl(absl::StrCat("KeyImage composition of ", placements.size(), " placements"));
  }

  uint64_t resident_bytes() const override { return bytes_; }

 private:
  struct Slot {
    bool held = false;
    AtlasAllocator::Tile tile;
    int x0 = 0, y0 = 0, w = 0, h = 0;
    double phase_x = 0, phase_y = 0;
    std::array<double, 3> lo = {0, 0, 0}, hi = {0, 0, 0};
  };

  static uint64_t TileBytes(const AtlasAllocator::Tile& t) {
    return static_cast<uint64_t>(t.w) * t.h * 4 * sizeof(float);
  }

  static GLint Loc(GLuint program, const char* name) { return glGetUniformLocation(program, name); }

  absl::Status Current() {
    if (!context_->MakeCurrent()) return absl::UnavailableError("GL KeyImage ops: cannot make the context current");
    while (glGetError() != GL_NO_ERROR) {
    }  // errors of earlier, unrelated calls are not ours
    return absl::OkStatus();
  }

  static absl::Status CheckGl(const std::string& what) {
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      return e == GL_OUT_OF_MEMORY ? absl::ResourceExhaustedError(absl::StrCat(what, ": GL out of memory"))
                                   : absl::InternalError(absl::StrCat(what, ": ", GlError(e)));
    }
    return absl::OkStatus();
  }

  static absl::StatusOr<GLuint> CompileShader(const std::string& what, GLenum kind, const std::string& src) {
    GLuint s = glCreateShader(kind);
    const char* text = src.c_str();
    glShaderSource(s, 1, &text, nullptr);
    glCompileShader(s);
    GLint ok = 0;
    glGetShaderiv(s, GL_COMPILE_STATUS, &ok);
    if (!ok) {
      char log[4096] = {};
      glGetShaderInfoLog(s, sizeof(log) - 1, nullptr, log);
      glDeleteShader(s);
      return absl::InternalError(absl::StrCat(what, kind == GL_VERTEX_SHADER ? " vertex" : " fragment",
                                              " shader compile failed: ", log));
    }
    return s;
  }

  static absl::StatusOr<GLuint> Link(const std::string& what, const std::string& vs_src, const std::string& fs_src) {
    VOXCAST_ASSIGN_OR_RETURN(GLuint vs, CompileShader(what, GL_VERTEX_SHADER, vs_src));
    auto fs = CompileShader(what, GL_FRAGMENT_SHADER, fs_src);
    if (!fs.ok()) {
      glDeleteShader(vs);
      return fs.status();
    }
    GLuint program = glCreateProgram();
    glAttachShader(program, vs);
    glAttachShader(program, *fs);
    glLinkProgram(program);
    glDeleteShader(vs);
    glDeleteShader(*fs);
    GLint ok = 0;
    glGetProgramiv(program, GL_LINK_STATUS, &ok);
    if (!ok) {
      char log[4096] = {};
      glGetProgramInfoLog(program, sizeof(log) - 1, nullptr, log);
      glDeleteProgram(program);
      return absl::InternalError(absl::StrCat(what, " shader link failed: ", log));
    }
    return program;
  }

  // (Re)fills a buffer texture and binds it to `unit`.
  static void BufferTexture(GLuint buf, GLuint tex, int unit, GLenum format, const void* data, size_t bytes) {
    glBindBuffer(GL_TEXTURE_BUFFER, buf);
    glBufferData(GL_TEXTURE_BUFFER, static_cast<GLsizeiptr>(bytes), data, GL_STREAM_DRAW);
    glBindBuffer(GL_TEXTURE_BUFFER, 0);
    glActiveTexture(GL_TEXTURE0 + unit);
    glBindTexture(GL_TEXTURE_BUFFER, tex);
    glTexBuffer(GL_TEXTURE_BUFFER, format, buf);
  }

  // The atlas holds at least `layers` layers, grown by doubling; the old layers are copied.
  absl::Status EnsureLayers(int layers) {
    if (atlas_tex_ && atlas_layers_ >= layers) return absl::OkStatus();
    int want = std::max(layers, std::max(1, atlas_layers_ * 2));
    if (want > max_layers_) want = layers;
    if (want > max_layers_) {
      return absl::ResourceExhaustedError(
          absl::StrCat("KeyImage atlas exhausted: ", layers, " layers of ", page_, "x", page_, " needed, GL offers ", max_layers_));
    }
    GLuint tex = 0;
    glGenTextures(1, &tex);
    glActiveTexture(GL_TEXTURE0 + kUnitAtlas);
    glBindTexture(GL_TEXTURE_2D_ARRAY, tex);
    glTexImage3D(GL_TEXTURE_2D_ARRAY, 0, GL_RGBA32F, page_, page_, want, 0, GL_RGBA, GL_FLOAT, nullptr);
    glTexParameteri(GL_TEXTURE_2D_ARRAY, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D_ARRAY, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D_ARRAY, GL_TEXTURE_MAX_LEVEL, 0);
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      glDeleteTextures(1, &tex);
      return absl::ResourceExhaustedError(absl::StrCat("KeyImage atlas of ", want, " layers of ", page_, "x", page_,
                                                       " could not be allocated (", GlError(e), ")"));
    }
    if (atlas_tex_) {
      glBindFramebuffer(GL_READ_FRAMEBUFFER, copy_fbo_);
      glBindFramebuffer(GL_DRAW_FRAMEBUFFER, render_fbo_);
      for (int l = 0; l < atlas_layers_; ++l) {
        glFramebufferTextureLayer(GL_READ_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, atlas_tex_, 0, l);
        glFramebufferTextureLayer(GL_DRAW_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, tex, 0, l);
        glReadBuffer(GL_COLOR_ATTACHMENT0);
        const GLenum buf = GL_COLOR_ATTACHMENT0;
        glDrawBuffers(1, &buf);
        glBlitFramebuffer(0, 0, page_, page_, 0, 0, page_, page_, GL_COLOR_BUFFER_BIT, GL_NEAREST);
      }
      glBindFramebuffer(GL_FRAMEBUFFER, 0);
      glDeleteTextures(1, &atlas_tex_);
    }
    atlas_tex_ = tex;
    atlas_layers_ = want;
    return CheckGl("KeyImage atlas growth");
  }

  absl::Status PrepareTarget(int w, int h) {
    if (compose_tex_ && w == target_w_ && h == target_h_) return absl::OkStatus();
    if (compose_tex_) glDeleteTextures(1, &compose_tex_);
    glGenTextures(1, &compose_tex_);
    glActiveTexture(GL_TEXTURE0 + kUnitAtlas);
    glBindTexture(GL_TEXTURE_2D, compose_tex_);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA32F, w, h, 0, GL_RGBA, GL_FLOAT, nullptr);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glBindFramebuffer(GL_FRAMEBUFFER, compose_fbo_);
    glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, compose_tex_, 0);
    const GLenum status = glCheckFramebufferStatus(GL_FRAMEBUFFER);
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    if (status != GL_FRAMEBUFFER_COMPLETE) {
      glDeleteTextures(1, &compose_tex_);
      compose_tex_ = 0;
      return absl::InternalError(absl::StrCat("KeyImage composition target ", w, "x", h, " incomplete (0x",
                                              absl::Hex(status), ")"));
    }
    target_w_ = w;
    target_h_ = h;
    return CheckGl("KeyImage composition target");
  }

  // Renders jobs[order[0..count)] (sorted by atlas layer) into their tiles.
  absl::Status RenderBatch(const std::vector<KeyImageJob>& jobs, const size_t* order, size_t count, size_t voxels) {
    glBindBuffer(GL_TEXTURE_BUFFER, voxels_buf_);
    glBufferData(GL_TEXTURE_BUFFER, static_cast<GLsizeiptr>(count * voxels * sizeof(float)), nullptr, GL_STREAM_DRAW);
    std::vector<int32_t> pi;
    std::vector<double> pd = setup_doubles_;
    pi.reserve(count * kJobTexelsI * 4);
    pd.reserve(kSetupDoubles + count * kJobDoubles);
    for (size_t n = 0; n < count; ++n) {
      const KeyImageJob& j = jobs[order[n]];
      const Slot& s = slots_[j.slot];
      glBufferSubData(GL_TEXTURE_BUFFER, static_cast<GLintptr>(n * voxels * sizeof(float)),
                      static_cast<GLsizeiptr>(voxels * sizeof(float)), j.voxels);
      pi.insert(pi.end(), {s.tile.x, s.tile.y, j.x0, j.y0, j.w, j.h, static_cast<int32_t>(n * voxels), 0, j.px0, j.py0,
                           0, 0});
      pd.insert(pd.end(), {j.phase_x, j.phase_y});
      Push3(pd, j.clip_lo);
      Push3(pd, j.clip_hi);
      Push3(pd, j.origin);
    }
    glBindBuffer(GL_TEXTURE_BUFFER, 0);
    glActiveTexture(GL_TEXTURE0 + kUnitVoxels);
    glBindTexture(GL_TEXTURE_BUFFER, voxels_tex_);
    glTexBuffer(GL_TEXTURE_BUFFER, GL_R32F, voxels_buf_);
    glActiveTexture(GL_TEXTURE0 + kUnitLut);
    glBindTexture(GL_TEXTURE_BUFFER, lut_tex_);
    glTexBuffer(GL_TEXTURE_BUFFER, GL_RGBA32F, lut_buf_);
    BufferTexture(params_i_buf_, params_i_tex_, kUnitParamsI, GL_RGBA32I, pi.data(), pi.size() * sizeof(int32_t));
    BufferTexture(params_d_buf_, params_d_tex_, kUnitDoubles, GL_RG32UI, pd.data(), pd.size() * sizeof(double));
    glUseProgram(render_program_);
    glUniform2f(Loc(render_program_, "u_target"), static_cast<float>(page_), static_cast<float>(page_));
    const GLint first_loc = Loc(render_program_, "u_first");
    glBindFramebuffer(GL_FRAMEBUFFER, render_fbo_);
    const GLenum buf = GL_COLOR_ATTACHMENT0;
    glDrawBuffers(1, &buf);
    glViewport(0, 0, page_, page_);
    glDisable(GL_BLEND);
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_SCISSOR_TEST);
    glBindVertexArray(vao_);
    absl::Status status = absl::OkStatus();
    for (size_t n = 0; n < count;) {
      const int layer = slots_[jobs[order[n]].slot].tile.layer;
      size_t end = n;
      while (end < count && slots_[jobs[order[end]].slot].tile.layer == layer) ++end;
      glFramebufferTextureLayer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, atlas_tex_, 0, layer);
      if (GLenum fs = glCheckFramebufferStatus(GL_FRAMEBUFFER); fs != GL_FRAMEBUFFER_COMPLETE) {
        status = absl::InternalError(absl::StrCat("KeyImage atlas layer ", layer, " is not renderable (0x",
                                                  absl::Hex(fs), ")"));
        break;
      }
      glUniform1i(first_loc, static_cast<GLint>(n));
      glDrawArraysInstanced(GL_TRIANGLE_STRIP, 0, 4, static_cast<GLsizei>(end - n));
      n = end;
    }
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    glBindVertexArray(0);
    glUseProgram(0);
    glActiveTexture(GL_TEXTURE0);
    VOXCAST_RETURN_IF_ERROR(status);
    return CheckGl(absl::StrCat("KeyImage rendering (slots ", jobs[order[0]].slot, " .. ",
                                jobs[order[count - 1]].slot, ")"));
  }

  GlContext* context_;
  GLuint render_program_ = 0, compose_program_ = 0, vao_ = 0;
  GLuint voxels_buf_ = 0, voxels_tex_ = 0, lut_buf_ = 0, lut_tex_ = 0;
  GLuint params_i_buf_ = 0, params_i_tex_ = 0, params_d_buf_ = 0, params_d_tex_ = 0;
  GLuint tiles_buf_ = 0, tiles_tex_ = 0, list_buf_ = 0, list_tex_ = 0;
  GLuint atlas_tex_ = 0, render_fbo_ = 0, copy_fbo_ = 0;
  GLuint compose_fbo_ = 0, compose_tex_ = 0;
  int target_w_ = 0, target_h_ = 0;
  int atlas_layers_ = 0, max_layers_ = 0, page_ = 0;
  int64_t max_buffer_texels_ = 0;
  AtlasAllocator allocator_;
  KeyImageSetup setup_;
  bool have_setup_ = false;
  std::vector<Slot> slots_;
  std::vector<double> setup_doubles_;  // kSetupDoubles, as kCommon's LoadSetup() reads them
  uint64_t bytes_ = 0;
};

// Stands in when Init fails, so the reason reaches the caller through every status.
class FailedKeyImageOps final : public KeyImageOps {
 public:
  explicit FailedKeyImageOps(absl::Status why) : why_(std::move(why)) {}
  absl::Status Reset(const KeyImageSetup&) override { return why_; }
  absl::Status RenderKeyImages(const std::vector<KeyImageJob>&) override { return why_; }
  void Release(int) override {}
  absl::Status Compose(const std::vector<KeyImagePlacement>&, RenderImage&) override { return why_; }
  uint64_t resident_bytes() const override { return 0; }

 private:
  absl::Status why_;
};

}  // namespace

bool HasGlExtension(const char* name) {
  GLint n = 0;
  glGetIntegerv(GL_NUM_EXTENSIONS, &n);
  for (GLint i = 0; i < n; ++i) {
    const char* e = reinterpret_cast<const char*>(glGetStringi(GL_EXTENSIONS, static_cast<GLuint>(i)));
    if (e && std::strcmp(e, name) == 0) return true;
  }
  return false;
}

std::unique_ptr<KeyImageOps> CreateGlKeyImageOps(GlContext* context) {
  if (!context) return nullptr;
  auto ops = std::make_unique<GlKeyImageOps>(context);
  if (absl::Status st = ops->Init(); !st.ok()) {
    if (absl::IsUnimplemented(st)) return nullptr;  // this GL cannot; the caller renders regularly
    return std::make_unique<FailedKeyImageOps>(std::move(st));
  }
  return ops;
}

}  // namespace voxcast
