#!/usr/bin/env bash
# Bounded libFuzzer run over every fuzz target (tests/fuzz/): builds them with clang,
# ASan and UBSan (CMake preset `fuzz`, into build-fuzz/), then runs each for
# ${FUZZ_SECONDS:-60} seconds starting from its committed corpus. New inputs go to a scratch
# copy, not into the repository; a crash, a leak or a sanitizer report fails the run and
# leaves the reproducer in build-fuzz/fuzz-findings/.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${FUZZ_SECONDS:-60}"
./deploy/install-deps.sh
cmake --preset fuzz >/dev/null
# target:corpus directories (the unit-plan target starts from both codecs' corpora)
targets=(
  "voxcast_esw_fuzzer:esw"
  "voxcast_keyblock_fuzzer:keyblock"
  "voxcast_volume_fuzzer:volume"
  "voxcast_tf_fuzzer:tf"
  "voxcast_render_args_fuzzer:render_args"
  "voxcast_unit_plan_fuzzer:esw,keyblock"
  "voxcast_pacs_fuzzer:pacs"
  "voxcast_tokens_fuzzer:tokens"
  "voxcast_range_table_fuzzer:range_table"
  "voxcast_render_params_fuzzer:render_params"
  "voxcast_s3_xml_fuzzer:s3_xml"
  "voxcast_cluster_tf_fuzzer:cluster_tf"
  "voxcast_tree_json_fuzzer:tree_json"
)
names=()
for t in "${targets[@]}"; do names+=("${t%%:*}"); done
cmake --build build-fuzz --target "${names[@]}"
findings=build-fuzz/fuzz-findings
mkdir -p "$findings"
status=0
for t in "${targets[@]}"; do
  name="${t%%:*}"
  scratch="$(mktemp -d)"
  IFS=, read -ra corpora <<<"${t#*:}"
  for c in "${corpora[@]}"; do cp -r "tests/fuzz/corpus/$c/." "$scratch/"; done
  echo "== $name: ${seconds}s from ${#corpora[@]} corpus folder(s), $(ls "$scratch" | wc -l) inputs"
  if ! "build-fuzz/$name" "$scratch" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=4096 \
       -artifact_prefix="$findings/${name}-" -print_final_stats=1 2>"build-fuzz/$name.log"; then
    echo "fuzz: $name FAILED (log: build-fuzz/$name.log, reproducer in $findings)" >&2
    tail -30 "build-fuzz/$name.log" >&2
    status=1
  else
    grep -E "stat::number_of_executed_units|stat::new_units_added" "build-fuzz/$name.log" | tr '\n' ' '
    echo
  fi
  rm -rf "$scratch"
done
exit $status
