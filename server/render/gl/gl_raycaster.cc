#include "server/render/gl/gl_raycaster.h"

#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/render/gl/gl_keyimage.h"
#include "server/render/keyimage_ops.h"
#include "server/render/ray_box.h"
#include "server/render/ray_jitter.h"
#include "server/render/view.h"

namespace voxcast {
namespace {

constexpr char kVertexShader[] = R"(#version 330 core
void main() {
  // One triangle covering the viewport.
  vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
)";

// Mirrors CpuRayCaster::Pixel step for step; see cpu_raycaster.cc for the why of each line.
// The ray's segment through the view box is ray_box.h's, in double precision as on the CPU
// (kRayBoxGlsl is pasted in after this prelude), and so is its ray-start jitter (kRayJitterGlsl,
// the same hash of the same pixel).
constexpr char kFragmentPrelude[] = "#version 330 core\n#extension GL_ARB_gpu_shader_fp64 : require\n";
constexpr char kFragmentShader[] = R"(
uniform sampler3D u_volume;
uniform usampler3D u_needed;
uniform sampler3D u_brick_min;
uniform sampler3D u_brick_max;
uniform sampler2D u_lut;
uniform usampler3D u_cell_needed;  // DVR: per cell, 0 = transparent
uniform sampler3D u_cell_min;
uniform sampler3D u_cell_max;
uniform sampler3D u_classified;   // per-voxel premultiplied RGBA8 (cluster TFs), when u_use_classified
uniform int u_use_classified;
uniform float u_opacity_step;     // samples per reference distance, for the classified opacity
uniform vec3 u_dims;
uniform ivec3 u_nbricks;
uniform float u_value_scale;
uniform float u_value_offset;
uniform float u_lut_lo;
uniform float u_lut_scale;
uniform float u_lut_last;
uniform vec3 u_eye;
uniform vec3 u_forward;
uniform vec3 u_right;
uniform vec3 u_up;
uniform float u_half_w;
uniform float u_half_h;
uniform float u_tan_half_fov;
uniform int u_perspective;
uniform mat3 u_inv_axes;
uniform vec3 u_origin;
uniform vec3 u_box_lo;
uniform vec3 u_box_hi;
uniform float u_step;
uniform int u_mode;      // 0 dvr, 1 mip, 2 minip, 3 average
uniform int u_shading;
uniform int u_skip;
uniform int u_jitter;        // DVR: start each ray a hashed fraction of a step late (ray_jitter.h)
uniform uint u_jitter_seed;
uniform float u_ert;
uniform float u_wlo;
uniform float u_whi;
uniform vec2 u_size;
uniform float u_ambient;
uniform float u_diffuse;
uniform float u_specular;
layout(location = 0) out vec4 o_color;
layout(location = 1) out float o_depth;

const float B = 32.0;
const float C = 8.0;
const int CPB = 4;  // cells per brick edge

float S(vec3 p) { return texture(u_volume, (p + 0.5) / u_dims).r * u_value_scale + u_value_offset; }

vec4 Lut(float v) {
  float x = clamp((v - u_lut_lo) * u_lut_scale, 0.0, u_lut_last);
  return texture(u_lut, vec2((x + 0.5) / (u_lut_last + 1.0), 0.5));
}

// A per-voxel classification at index point p: premultiplied RGBA interpolated (the
// texture's linear filter), back to straight colour, opacity corrected for the step, as the
// CPU ray caster does.
vec4 Classified(vec3 p) {
  vec4 c = texture(u_classified, (p + 0.5) / u_dims);
  if (!(c.a > 0.0)) return vec4(0.0);
  return vec4(c.rgb / c.a, 1.0 - pow(1.0 - min(c.a, 1.0), u_opacity_step));
}

float CubeExit(vec3 o, vec3 d, ivec3 c, float size) {
  float t = 1e30;
  for (int a = 0; a < 3; ++a) {
    if (d[a] > 1e-30) t = min(t, (float(c[a] + 1) * size - o[a]) / d[a]);
    else if (d[a] < -1e-30) t = min(t, (float(c[a]) * size - o[a]) / d[a]);
  }
  return t;
}

void main() {
  float sx = (gl_FragCoord.x / u_size.x) * 2.0 - 1.0;
  float sy = (gl_FragCoord.y / u_size.y) * 2.0 - 1.0;
  vec3 ow, dw;
  if (u_perspective != 0) {
    float aspect = u_size.x / u_size.y;
    ow = u_eye;
    dw = normalize(u_forward + (sx * aspect * u_right + sy * u_up) * u_tan_half_fov);
  } else {
    ow = u_eye + sx * u_half_w * u_right + sy * u_half_h * u_up;
    dw = u_forward;
  }
  vec3 o = u_inv_axes * (ow - u_origin);
  vec3 d = u_inv_axes * dw;
  o_color = vec4(0.0);
  o_depth = 1e30;
  double t_near, t_far;
  if (!IntersectBox(dvec3(o), dvec3(d), dvec3(u_box_lo), dvec3(u_box_hi), t_near, t_far) || t_far < 0.0) return;
  t_near = max(t_near, 0.0lf);
  // The CPU's pixel (px, py from the top-left): gl_FragCoord is the pixel centre, rows bottom-up.
  if (u_jitter != 0) {
    t_near += double(RayJitter(uint(gl_FragCoord.x), uint(u_size.y - gl_FragCoord.y), u_jitter_seed)) * double(u_step);
  }
  int count = int(SampleAtOrAfter(t_near, t_far, double(u_step)));  // samples in [t_near, t_far)
  float t0 = float(t_near);
  vec4 acc = vec4(0.0);
  float extreme = u_mode == 2 ? 1e30 : -1e30;
  float sum = 0.0;
  int hits = 0;
  bool done = false;
  for (int k = 0; k < count && !done;) {
    float t = t0 + float(k) * u_step;
    vec3 p = o + t * d;
    ivec3 b = clamp(ivec3(floor(p / B)), ivec3(0), u_nbricks - 1);
    int k_brick = min(count, max(k + 1, int(ceil((CubeExit(o, d, b, B) - t0) / u_step - 1e-6))));
    bool skip = texelFetch(u_needed, b, 0).r == 0u;
    if (!skip && u_skip != 0) {
      if (u_mode == 1 && texelFetch(u_brick_max, b, 0).r <= extreme) skip = true;
      if (u_mode == 2 && texelFetch(u_brick_min, b, 0).r >= extreme) skip = true;
    }
    if (skip) { k = k_brick; continue; }
    while (k < k_brick && !done) {
      float tc = t0 + float(k) * u_step;
      ivec3 c = clamp(ivec3(floor((o + tc * d) / C)), b * CPB, b * CPB + CPB - 1);
      int k_cell = min(k_brick, max(k + 1, int(ceil((CubeExit(o, d, c, C) - t0) / u_step - 1e-6))));
      bool skip_cell = false;
      if (u_skip != 0) {
        if (u_mode == 0) skip_cell = texelFetch(u_cell_needed, c, 0).r == 0u;
        else if (u_mode == 1) skip_cell = texelFetch(u_cell_max, c, 0).r <= extreme;
        else if (u_mode == 2) skip_cell = texelFetch(u_cell_min, c, 0).r >= extreme;
      }
      if (skip_cell) { k = k_cell; continue; }
      for (; k < k_cell; ++k) {
        float ts = t0 + float(k) * u_step;
        vec3 q = o + ts * d;
        float v = S(q);
        if (u_mode != 0) {
          ++hits;
          if (u_mode == 1) extreme = max(extreme, v);
          else if (u_mode == 2) extreme = min(extreme, v);
          else sum += v;
          continue;
        }
        vec4 col = u_use_classified != 0 ? Classified(q) : Lut(v);
        if (!(col.a > 0.0)) continue;
        vec3 rgb = col.rgb;
        if (u_shading != 0) {
          vec3 gi = 0.5 * vec3(S(q + vec3(1, 0, 0)) - S(q - vec3(1, 0, 0)),
                               S(q + vec3(0, 1, 0)) - S(q - vec3(0, 1, 0)),
                               S(q + vec3(0, 0, 1)) - S(q - vec3(0, 0, 1)));
          vec3 gw = transpose(u_inv_axes) * gi;
          float len = length(gw);
          float lit = u_ambient + u_diffuse, spec = 0.0;
          if (len > 1e-6) {
            float ndl = abs(dot(gw, dw)) / len;
            lit = u_ambient + u_diffuse * ndl;
            float n2 = ndl * ndl, n4 = n2 * n2, n8 = n4 * n4;
            spec = u_specular * n8 * n8 * n8;
          }
          rgb = min(vec3(1.0), rgb * lit + spec);
        }
        float w = (1.0 - acc.a) * col.a;
        acc += vec4(w * rgb, w);
        if (acc.a >= 0.5 && o_depth > 1e29) o_depth = ts;
        if (acc.a >= u_ert) { done = true; break; }
      }
    }
  }
  if (u_mode == 0) {
    o_color = acc;
  } else if (hits > 0) {
    float value = u_mode == 3 ? sum / float(hits) : extreme;
    float g = u_whi > u_wlo ? clamp((value - u_wlo) / (u_whi - u_wlo), 0.0, 1.0) : (value >= u_whi ? 1.0 : 0.0);
    o_color = vec4(g, g, g, 1.0);
  }
}
)";

// Particle trails (server/render/trails.h): quads given in pixel coordinates, premultiplied
// grey, blended over the framebuffer holding the MIP.
constexpr char kTrailVertexShader[] = R"(#version 330 core
layout(location = 0) in vec2 a_pixel;
layout(location = 1) in vec2 a_grey_alpha;
uniform vec2 u_size;
out vec4 v_color;
void main() {
  gl_Position = vec4(a_pixel.x / u_size.x * 2.0 - 1.0, 1.0 - a_pixel.y / u_size.y * 2.0, 0.0, 1.0);
  v_color = vec4(vec3(a_grey_alpha.x * a_grey_alpha.y), a_grey_alpha.y);
}
)";
constexpr char kTrailFragmentShader[] = R"(#version 330 core
in vec4 v_color;
layout(location = 0) out vec4 o_color;
void main() { o_color = v_color; }
)";

