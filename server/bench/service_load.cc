#include "server/bench/service_load.h"

#include <algorithm>
#include <mutex>
#include <thread>

#include <grpcpp/grpcpp.h>

#include "absl/strings/str_cat.h"
#include "voxcast/v1/render.grpc.pb.h"

namespace voxcast {

using Clock = std::chrono::steady_clock;

double SessionLoadResult::latency_percentile(double q) const {
  if (latency_ms.empty()) return 0;
  std::vector<double> v = latency_ms;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

double SessionLoadResult::slowest_over_fastest() const {
  if (session_frames.empty()) return 0;
  const auto [lo, hi] = std::minmax_element(session_frames.begin(), session_frames.end());
  return *hi > 0 ? static_cast<double>(*lo) / static_cast<double>(*hi) : 0;
}

absl::StatusOr<SessionLoadResult> RunSessionLoad(const SessionLoadOptions& o) {
  if (o.sessions < 1 || o.sessions > 256) return absl::InvalidArgumentError("sessions outside 1..256");
  if (!(o.seconds > 0 && o.seconds <= 3600)) return absl::InvalidArgumentError("seconds outside (0, 3600]");
  SessionLoadResult out;
  out.sessions = o.sessions;
  out.session_frames.assign(o.sessions, 0);
  std::mutex mu;
  std::vector<std::vector<double>> latencies(o.sessions);
  v1::FrameTimings sums;
  double render_sum = 0;
  const auto start = Clock::now();
  const auto until = start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(o.seconds));
  std::vector<std::thread> threads;
  for (int s = 0; s < o.sessions; ++s) {
    threads.emplace_back([&, s] {
      auto fail = [&](const std::string& why) {
        std::lock_guard<std::mutex> lock(mu);
        ++out.errors;
        if (out.first_errors.size() < 5) out.first_errors.push_back(absl::StrCat("session ", s, ": ", why));
      };
      // A channel of its own, as separate viewers have.
      grpc::ChannelArguments args;
      args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
      args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
      args.SetMaxReceiveMessageSize(256 << 20);
      auto channel = grpc::CreateCustomChannel(o.address, grpc::InsecureChannelCredentials(), args);
      auto stub = v1::RenderService::NewStub(channel);
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(static_cast<int64_t>(o.seconds) + 120));
      if (!o.token.empty()) ctx.AddMetadata("authorization", "Bearer " + o.token);
      const auto opened = Clock::now();
      auto stream = stub->Session(&ctx);
      double azimuth = o.params.azimuth_deg() + 360.0 * s / o.sessions;
      uint64_t id = 0;
      bool first = true, first_full = true;
      while (Clock::now() < until) {
        v1::RenderControl control;
        control.set_control_id(++id);
        *control.mutable_params() = o.params;
        control.mutable_params()->set_azimuth_deg(std::fmod(azimuth, 360.0));
        control.set_moving(o.moving);
        control.set_accept_preview(true);
        azimuth += o.degrees_per_control;
        const auto sent = Clock::now();
        if (!stream->Write(control)) {
          const grpc::Status st = stream->Finish();
          fail(absl::StrCat("the session broke: ", st.error_message()));
          return;
        }
        // A control is answered by one frame, or by previews (more_follows) and then one.
        v1::RenderedFrame f;
        bool broke = false;
        for (;;) {
          if (!stream->Read(&f)) {
            broke = true;
            break;
          }
          if (f.error_code() != 0 || !f.more_follows()) break;
          std::lock_guard<std::mutex> lock(mu);
          ++out.previews;
          if (first && s == 0) {
            out.first_frame_ms = std::chrono::duration<double, std::milli>(Clock::now() - opened).count();
          }
          first = false;
        }
        if (broke) {
          const grpc::Status st = stream->Finish();
          fail(absl::StrCat("the session broke: ", st.error_message()));
          return;
        }
        const auto got = Clock::now();
        if (f.error_code() != 0) {
          fail(f.error());
          continue;
        }
        std::lock_guard<std::mutex> lock(mu);
        const double since_open = std::chrono::duration<double, std::milli>(got - opened).count();
        if (first && s == 0) out.first_frame_ms = since_open;
        first = false;
        if (first_full && !f.coarse() && s == 0) out.first_full_frame_ms = since_open;
        if (!f.coarse()) first_full = false;
        ++out.session_frames[s];
        out.image_bytes += f.image().size();
        latencies[s].push_back(std::chrono::duration<double, std::milli>(got - sent).count());
        const v1::FrameTimings& t = f.timings();
        v1::FrameTimings& m = sums;
        m.set_open_ms(m.open_ms() + t.open_ms());
        m.set_wait_ms(m.wait_ms() + t.wait_ms());
        m.set_plan_ms(m.plan_ms() + t.plan_ms());
        m.set_bricks_ms(m.bricks_ms() + t.bricks_ms());
        m.set_cast_ms(m.cast_ms() + t.cast_ms());
        m.set_encode_ms(m.encode_ms() + t.encode_ms());
        m.set_total_ms(m.total_ms() + t.total_ms());
        m.set_previous_send_ms(m.previous_send_ms() + t.previous_send_ms());
        render_sum += f.render_ms();
      }
      stream->WritesDone();
      const grpc::Status st = stream->Finish();
      if (!st.ok()) fail(absl::StrCat("the session ended with ", st.error_message()));
    });
  }
  for (std::thread& t : threads) t.join();
  out.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  for (int s = 0; s < o.sessions; ++s) {
    out.frames += out.session_frames[s];
    out.latency_ms.insert(out.latency_ms.end(), latencies[s].begin(), latencies[s].end());
  }
  if (out.frames > 0) {
    const double n = static_cast<double>(out.frames);
    v1::FrameTimings& m = out.mean_timings;
    m.set_open_ms(sums.open_ms() / n);
    m.set_wait_ms(sums.wait_ms() / n);
    m.set_plan_ms(sums.plan_ms() / n);
    m.set_bricks_ms(sums.bricks_ms() / n);
    m.set_cast_ms(sums.cast_ms() / n);
    m.set_encode_ms(sums.encode_ms() / n);
    m.set_total_ms(sums.total_ms() / n);
    m.set_previous_send_ms(sums.previous_send_ms() / n);
    out.mean_render_ms = render_sum / n;
  }
  return out;
}

}  // namespace voxcast
