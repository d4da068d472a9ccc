#!/usr/bin/env bash
# The main job. For now: build, ingest a real sample study (the chest CT in ../shared/data,
# or a study given as $1), print its summary, write it as NRRD, read that back with the
# client's `voxcast info`, encode it into the store's ESW format and measure the error,
# decode its first frame locally, render it (DVR and MIP into out/, from the ESW
# file), and ask a freshly started server on 127.0.0.1 for its version.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/build.sh
input="${1:-../shared/data/ct_chest_lidc0314/dicom}"
if [ ! -e "$input" ]; then
  echo "main-job: sample study $input not found (pass a DICOM folder, NIfTI, NRRD or MetaImage path)" >&2
  exit 1
fi
out="$(mktemp -d)"
trap 'kill "${server_pid:-}" 2>/dev/null || true; rm -rf "$out"' EXIT

echo "== ingest $input"
/usr/bin/time -f '{"kind":"main-job","step":"ingest","wall_s":%e,"peak_rss_kb":%M}' \
  ./build/voxcast-server ingest "$input" --out "$out/study.nrrd"
echo "== voxcast info on the ingested study"
./build/voxcast info "$out/study.nrrd"

echo "== encode it with ESW (thesis ch. 3 defaults), its error, and a local decode of frame 0"
./build/voxcast-server encode --codec esw "$out/study.nrrd" "$out/study.esw"
./build/voxcast compare "$out/study.nrrd" "$out/study.esw"
./build/voxcast decode "$out/study.esw" "$out/frame0.nrrd" --frame 0

echo "== render it from the ESW file (DVR ct-bone and MIP, backend chosen EGL -> OSMesa -> CPU)"
mkdir -p out
./build/voxcast-server render "$out/study.esw" --tf ct-bone --azimuth 30 --elevation 15 --zoom 1.7 --out out/main_dvr.png
./build/voxcast-server render "$out/study.esw" --mode mip --azimuth 30 --elevation 15 --zoom 1.7 --out out/main_mip.png
echo "== server on 127.0.0.1"
./build/voxcast-server serve --listen 127.0.0.1:0 --store "$out/store" >"$out/serve.log" &
server_pid=$!
for _ in $(seq 100); do grep -q '"port"' "$out/serve.log" 2>/dev/null && break; sleep 0.1; done
port=$(sed -n 's/.*"port":\([0-9]*\).*/\1/p' "$out/serve.log")
./build/voxcast --server "127.0.0.1:$port" server-info
kill "$server_pid"; wait "$server_pid" || true
echo "main-job: done"