GLuint Compile(GLenum kind, const char* src, std::string* error) {
  GLuint s = glCreateShader(kind);
  glShaderSource(s, 1, &src, nullptr);
  glCompileShader(s);
  GLint ok = 0;
  glGetShaderiv(s, GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[2048] = {};
    glGetShaderInfoLog(s, sizeof(log) - 1, nullptr, log);
    *error = absl::StrCat("shader compile failed: ", log);
    glDeleteShader(s);
    return 0;
  }
  return s;
}

// A linked program of a vertex and a fragment shader; 0 with `error` set on failure.
GLuint LinkProgram(const char* vertex_src, const char* fragment_src, std::string* error) {
  const GLuint vs = Compile(GL_VERTEX_SHADER, vertex_src, error);
  if (!vs) return 0;
  const GLuint fs = Compile(GL_FRAGMENT_SHADER, fragment_src, error);
  if (!fs) {
    glDeleteShader(vs);
    return 0;
  }
  GLuint program = glCreateProgram();
  glAttachShader(program, vs);
  glAttachShader(program, fs);
  glLinkProgram(program);
  glDeleteShader(vs);
  glDeleteShader(fs);
  GLint ok = 0;
  glGetProgramiv(program, GL_LINK_STATUS, &ok);
  if (!ok) {
    char log[2048] = {};
    glGetProgramInfoLog(program, sizeof(log) - 1, nullptr, log);
    *error = absl::StrCat("shader link failed: ", log);
    glDeleteProgram(program);
    return 0;
  }
  return program;
}

