#!/usr/bin/env bash
# The main job: build, start the voxcast server on 127.0.0.1 with the embedded default store
# (a directory with its SQLite catalog), and drive it through the thin client:
#   ingest a real sample study (the chest CT in ../shared/data, or the study given as $1),
#   encode it on the server with ESW (thesis ch. 3) and, for a 4-D study, KeyBlock (ch. 2),
#   render frames through the client into out/ (DVR and MIP, PNG, JPEG and EXR),
#   read slices (axial, coronal from fetched units decoded here, an oblique MIP slab) and
#   measure on one,
#   fetch one frame's compressed units and decode them here, checked bit for bit against
#   the server-side decode,
#   play the 4-D MR series through a render session (frames per second, latency, bytes),
#   model the CTA's vessel tree on the server and fill it with contrast in a flow session,
# then stop the server. Every step prints JSON lines.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/build.sh
input="${1:-../shared/data/ct_chest_lidc0314/dicom}"
series4d="../shared/data/mr_fmri4d_ge_epi/dicom"
if [ ! -e "$input" ]; then
  echo "main-job: sample study $input not found (pass a DICOM folder, NIfTI, NRRD or MetaImage path)" >&2
  exit 1
fi
work="$(mktemp -d)"
trap 'kill "${server_pid:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
mkdir -p out

echo "== server on 127.0.0.1 (store: $work/store)"
# The server may read the inputs' folders only (--ingest-root); clients elsewhere upload.
roots=(--ingest-root "$(dirname "$input")")
if [ -d ../shared/data ]; then roots+=(--ingest-root ../shared/data); fi
./build/voxcast-server serve --listen 127.0.0.1:0 --store "$work/store" "${roots[@]}" \
  >"$work/serve.log" 2>"$work/serve.err" &
server_pid=$!
for _ in $(seq 200); do grep -q '"port"' "$work/serve.log" 2>/dev/null && break; sleep 0.1; done
port=$(sed -n 's/.*"port":\([0-9]*\).*/\1/p' "$work/serve.log")
if [ -z "$port" ]; then
  echo "main-job: the server did not start:" >&2
  cat "$work/serve.err" >&2
  exit 1
fi
vc() { ./build/voxcast --server "127.0.0.1:$port" "$@"; }
vc server-info
id_of() { sed -n 's/.*"study_id":"\([0-9a-z-]*\)".*/\1/p' | head -1; }
# Copies stdin to stderr (shown) and stdout (parsed). Not `tee /dev/stderr`: where stderr is
# a file, reopening it writes from its start over what is already there.
show() { local line; while IFS= read -r line; do printf '%s\n' "$line" >&2; printf '%s\n' "$line"; done; }

echo "== ingest $input"
study=$(vc ingest "$input" | show | id_of)

echo "== encode it on the server with ESW (thesis ch. 3 defaults)"
vc encode "$study" --codec esw

echo "== render through the client (DVR ct-bone PNG, MIP JPEG, DVR EXR) from the ESW encoding"
vc render "$study" --codec esw --tf ct-bone --azimuth 30 --elevation 15 --zoom 1.7 --out out/main_dvr.png
vc render "$study" --codec esw --mode mip --azimuth 30 --elevation 15 --zoom 1.7 --out out/main_mip.jpg
vc render "$study" --codec esw --tf ct-bone --azimuth 120 --elevation 10 --zoom 1.7 --size 256x256 --out out/main_dvr.exr

echo "== read it as slices: axial (lung window) from the original, coronal from the ESW units fetched and decoded here, a 10 mm oblique MIP slab"
vc slice "$study" --codec original --plane axial --index 64 --preset lung --out out/main_axial_lung.png
vc slice "$study" --plane coronal --index 256 --preset mediastinum --out out/main_coronal.png
vc slice "$study" --codec esw --on-server --normal 0.3,0.2,1 --up 0,-1,0 --slab 10 --mode mip --preset lung --out out/main_oblique_mip.png
vc measure "$study" --codec original --plane axial --index 64 --pixels 256,256,300,256

echo "== fetch frame 0 as compressed units, decode it here, and compare with the server's decode"
vc fetch "$study" --codec esw --frame 0 --region 128,128,32,384,384,96 --out "$work/fetched.nrrd"
esw_file=$(ls "$work/store/studies/$study"/esw-*.esw)  # each encode is a file of its own name
./build/voxcast decode "$esw_file" "$work/server.nrrd" --frame 0 --region 128,128,32,384,384,96 >/dev/null
cmp "$work/fetched.nrrd" "$work/server.nrrd"
echo '{"kind":"main-job","step":"fetch","bit_identical_to_server_decode":true}'

if [ -e "$series4d" ]; then
  echo "== the 4-D MR series: ingest, KeyBlock and ESW encodes, playback through a render session"
  series=$(vc ingest "$series4d" | id_of)
  vc encode "$series" --codec keyblock --block 8x8x4 --dthres 0.15
  vc encode "$series" --codec esw
  vc play "$series" --codec keyblock --size 384x384 --quiet --out-dir out/main_play_keyblock
  vc play "$series" --codec esw --size 384x384 --quiet
  vc fetch "$series" --codec esw --frame 7 --out "$work/series_f7.nrrd"
fi

cta="../shared/data/cta_aorta_stent/stent.nhdr"
if [ -e "$cta" ]; then
  echo "== the CTA: a vessel tree modelled on the server (thesis ch. 5), then a contrast-flow session"
  angio=$(vc ingest "$cta" | id_of)
  tree=$(vc vessels "$angio" --seed-range 375,700 --allowed 300,700 --max-diff 130 --min-voxels 500 \
           --root 65,96,255 --out out/main_vessels.json | show | sed -n 's/.*"tree_id":"\([0-9a-f]*\)".*/\1/p')
  vc flow "$angio" --tree "$tree" --q0 5 --v0 100 --frames 16 --size 192x384 --quiet --out-dir out/main_flow
fi

echo "== the store"
vc studies
kill "$server_pid"; wait "$server_pid" || true
server_pid=
echo "main-job: done (images in out/)"
