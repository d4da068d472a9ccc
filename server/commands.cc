#include "server/commands.h"

#include <set>
#include <string>

#include "common/base/codec_option_names.h"
#include "server/bench/codec_bench.h"
#include "server/bench/service_bench.h"
#include "server/render/render_cli.h"
#include "server/tf/tf_cli.h"
#include "server/vessel/vessel_cli.h"

namespace voxcast {
namespace {

const std::vector<std::string> kBackends = {"cpu", "egl", "osmesa", "auto"};
const std::vector<std::string> kImages = {".png", ".jpg", ".jpeg", ".webp", ".exr"};  // WriteImage
// WriteNrrd writes an attached NRRD; a name ending in .gz gzip-encodes its data.
const std::vector<std::string> kNrrd = {".nrrd", ".nrrd.gz"};

std::set<std::string> Without(std::set<std::string> s, const std::set<std::string>& drop) {
  for (const auto& d : drop) s.erase(d);
  return s;
}

// --series and --geometry: how an INPUT is read (LoadOptionsFrom).
CommandSpec& WithLoadOptions(CommandSpec& c) {
  return c.Text({"series"}).Choices("geometry", {"resample", "acquired", "refuse"});
}

// The view flags of `render` (RenderRequestFromArgs), typed. `threads` is listed by
// RenderValuedOptions but read by nothing, so no command accepts it.
// What a frame's image gets burned in: `render` writes it; `flow` and `bench render` do not.
const std::set<std::string> kBurnIn = {"no-lossy-label", "burn-orientation", "burn-scale", "burn-source"};

std::set<std::string> With(std::set<std::string> s, const std::set<std::string>& more) {
  s.insert(more.begin(), more.end());
  return s;
}

CommandSpec& WithRenderOptions(CommandSpec& c, const std::set<std::string>& drop) {
  c.Text(Without(RenderValuedOptions(), drop)).Switches(Without(RenderFlagOptions(), drop));
  for (const char* n : {"azimuth", "elevation", "zoom", "fov", "window", "level", "step", "ert"}) {
    if (!drop.count(n)) c.Numbers({n});
  }
  if (!drop.count("frame")) c.Integers({"frame"});
  if (!drop.count("mode")) c.Choices("mode", {"dvr", "mip", "minip", "avg", "average"});
  c.Choices("backend", kBackends);
  if (!drop.count("view")) c.Choices("view", {"anterior", "posterior", "left", "right", "superior", "inferior"});
  if (!drop.count("fit")) c.Choices("fit", {"visible", "tight", "box"});
  return c;
}

CommandLine Build() {
  CommandLine cl("voxcast-server", " <command> [options]\n");
  {
    CommandSpec c("serve",
                  "serve --listen 127.0.0.1:PORT [--store DIR]   run the gRPC service (PORT 0: any free port;\n"
                  "       [--cache-mb MB] [--jobs N] [--render-workers N] [--backend cpu|egl|osmesa]  store: ./voxcast-store;\n"
                  "                             render workers: one per core by default)\n"
                  "       [--catalog postgresql://...]  the catalog in PostgreSQL, shared by replicas on one --store\n"
                  "                                       volume (default: DIR/catalog.sqlite, one node)\n"
                  "       [--objects s3://BUCKET/PREFIX?endpoint=URL]  the studies' objects in an S3-compatible\n"
                  "                             store (credentials: AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY;\n"
                  "                             default: files under DIR/studies; &part_mb=N: multipart\n"
                  "                             uploads in parts of N MiB above that size, default 64)\n"
                  "       [--tls-cert CERT.pem --tls-key KEY.pem]  TLS on the port\n"
                  "       [--metrics-listen 127.0.0.1:PORT] [--log FILE|-]  Prometheus /metrics; JSON-line access log\n"
                  "       [--pacs-allow HOST[:PORT],...]  PACS hosts ingest may reach (globs); none by default\n"
                  "       [--ingest-root DIR]...  directories Ingest may read server paths from (repeatable);\n"
                  "                             none by default: clients upload, the server reads none of its files\n"
                  "       [--max-study-bytes N[K|M|G|T]]  largest decoded study an ingest may allocate\n"
                  "                             (default: a quarter of the memory); [--ingest-slots N] loads at once (2)\n"
                  "       [--max-pixels N]      largest frame a render may ask for, width x height (default 4096x4096)\n"
                  "       [--full-quality-source original|best-encoding]  what a full-quality frame at rest that\n"
                  "                             names no codec is drawn from: the original where it is stored\n"
                  "                             (default; moving frames and previews from the newest encoding),\n"
                  "                             or the newest encoding for every frame\n"
                  "       [--insecure]          allow a --listen beyond loopback without --auth-tokens\n"
                  "       [--auth-tokens FILE]  bearer tokens, lines TOKEN reader|writer|admin STUDY-GLOB (mode 600);\n"
                  "                             without it every client has full access (keep --listen on 127.0.0.1)\n"
                  "       [--audit-log FILE]    one JSON line per study or catalog call (default with tokens: stderr)\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"listen", "store", "catalog", "objects", "tls-cert", "tls-key", "metrics-listen", "log", "pacs-allow",
               "max-study-bytes", "auth-tokens", "audit-log"})
        .Integers({"cache-mb", "jobs", "render-workers", "ingest-slots", "max-pixels"})
        .Repeatable("ingest-root")
        .Switches({"insecure"})
        .Choices("backend", kBackends)
        .Choices("full-quality-source", {"original", "best-encoding"});
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("ingest",
                  "ingest INPUT... [--out FILE.nrrd|FILE.nrrd.gz] [--series UID] [--geometry resample|acquired|refuse]\n"
                  "                                               load a study, print its summary, write it as NRRD\n"
                  "                                               (.nrrd.gz: gzip-encoded data)\n");
    c.Positionals("an INPUT (a DICOM folder or files, NIfTI, NRRD, MetaImage, NumPy, .esw or .kbk)", 1, CommandSpec::kAny)
        .Extensions("out", kNrrd);
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("render",
                  "render INPUT... --out FILE.png|.jpg|.jpeg|.webp|.exr [--mode dvr|mip|minip|avg] [--size WxH]\n"
                  "       [--view anterior|posterior|left|right|superior|inferior] [--azimuth DEG --elevation DEG]\n"
                  "       [--zoom Z] [--fit visible|tight|box] [--perspective [--fov DEG]] [--tf PRESET|FILE]\n"
                  "       [--backend cpu|egl|osmesa] [--frame T] [--crop x0,y0,z0,x1,y1,z1] [--window W --level L]\n"
                  "       [--step S] [--ert A] [--no-shading] [--no-jitter] [--no-skip] [--depth] [--no-keyimage]\n"
                  "       [--format jpeg|png|webp|exr (must match --out)] [--quality 1..100 (JPEG, WebP; 85)]\n"
                  "       [--lossless (WebP)] [--background-colour #RRGGBB|transparent (default #000000)]\n"
                  "       [--no-lossy-label] [--burn-orientation] [--burn-scale] [--burn-source]\n"
                  "       [--series UID] [--geometry resample|acquired|refuse]\n"
                  "       (a .kbk INPUT renders by KeyImages, thesis §2.2.2, unless --no-keyimage; an .esw or\n"
                  "       .kbk INPUT is lossy: its frame carries an amber LOSSY label unless --no-lossy-label)\n");
    c.Positionals("an INPUT", 1, CommandSpec::kAny);
    WithRenderOptions(c, {"threads"})
        .Extensions("out", kImages)
        .Required("out", "--out FILE.png|.jpg|.jpeg|.webp|.exr")
        .Choices("format", {"jpeg", "png", "webp", "exr"})
        .Integers({"quality"})
        .Text({"background-colour"})
        .Switches({"lossless"});
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("tf auto",
                  "tf auto INPUT... --out tf.json [--labels labels.nrrd] [--histogram lh.png] [--clusters N]\n"
                  "       [--bandwidth-lh PERCENT] [--bins N] [--gradient-fraction F] [--frame T]\n"
                  "       [--three-step [--bandwidth-xyz MM]]   (spatial mean shift per LH cluster, §4.3.3)\n"
                  "                                               automatic transfer function (thesis ch. 4);\n"
                  "                                               render --tf tf.json uses it\n");
    c.Positionals("an INPUT", 1, CommandSpec::kAny)
        .Text(TfValuedOptions())
        .Switches(TfFlagOptions())
        .Integers({"clusters", "bins", "frame"})
        .Numbers({"bandwidth-lh", "bandwidth-xyz", "gradient-fraction"})
        .Extensions("out", {".json"})
        .Required("out", "--out tf.json")
        .Extensions("histogram", {".png"})
        .Extensions("labels", {".nrrd"});
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("vessels",
                  "vessels INPUT... --seed-range LO,HI --allowed LO,HI --out tree.json [--mesh vessels.obj]\n"
                  "       [--max-diff D] [--min-voxels N] [--connectivity 6|18|26] [--root X,Y,Z] [--frame T]\n"
                  "       [--crop x0,y0,z0,x1,y1,z1] [--closing R] [--region mask.nrrd]  (grow inside the box;\n"
                  "                             close gaps of R voxels; the region 1 and skeleton 2 as u8)\n"
                  "       [--control-spacing K] [--density S]   vessel tree (thesis §5.1): region growing,\n"
                  "                                               thinning, B-spline centrelines, radii (HU ranges)\n");
    c.Positionals("an INPUT", 1, CommandSpec::kAny)
        .Text(VesselValuedOptions())
        .Text({"out", "frame"})
        .Numbers({"max-diff", "min-voxels", "control-spacing", "density", "closing"})
        .Integers({"frame"})
        .Choices("connectivity", {"6", "18", "26"})
        .Required("seed-range", "--seed-range LO,HI")
        .Required("allowed", "--allowed LO,HI")
        .Extensions("out", {".json"})
        .Required("out", "--out tree.json")
        .Extensions("mesh", {".obj"})
        .Extensions("region", {".nrrd"});
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("flow",
                  "flow tree.json --q0 ML_PER_S --v0 ML --frames N --out DIR [--background INPUT]\n"
                  "       [--wash-steps S] [--trail-opacity A] [render view flags]\n"
                  "                                               contrast filling (§5.2) as particle trails\n"
                  "                                               over a MIP (§5.3): DIR/frame_NNNN.png, flow.json\n");
    c.Positionals("a tree.json (from vessels)", 1, 1);
    // The trails go over a MIP, and --out is a directory: no --mode, no image --out.
    WithRenderOptions(c, With({"threads", "mode", "out"}, kBurnIn))
        .Text(FlowValuedOptions())
        .Text({"out"})
        .Numbers({"q0", "v0", "trail-opacity"})
        .Integers({"frames", "wash-steps"})
        .Required("q0", "--q0 ML_PER_S")
        .Required("v0", "--v0 ML")
        .Required("frames", "--frames N")
        .Required("out", "--out DIR");
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("encode",
                  "encode --codec esw INPUT OUTPUT.esw [--codebook-bits 8..16] [--theta1 T] [--theta2 T]\n"
                  "       [--search fs|ntss|hexbs|os|ccs] [--measure vor|mse] [--gop N] [--refine N]\n"
                  "       [--entropy none|zstd] [--stages 1..3] [--compact] [--max-error E|auto|none]\n"
                  "       [--share-codebooks] [--no-motion] [--window 0..7]\n"
                  "                                               offline encode (thesis ch. 3 defaults; every\n"
                  "                                               voxel within 1/16 of the range unless --max-error)\n"
                  "encode --codec keyblock INPUT OUTPUT.kbk [--block XxYxZ] [--dthres D] [--branching F] [--gof N]\n"
                  "       [--max-keyblocks K]\n"
                  "                                               BIRCH KeyBlocks (thesis ch. 2)\n");
    c.Positionals("INPUT and OUTPUT", 2, 2)
        .Choices("codec", {"esw", "keyblock"})
        .Text(EswValuedOptionNames())
        .Switches(EswFlagOptionNames())
        .Text(KeyBlockValuedOptionNames());
    cl.Add(std::move(WithLoadOptions(c)));
  }
  {
    CommandSpec c("bench ingest", "bench ingest [--input PATH] --json             time and peak memory of loading\n");
    cl.Add(std::move(c.Positionals("no arguments", 0, 0).Text({"input"}).Switches({"json"})));
  }
  {
    CommandSpec c("bench codec",
                  "bench codec [--input PATH] --json [--suite all|faithful|sweeps|motion|peers|speckle]\n"
                  "       [--max-frames N] [--worst-cubes N] [ESW flags of encode]\n"
                  "                                               ESW and its peers: ratio, error (PSNR, p99,\n"
                  "                                               p99.9, max, 4^3 cubes over the bound), times\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"input"})
        .Switches({"json"})
        .Choices("suite", {"all", "faithful", "sweeps", "motion", "peers", "speckle"})
        .Text(CodecBenchValuedOptions())
        .Integers({"max-frames", "worst-cubes"})
        .Text(EswValuedOptionNames())
        .Switches(EswFlagOptionNames());
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("bench keyblock",
                  "bench keyblock [--input PATH] --json [--dthres 0.1,0.15,0.2] [--block XxYxZ] [--size N]\n"
                  "       [--azimuth DEG --elevation DEG] [--tf PRESET] [--reuse keyblock|neighbourhood] [--no-render]\n"
                  "       [--backend cpu|egl|osmesa] [--only NAME] [--trace]  (one shared series; per-frame times)\n"
                  "                                               KeyBlock savings, times, error, KeyImage speed-up\n"
                  "                                               (Tables 2.2-2.6)\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"input", "dthres", "block", "tf", "only"})
        .Switches({"json", "no-render", "trace"})
        .Integers({"size"})
        .Numbers({"azimuth", "elevation"})
        .Choices("reuse", {"keyblock", "neighbourhood"})
        .Choices("backend", kBackends);
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("bench tf",
                  "bench tf [--input PATH | --data DIR] [--clusters N] [--bandwidth-lh PERCENT] [tf auto flags] --json\n"
                  "                                               automatic TF stages on the chest CT and the CTA\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"input", "data"})
        .Switches({"json"})
        .Text(Without(TfValuedOptions(), {"labels", "histogram"}))
        .Switches(TfFlagOptions())
        .Integers({"clusters", "bins"})
        .Numbers({"bandwidth-lh", "bandwidth-xyz", "gradient-fraction"});
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("bench vessels",
                  "bench vessels [--data DIR] --json             vessel modelling (CTA, chest CT lung, a 256x256x120\n"
                  "                                               part) and flow frames at 512^2 (~400 segments)\n");
    cl.Add(std::move(c.Positionals("no arguments", 0, 0).Text({"data"}).Switches({"json"})));
  }
  {
    CommandSpec c("bench service",
                  "bench service [--input PATH] --json [--codecs original,esw,keyblock] [--sessions 1,4,8]\n"
                  "       [--modes moving,still] [--seconds 10] [--size WxH] [--formats jpeg,png,webp] [--fetches 5]\n"
                  "       [--synthetic mirror,motion [--synthetic-codecs esw]] [--cache-mb MB] [--backend cpu|egl|osmesa]\n"
                  "                                               a real server on loopback: cold first frame, 1..N\n"
                  "                                               sessions turning the view (fps, latency, stages,\n"
                  "                                               memory), bytes per image format, fetch+decode\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"input", "size"})
        .Text(ServiceBenchValuedOptions())
        .Numbers({"seconds"})
        .Integers({"cache-mb"})
        .Switches({"json", "still"})
        .Choices("codec", {"esw", "keyblock", "original"})
        .Choices("backend", kBackends);
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("bench render",
                  "bench render [--input PATH] --json [--backends cpu,egl,osmesa] [--sizes 256,512,1024]\n"
                  "       [--modes dvr,mip] [--frames 5] [--no-jitter] [render flags]  frame times, error against\n"
                  "       the CPU and against the CPU at a quarter step (--no-jitter: DVR rays start unjittered)\n");
    c.Positionals("no arguments", 0, 0);
    // --modes and --sizes replace --mode and --size; no image is written.
    WithRenderOptions(c, With({"threads", "mode", "size", "out"}, kBurnIn))
        .Text({"input", "backends", "sizes", "modes"})
        .Integers({"frames"})
        .Switches({"json"});  // --no-jitter comes with the render flags
    cl.Add(std::move(c));
  }
  {
    CommandSpec c("bench frame-codec",
                  "bench frame-codec [--input PATH] --json [--size 512] [--runs 15] [--frames chest,synthetic]\n"
                  "       encode ms (median), bytes and PSNR of JPEG, PNG and WebP settings on a CPU DVR frame\n"
                  "       of the chest CT and a synthetic one, beside the settings used before\n");
    c.Positionals("no arguments", 0, 0)
        .Text({"input", "frames"})
        .Integers({"size", "runs"})
        .Switches({"json"});
    cl.Add(std::move(c));
  }
  return cl;
}

}  // namespace

const CommandLine& ServerCommandLine() {
  static const CommandLine* cl = new CommandLine(Build());
  return *cl;
}

}  // namespace voxcast