class GlRayCaster final : public RenderBackend {
 public:
  explicit GlRayCaster(std::unique_ptr<GlContext> context) : context_(std::move(context)) {}
  ~GlRayCaster() override {
    keyimage_.reset();  // its GL objects go while the context lives
    if (context_->MakeCurrent()) {
      DropVolume();
      if (program_) glDeleteProgram(program_);
      if (vao_) glDeleteVertexArrays(1, &vao_);
      if (lut_tex_) glDeleteTextures(1, &lut_tex_);
      if (classified_tex_) glDeleteTextures(1, &classified_tex_);
      if (trail_program_) glDeleteProgram(trail_program_);
      if (trail_vao_) glDeleteVertexArrays(1, &trail_vao_);
      if (trail_vbo_) glDeleteBuffers(1, &trail_vbo_);
      DropTarget();
    }
  }

  bool Init(std::string* error) {
    if (!context_->MakeCurrent()) {
      *error = "cannot make the GL context current";
      return false;
    }
    // The ray/box rule is computed in double precision, as on the CPU (ray_box.h).
    if (!HasGlExtension("GL_ARB_gpu_shader_fp64")) {
      *error = "the GL driver has no double-precision shaders (GL_ARB_gpu_shader_fp64), which the ray/box rule "
               "shared with the CPU needs; use --backend cpu";
      return false;
    }
    const std::string fragment = std::string(kFragmentPrelude) + kRayBoxGlsl + kRayJitterGlsl + kFragmentShader;
    program_ = LinkProgram(kVertexShader, fragment.c_str(), error);
    if (!program_) return false;
    glGenVertexArrays(1, &vao_);
    glGenTextures(1, &lut_tex_);
    return glGetError() == GL_NO_ERROR;
  }

  std::string name() const override { return context_->name(); }
  std::string renderer() const override { return context_->renderer(); }

  // Created on first use, over the same context (thesis §2.2.2).
  uint64_t resident_bytes() const override {
    uint64_t b = 0;
    if (volume_tex_) {
      const uint64_t voxels = static_cast<uint64_t>(volume_dims_.x) * volume_dims_.y * volume_dims_.z;
      b += voxels * (integer_ ? 2 : 4);
      b += static_cast<uint64_t>(cells_[0]) * cells_[1] * cells_[2] * 4 * 3;  // cell min, max, needed
      b += cell_ranges_.size() * sizeof(BrickRange) + uploaded_.size();
    }
    if (classification_) {
      b += static_cast<uint64_t>(classification_->dims.x) * classification_->dims.y * classification_->dims.z * 4;
    }
    if (fbo_) b += static_cast<uint64_t>(target_w_) * target_h_ * (16 + 4);  // RGBA32F + R32F depth
    return b;
  }

  void ReleaseResident() override {
    if (!context_->MakeCurrent()) return;
    DropVolume();
    DropTarget();
    if (classified_tex_) glDeleteTextures(1, &classified_tex_);
    classified_tex_ = 0;
    classification_.reset();
  }

  KeyImageOps* keyimage_ops() override {
    if (!keyimage_) keyimage_ = CreateGlKeyImageOps(context_.get());
    return keyimage_.get();
  }

