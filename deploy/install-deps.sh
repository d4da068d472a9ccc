#!/usr/bin/env bash
# Installs the Debian 12 packages voxcast builds and tests with. Idempotent: a second run
# with everything present does no network work.
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake ninja-build pkg-config git time
  # RPC
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler libabsl-dev libssl-dev
  # medical formats and images
  libdcmtk-dev dcmtk libnifti2-dev libniftiio-dev libopenexr-dev libpng-dev libjpeg62-turbo-dev zlib1g-dev
  libwebp-dev  # WebP frames (server/render/image_io.h)
  libfreetype-dev fonts-dejavu-core  # text burned into frames (server/render/overlay.h): FreeType, DejaVu Sans Bold
  # lossless entropy and peers measured in benchmarks
  libzstd-dev libcharls-dev libopenjp2-7-dev libzfp-dev
  # headless rendering
  libegl-dev libgl-dev libgles-dev libosmesa6-dev libegl-mesa0 libgl1-mesa-dri
  # misc
  nlohmann-json3-dev libsqlite3-dev libzip-dev
  # observability
  prometheus-cpp-dev
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev curl openssl
  # fuzzing (deploy/fuzz.sh: libFuzzer with ASan/UBSan)
  clang
  # PACS ingest: libcurl for DICOMweb; Orthanc and its DICOMweb plugin for the integration test
  libcurl4-openssl-dev orthanc orthanc-dicomweb
  libxml2-dev  # the S3 object store: its XML listings and errors
  python3-yaml  # tools/check_k8s.py (the deploy/k8s manifests, in the tests)
  strace  # fault injection in the tests (SIGKILL and ENOSPC at chosen system calls)
  libpq-dev postgresql  # the study catalog in PostgreSQL (libpq); the server binaries for its tests
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
  echo "install-deps: missing packages (${missing[*]}); run as root" >&2
  exit 1
fi
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