  // Trails as GL quads (two triangles each, GL's rules give a shared edge's pixels to one)
  // blended with (1, 1 - alpha) over `image` uploaded into the float target.
  absl::Status DrawTrails(const std::vector<TrailQuad>& quads, RenderImage& image) override {
    const int w = image.width, h = image.height;
    if (w < 1 || h < 1 || image.rgba.size() != static_cast<size_t>(w) * h * 4) {
      return absl::InvalidArgumentError("trails: the image to draw over has no pixels or a wrong size");
    }
    if (!context_->MakeCurrent()) return absl::UnavailableError(absl::StrCat(name(), ": cannot make context current"));
    if (!trail_program_) {
      std::string error;
      trail_program_ = LinkProgram(kTrailVertexShader, kTrailFragmentShader, &error);
      if (!trail_program_) return absl::InternalError(absl::StrCat(name(), ": trail shaders: ", error));
      glGenVertexArrays(1, &trail_vao_);
      glGenBuffers(1, &trail_vbo_);
      glBindVertexArray(trail_vao_);
      glBindBuffer(GL_ARRAY_BUFFER, trail_vbo_);
      glEnableVertexAttribArray(0);
      glVertexAttribPointer(0, 2, GL_FLOAT, GL_FALSE, 4 * sizeof(float), nullptr);
      glEnableVertexAttribArray(1);
      glVertexAttribPointer(1, 2, GL_FLOAT, GL_FALSE, 4 * sizeof(float), reinterpret_cast<void*>(2 * sizeof(float)));
      glBindVertexArray(0);
    }
    VOXCAST_RETURN_IF_ERROR(PrepareTarget(w, h));
    // The background, bottom row first.
    std::vector<float> rows(image.rgba.size());
    const size_t row_floats = static_cast<size_t>(w) * 4;
    for (int y = 0; y < h; ++y) {
      std::memcpy(&rows[(h - 1 - y) * row_floats], &image.rgba[y * row_floats], row_floats * sizeof(float));
    }
    glBindTexture(GL_TEXTURE_2D, color_tex_);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, w, h, GL_RGBA, GL_FLOAT, rows.data());
    std::vector<float> vertices;
    vertices.reserve(quads.size() * 6 * 4);
    for (const TrailQuad& q : quads) {
      for (int k : {0, 1, 2, 0, 2, 3}) {
        vertices.insert(vertices.end(), {q.xy[2 * k], q.xy[2 * k + 1], q.grey, q.alpha});
      }
    }
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    const GLenum buf = GL_COLOR_ATTACHMENT0;
    glDrawBuffers(1, &buf);
    glViewport(0, 0, w, h);
    glDisable(GL_DEPTH_TEST);
    glEnable(GL_BLEND);
    glBlendFunc(GL_ONE, GL_ONE_MINUS_SRC_ALPHA);
    glUseProgram(trail_program_);
    glUniform2f(glGetUniformLocation(trail_program_, "u_size"), static_cast<float>(w), static_cast<float>(h));
    glBindVertexArray(trail_vao_);
    glBindBuffer(GL_ARRAY_BUFFER, trail_vbo_);
    glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(vertices.size() * sizeof(float)), vertices.data(),
                 GL_STREAM_DRAW);
    glDrawArrays(GL_TRIANGLES, 0, static_cast<GLsizei>(vertices.size() / 4));
    glBindVertexArray(0);
    glDisable(GL_BLEND);
    glReadBuffer(GL_COLOR_ATTACHMENT0);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glReadPixels(0, 0, w, h, GL_RGBA, GL_FLOAT, rows.data());
    for (int y = 0; y < h; ++y) {
      std::memcpy(&image.rgba[y * row_floats], &rows[(h - 1 - y) * row_floats], row_floats * sizeof(float));
    }
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      return absl::InternalError(absl::StrCat(name(), ": GL error 0x", absl::Hex(e), " drawing trails"));
    }
    return absl::OkStatus();
  }

  absl::StatusOr<RenderImage> Render(const Study& study, BrickSource& source, const RenderRequest& req) override {
    const auto start = std::chrono::steady_clock::now();
    if (!context_->MakeCurrent()) return absl::UnavailableError(absl::StrCat(name(), ": cannot make context current"));
    VOXCAST_ASSIGN_OR_RETURN(const RenderPlan plan, PlanRender(study, source, req));
    const auto planned = std::chrono::steady_clock::now();
    const ViewSetup& view = plan.view;
    const TransferLut& lut = plan.lut;
    const BrickLayout& layout = source.layout();
    VOXCAST_RETURN_IF_ERROR(PrepareVolume(study, source, req.frame, layout, plan.ranges, plan.needed,
                                          req.mode == RenderMode::kDvr ? &lut : nullptr, req.classification.get()));
    const auto uploaded_at = std::chrono::steady_clock::now();
    VOXCAST_RETURN_IF_ERROR(PrepareClassification(req.classification));
    VOXCAST_RETURN_IF_ERROR(PrepareTarget(req.width, req.height));

    // Transfer table.
    glActiveTexture(GL_TEXTURE4);
    glBindTexture(GL_TEXTURE_2D, lut_tex_);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA32F, static_cast<GLsizei>(lut.table().size()), 1, 0, GL_RGBA, GL_FLOAT,
                 lut.table().data());
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);

    glUseProgram(program_);
    auto loc = [&](const char* n) { return glGetUniformLocation(program_, n); };
    glUniform1i(loc("u_volume"), 0);
    glUniform1i(loc("u_needed"), 1);
    glUniform1i(loc("u_brick_min"), 2);
    glUniform1i(loc("u_brick_max"), 3);
    glUniform1i(loc("u_lut"), 4);
    glUniform1i(loc("u_cell_needed"), 5);
    glUniform1i(loc("u_cell_min"), 6);
    glUniform1i(loc("u_cell_max"), 7);
    glUniform1i(loc("u_classified"), 8);
    glUniform1i(loc("u_use_classified"), req.classification ? 1 : 0);
    glUniform1f(loc("u_opacity_step"), static_cast<float>(req.OpacityStep()));
    const Dims& d = study.dims();
    glUniform3f(loc("u_dims"), static_cast<float>(d.x), static_cast<float>(d.y), static_cast<float>(d.z));
    glUniform3i(loc("u_nbricks"), static_cast<GLint>(layout.bricks[0]), static_cast<GLint>(layout.bricks[1]),
                static_cast<GLint>(layout.bricks[2]));
    glUniform1f(loc("u_value_scale"), value_scale_);
    glUniform1f(loc("u_value_offset"), value_offset_);
    const double lut_scale = lut.stored_max() > lut.stored_min()
                                 ? (lut.table().size() - 1) / (lut.stored_max() - lut.stored_min())
                                 : 0.0;
    glUniform1f(loc("u_lut_lo"), static_cast<float>(lut.stored_min()));
    glUniform1f(loc("u_lut_scale"), static_cast<float>(lut_scale));
    glUniform1f(loc("u_lut_last"), static_cast<float>(lut.table().size() - 1));
    auto v3 = [&](const char* n, const Vec3d& v) {
      glUniform3f(loc(n), static_cast<float>(v[0]), static_cast<float>(v[1]), static_cast<float>(v[2]));
    };
    v3("u_eye", view.eye);
    v3("u_forward", view.forward);
    v3("u_right", view.right);
    v3("u_up", view.up);
    v3("u_origin", view.origin);
    v3("u_box_lo", view.box_lo);
    v3("u_box_hi", view.box_hi);
    glUniform1f(loc("u_half_w"), static_cast<float>(view.half_width));
    glUniform1f(loc("u_half_h"), static_cast<float>(view.half_height));
    glUniform1f(loc("u_tan_half_fov"), static_cast<float>(view.tan_half_fov));
    glUniform1i(loc("u_perspective"), view.perspective ? 1 : 0);
    float m[9];
    for (int i = 0; i < 9; ++i) m[i] = static_cast<float>(view.inv_axes[i]);
    glUniformMatrix3fv(loc("u_inv_axes"), 1, GL_TRUE, m);  // row-major on our side
    glUniform1f(loc("u_step"), static_cast<float>(view.step_mm));
    glUniform1i(loc("u_mode"), static_cast<int>(req.mode));
    glUniform1i(loc("u_shading"), req.shading ? 1 : 0);
    glUniform1i(loc("u_skip"), req.skip_bricks ? 1 : 0);
    glUniform1i(loc("u_jitter"), req.mode == RenderMode::kDvr && req.jitter ? 1 : 0);
    glUniform1ui(loc("u_jitter_seed"), req.jitter_seed);
    glUniform1f(loc("u_ert"), static_cast<float>(req.early_termination));
    glUniform1f(loc("u_wlo"), static_cast<float>(plan.window_lo));
    glUniform1f(loc("u_whi"), static_cast<float>(plan.window_hi));
    glUniform2f(loc("u_size"), static_cast<float>(req.width), static_cast<float>(req.height));
    glUniform1f(loc("u_ambient"), kAmbient);
    glUniform1f(loc("u_diffuse"), kDiffuse);
    glUniform1f(loc("u_specular"), kSpecular);

    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    const GLenum bufs[2] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1};
    glDrawBuffers(2, bufs);
    glViewport(0, 0, req.width, req.height);
    glDisable(GL_BLEND);
    glDisable(GL_DEPTH_TEST);
    glBindVertexArray(vao_);
    glDrawArrays(GL_TRIANGLES, 0, 3);

    RenderImage out;
    out.width = req.width;
    out.height = req.height;
    std::vector<float> rows(static_cast<size_t>(req.width) * req.height * 4);
    glReadBuffer(GL_COLOR_ATTACHMENT0);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glReadPixels(0, 0, req.width, req.height, GL_RGBA, GL_FLOAT, rows.data());
    out.rgba.resize(rows.size());
    const size_t row_floats = static_cast<size_t>(req.width) * 4;
    for (int y = 0; y < req.height; ++y) {  // GL rows run bottom-up
      std::memcpy(&out.rgba[y * row_floats], &rows[(req.height - 1 - y) * row_floats], row_floats * sizeof(float));
    }
    if (req.want_depth) {
      std::vector<float> depth(static_cast<size_t>(req.width) * req.height);
      glReadBuffer(GL_COLOR_ATTACHMENT1);
      glReadPixels(0, 0, req.width, req.height, GL_RED, GL_FLOAT, depth.data());
      out.depth.resize(depth.size());
      for (int y = 0; y < req.height; ++y) {
        for (int x = 0; x < req.width; ++x) {
          const float z = depth[(req.height - 1 - y) * static_cast<size_t>(req.width) + x];
          out.depth[y * static_cast<size_t>(req.width) + x] = z > 1e29f ? std::numeric_limits<float>::infinity() : z;
        }
      }
    }
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      return absl::InternalError(absl::StrCat(name(), ": GL error 0x", absl::Hex(e)));
    }
    int64_t uploaded = 0;
    for (uint8_t u : uploaded_) uploaded += u;
    out.placement = PlacementOf(view, req.width, req.height);
    out.stats.backend = name();
    out.stats.bricks_total = layout.count();
    out.stats.bricks_skipped = layout.count() - uploaded;
    using Ms = std::chrono::duration<double, std::milli>;
    const auto end = std::chrono::steady_clock::now();
    out.stats.plan_ms = Ms(planned - start).count();
    out.stats.bricks_ms = Ms(uploaded_at - planned).count();  // fetched, decoded and uploaded
    out.stats.cast_ms = Ms(end - uploaded_at).count();        // drawn and read back
    out.stats.ms = Ms(end - start).count();
    return out;
  }

 private:
  // The per-voxel classification as an RGBA8 3-D texture on unit 8, uploaded when it
  // changes (kept by identity: the service hands the same object while its TF is unchanged).
  absl::Status PrepareClassification(const std::shared_ptr<const VoxelClassification>& c) {
    if (!classified_tex_) glGenTextures(1, &classified_tex_);
    glActiveTexture(GL_TEXTURE8);
    glBindTexture(GL_TEXTURE_3D, classified_tex_);
    if (c && c != classification_) {
      glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
      glTexImage3D(GL_TEXTURE_3D, 0, GL_RGBA8, static_cast<GLsizei>(c->dims.x), static_cast<GLsizei>(c->dims.y),
                   static_cast<GLsizei>(c->dims.z), 0, GL_RGBA, GL_UNSIGNED_BYTE, c->rgba.data());
      glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R}) {
        glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
      }
      classification_ = c;
      if (GLenum e = glGetError(); e != GL_NO_ERROR) {
        classification_.reset();
        return absl::ResourceExhaustedError(
            absl::StrCat(name(), ": classification upload failed (GL error 0x", absl::Hex(e), ")"));
      }
    }
    glActiveTexture(GL_TEXTURE0);
    return absl::OkStatus();
  }

  void DropVolume() {
    GLuint t[7] = {volume_tex_, needed_tex_, min_tex_, max_tex_, cell_needed_tex_, cell_min_tex_, cell_max_tex_};
    glDeleteTextures(7, t);
    volume_tex_ = needed_tex_ = min_tex_ = max_tex_ = cell_needed_tex_ = cell_min_tex_ = cell_max_tex_ = 0;
    volume_source_ = 0;
    uploaded_.clear();
    cell_ranges_.clear();
  }
  void DropTarget() {
    if (fbo_) glDeleteFramebuffers(1, &fbo_);
    GLuint t[2] = {color_tex_, depth_tex_};
    glDeleteTextures(2, t);
    fbo_ = color_tex_ = depth_tex_ = 0;
    target_w_ = target_h_ = 0;
  }

  absl::Status PrepareTarget(int w, int h) {
    if (fbo_ && w == target_w_ && h == target_h_) return absl::OkStatus();
    DropTarget();
    glGenFramebuffers(1, &fbo_);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    auto make = [&](GLuint& tex, GLenum internal, GLenum format, GLenum attachment) {
      glGenTextures(1, &tex);
      glBindTexture(GL_TEXTURE_2D, tex);
      glTexImage2D(GL_TEXTURE_2D, 0, internal, w, h, 0, format, GL_FLOAT, nullptr);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
      glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
      glFramebufferTexture2D(GL_FRAMEBUFFER, attachment, GL_TEXTURE_2D, tex, 0);
    };
    make(color_tex_, GL_RGBA32F, GL_RGBA, GL_COLOR_ATTACHMENT0);
    make(depth_tex_, GL_R32F, GL_RED, GL_COLOR_ATTACHMENT1);
    const GLenum status = glCheckFramebufferStatus(GL_FRAMEBUFFER);
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    if (status != GL_FRAMEBUFFER_COMPLETE) {
      DropTarget();
      return absl::InternalError(absl::StrCat(name(), ": float framebuffer incomplete (0x", absl::Hex(status), ")"));
    }
    target_w_ = w;
    target_h_ = h;
    return absl::OkStatus();
  }

  // Uploads the bricks `needed` asks for that are not on the GPU yet.
  // `lut`: the DVR classification (null for the projection modes).
  absl::Status PrepareVolume(const Study& study, BrickSource& source, int64_t frame, const BrickLayout& layout,
                             const std::vector<BrickRange>& ranges, const std::vector<uint8_t>& needed,
                             const TransferLut* lut, const VoxelClassification* classification) {
    const Dims& d = study.dims();
    if (volume_source_ != source.id() || volume_frame_ != frame || !(volume_dims_ == d)) {
      DropVolume();
      GLint max3d = 0;
      glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &max3d);
      if (d.x > max3d || d.y > max3d || d.z > max3d) {
        return absl::ResourceExhaustedError(absl::StrCat(name(), ": volume ", d.x, "x", d.y, "x", d.z,
                                                         " exceeds GL_MAX_3D_TEXTURE_SIZE ", max3d));
      }
      const auto [lo, hi] = source.StudyRange();
      integer_ = study.type() != VoxelType::kF32 && hi - lo <= 65535;
      value_offset_ = integer_ ? static_cast<float>(lo) : 0.0f;
      value_scale_ = integer_ ? 65535.0f : 1.0f;
      stored_lo_ = lo;
      glGenTextures(1, &volume_tex_);
      glActiveTexture(GL_TEXTURE0);
      glBindTexture(GL_TEXTURE_3D, volume_tex_);
      glTexImage3D(GL_TEXTURE_3D, 0, integer_ ? GL_R16 : GL_R32F, static_cast<GLsizei>(d.x), static_cast<GLsizei>(d.y),
                   static_cast<GLsizei>(d.z), 0, GL_RED, integer_ ? GL_UNSIGNED_SHORT : GL_FLOAT, nullptr);
      glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
      glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
      for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R}) {
        glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
      }
      std::vector<float> mins(layout.count()), maxs(layout.count());
      for (int64_t i = 0; i < layout.count(); ++i) {
        mins[i] = ranges[i].min;
        maxs[i] = ranges[i].max;
      }
      auto brick_tex = [&](GLuint& tex, GLenum unit, const std::vector<float>& v) {
        glGenTextures(1, &tex);
        glActiveTexture(unit);
        glBindTexture(GL_TEXTURE_3D, tex);
        glTexImage3D(GL_TEXTURE_3D, 0, GL_R32F, static_cast<GLsizei>(layout.bricks[0]),
                     static_cast<GLsizei>(layout.bricks[1]), static_cast<GLsizei>(layout.bricks[2]), 0, GL_RED,
                     GL_FLOAT, v.data());
        glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
        glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
      };
      brick_tex(min_tex_, GL_TEXTURE2, mins);
      brick_tex(max_tex_, GL_TEXTURE3, maxs);
      for (int a = 0; a < 3; ++a) cells_[a] = layout.bricks[a] * kCellsPerBrick;
      const std::vector<float> zeros(static_cast<size_t>(cells_[0] * cells_[1] * cells_[2]), 0.0f);
      auto cell_tex = [&](GLuint& tex, GLenum unit) {
        glGenTextures(1, &tex);
        glActiveTexture(unit);
        glBindTexture(GL_TEXTURE_3D, tex);
        glTexImage3D(GL_TEXTURE_3D, 0, GL_R32F, static_cast<GLsizei>(cells_[0]), static_cast<GLsizei>(cells_[1]),
                     static_cast<GLsizei>(cells_[2]), 0, GL_RED, GL_FLOAT, zeros.data());
        glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
        glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
      };
      cell_tex(cell_min_tex_, GL_TEXTURE6);
      cell_tex(cell_max_tex_, GL_TEXTURE7);
      glGenTextures(1, &cell_needed_tex_);
      cell_ranges_.assign(layout.count() * kCellsPerBrick3, BrickRange{});
      glGenTextures(1, &needed_tex_);
      volume_source_ = source.id();
      volume_frame_ = frame;
      volume_dims_ = d;
      uploaded_.assign(layout.count(), 0);
    }
    // Upload what is newly needed.
    glActiveTexture(GL_TEXTURE0);
    glBindTexture(GL_TEXTURE_3D, volume_tex_);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    std::vector<uint16_t> u16;
    std::vector<float> f32;
    for (int64_t i = 0; i < layout.count(); ++i) {
      if (!needed[i] || uploaded_[i]) continue;
      VOXCAST_ASSIGN_OR_RETURN(auto brick, source.Load(frame, i));
      const int64_t b[3] = {i % layout.bricks[0], (i / layout.bricks[0]) % layout.bricks[1],
                            i / (layout.bricks[0] * layout.bricks[1])};
      {
        const auto cells = CellRanges(*brick, layout, i);
        std::copy(cells.begin(), cells.end(), cell_ranges_.begin() + i * kCellsPerBrick3);
        float cmin[kCellsPerBrick3], cmax[kCellsPerBrick3];
        for (int c = 0; c < kCellsPerBrick3; ++c) {
          cmin[c] = cells[c].min;
          cmax[c] = cells[c].max;
        }
        for (auto [tex, data] : {std::pair<GLuint, const float*>{cell_min_tex_, cmin}, {cell_max_tex_, cmax}}) {
          glBindTexture(GL_TEXTURE_3D, tex);
          glTexSubImage3D(GL_TEXTURE_3D, 0, static_cast<GLint>(b[0] * kCellsPerBrick), static_cast<GLint>(b[1] * kCellsPerBrick),
                          static_cast<GLint>(b[2] * kCellsPerBrick), kCellsPerBrick, kCellsPerBrick, kCellsPerBrick,
                          GL_RED, GL_FLOAT, data);
        }
        glBindTexture(GL_TEXTURE_3D, volume_tex_);
      }
      // The brick's samples plus the apron they read, clipped to the volume.
      int64_t lo[3], hi[3];
      const int64_t n[3] = {d.x, d.y, d.z};
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::max<int64_t>(0, b[a] * kBrickSize - kApron);
        hi[a] = std::min<int64_t>(n[a], (b[a] + 1) * kBrickSize + kApron);  // exclusive
      }
      const int64_t ex = hi[0] - lo[0], ey = hi[1] - lo[1], ez = hi[2] - lo[2];
      const size_t count = static_cast<size_t>(ex * ey * ez);
      if (integer_) u16.resize(count); else f32.resize(count);
      size_t o = 0;
      for (int64_t z = lo[2]; z < hi[2]; ++z)
        for (int64_t y = lo[1]; y < hi[1]; ++y)
          for (int64_t x = lo[0]; x < hi[0]; ++x, ++o) {
            const size_t src = (static_cast<size_t>(z - b[2] * kBrickSize + kApron) * kBrickStride +
                                static_cast<size_t>(y - b[1] * kBrickSize + kApron)) * kBrickStride +
                               static_cast<size_t>(x - b[0] * kBrickSize + kApron);
            const float v = (*brick)[src];
            if (integer_) u16[o] = static_cast<uint16_t>(std::lround(v - stored_lo_));
            else f32[o] = v;
          }
      glTexSubImage3D(GL_TEXTURE_3D, 0, static_cast<GLint>(lo[0]), static_cast<GLint>(lo[1]), static_cast<GLint>(lo[2]),
                      static_cast<GLsizei>(ex), static_cast<GLsizei>(ey), static_cast<GLsizei>(ez), GL_RED,
                      integer_ ? GL_UNSIGNED_SHORT : GL_FLOAT, integer_ ? static_cast<const void*>(u16.data()) : f32.data());
      uploaded_[i] = 1;
    }
    // Cells a DVR request may sample: in a needed, uploaded brick and not transparent.
    std::vector<uint8_t> cell_needed(static_cast<size_t>(cells_[0] * cells_[1] * cells_[2]), 0);
    if (lut) {
      for (int64_t i = 0; i < layout.count(); ++i) {
        if (!needed[i] || !uploaded_[i]) continue;
        const int64_t b[3] = {i % layout.bricks[0], (i / layout.bricks[0]) % layout.bricks[1],
                              i / (layout.bricks[0] * layout.bricks[1])};
        for (int c = 0; c < kCellsPerBrick3; ++c) {
          const BrickRange& r = cell_ranges_[i * kCellsPerBrick3 + c];
          const int64_t cx = b[0] * kCellsPerBrick + c % kCellsPerBrick;
          const int64_t cy = b[1] * kCellsPerBrick + (c / kCellsPerBrick) % kCellsPerBrick;
          const int64_t cz = b[2] * kCellsPerBrick + c / (kCellsPerBrick * kCellsPerBrick);
          cell_needed[(cz * cells_[1] + cy) * cells_[0] + cx] =
              classification ? classification->cell_visible[i * kCellsPerBrick3 + c] != 0
                             : lut->MaxOpacity(r.min, r.max) > 0.0f;
        }
      }
    }
    glActiveTexture(GL_TEXTURE5);
    glBindTexture(GL_TEXTURE_3D, cell_needed_tex_);
    glTexImage3D(GL_TEXTURE_3D, 0, GL_R8UI, static_cast<GLsizei>(cells_[0]), static_cast<GLsizei>(cells_[1]),
                 static_cast<GLsizei>(cells_[2]), 0, GL_RED_INTEGER, GL_UNSIGNED_BYTE, cell_needed.data());
    glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glActiveTexture(GL_TEXTURE6);
    glBindTexture(GL_TEXTURE_3D, cell_min_tex_);
    glActiveTexture(GL_TEXTURE7);
    glBindTexture(GL_TEXTURE_3D, cell_max_tex_);
    // Occupancy for this request: what the rays may sample.
    glActiveTexture(GL_TEXTURE1);
    glBindTexture(GL_TEXTURE_3D, needed_tex_);
    glTexImage3D(GL_TEXTURE_3D, 0, GL_R8UI, static_cast<GLsizei>(layout.bricks[0]), static_cast<GLsizei>(layout.bricks[1]),
                 static_cast<GLsizei>(layout.bricks[2]), 0, GL_RED_INTEGER, GL_UNSIGNED_BYTE, needed.data());
    glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glActiveTexture(GL_TEXTURE0);
    glBindTexture(GL_TEXTURE_3D, volume_tex_);
    glActiveTexture(GL_TEXTURE2);
    glBindTexture(GL_TEXTURE_3D, min_tex_);
    glActiveTexture(GL_TEXTURE3);
    glBindTexture(GL_TEXTURE_3D, max_tex_);
    if (GLenum e = glGetError(); e != GL_NO_ERROR) {
      return absl::ResourceExhaustedError(absl::StrCat(name(), ": volume upload failed (GL error 0x", absl::Hex(e), ")"));
    }
    return absl::OkStatus();
  }

  std::unique_ptr<GlContext> context_;
  std::unique_ptr<KeyImageOps> keyimage_;
  GLuint program_ = 0, vao_ = 0, lut_tex_ = 0;
  GLuint trail_program_ = 0, trail_vao_ = 0, trail_vbo_ = 0;
  GLuint volume_tex_ = 0, needed_tex_ = 0, min_tex_ = 0, max_tex_ = 0;
  GLuint cell_needed_tex_ = 0, cell_min_tex_ = 0, cell_max_tex_ = 0;
  GLuint classified_tex_ = 0;
  std::shared_ptr<const VoxelClassification> classification_;  // what classified_tex_ holds
  int64_t cells_[3] = {0, 0, 0};
  std::vector<BrickRange> cell_ranges_;  // kCellsPerBrick3 per uploaded brick
  GLuint fbo_ = 0, color_tex_ = 0, depth_tex_ = 0;
  int target_w_ = 0, target_h_ = 0;
  uint64_t volume_source_ = 0;  // BrickSource::id() of the uploaded volume
  int64_t volume_frame_ = -1;
  Dims volume_dims_;
  bool integer_ = true;
  float value_scale_ = 1, value_offset_ = 0;
  double stored_lo_ = 0;
  std::vector<uint8_t> uploaded_;
};

}  // namespace

RenderBackend* CreateGlRayCaster(std::unique_ptr<GlContext> context, std::string* error) {
  auto backend = std::make_unique<GlRayCaster>(std::move(context));
  if (!backend->Init(error)) return nullptr;
  return backend.release();
}

}  // namespace voxcast
