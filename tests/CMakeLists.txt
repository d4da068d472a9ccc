include(GoogleTest)

# Test helpers: locating ../shared/data, writing synthetic DICOM series.
add_library(voxcast_testing testing/test_data.cc testing/dicom_writer.cc testing/fake_s3.cc testing/server_process.cc)
target_include_directories(voxcast_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(voxcast_testing PUBLIC
  VOXCAST_SOURCE_DIR="${PROJECT_SOURCE_DIR}" VOXCAST_BINARY_DIR="${PROJECT_BINARY_DIR}")
target_link_libraries(voxcast_testing PUBLIC voxcast_volume GTest::gtest
  PRIVATE nlohmann_json::nlohmann_json DCMTK::dcmdata DCMTK::dcmjpeg DCMTK::dcmjpls DCMTK::oflog DCMTK::ofstd PkgConfig::OPENJP2)

# One GoogleTest binary per library.
add_executable(voxcast_volume_test
  unit/study_test.cc
  unit/nrrd_test.cc
  unit/nifti_test.cc
  unit/metaimage_test.cc
  unit/numpy_test.cc
  unit/dicom_test.cc
  unit/shared_data_test.cc)
target_link_libraries(voxcast_volume_test PRIVATE voxcast_volume voxcast_testing voxcast_nifticlib PkgConfig::LIBZIP
  ZLIB::ZLIB GTest::gtest_main)
gtest_discover_tests(voxcast_volume_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_metrics_test unit/metrics_test.cc)
target_link_libraries(voxcast_metrics_test PRIVATE voxcast_metrics voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_metrics_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_tf_polygons_test unit/lh_polygons_test.cc)
target_link_libraries(voxcast_tf_polygons_test PRIVATE voxcast_tf_polygons GTest::gtest_main)
gtest_discover_tests(voxcast_tf_polygons_test DISCOVERY_TIMEOUT 60)

# Vascular reconstruction (thesis §5.1).
add_executable(voxcast_vessel_test unit/region_growing_test.cc unit/thinning_test.cc unit/vessel_tree_test.cc unit/vessel_pipeline_test.cc)
target_link_libraries(voxcast_vessel_test PRIVATE voxcast_vessel GTest::gtest_main)
gtest_discover_tests(voxcast_vessel_test DISCOVERY_TIMEOUT 60)

# Contrast flow in vessel trees (thesis §5.2).
add_executable(voxcast_flow_test unit/flow_test.cc)
target_link_libraries(voxcast_flow_test PRIVATE voxcast_flow GTest::gtest_main)
gtest_discover_tests(voxcast_flow_test DISCOVERY_TIMEOUT 60)

# Automatic transfer functions (thesis ch. 4): LH, mean shift, hierarchy, visual parameters.
add_executable(voxcast_auto_tf_test unit/auto_tf_test.cc)
target_link_libraries(voxcast_auto_tf_test PRIVATE voxcast_tf_auto GTest::gtest_main)
gtest_discover_tests(voxcast_auto_tf_test DISCOVERY_TIMEOUT 60)
add_executable(voxcast_tf_cli_test unit/tf_cli_test.cc)
target_link_libraries(voxcast_tf_cli_test PRIVATE voxcast_tf_cli voxcast_cli voxcast_render voxcast_testing nlohmann_json::nlohmann_json GTest::gtest_main)
gtest_discover_tests(voxcast_tf_cli_test DISCOVERY_TIMEOUT 60)

# Integration: the real binaries, the real server on 127.0.0.1.
add_executable(voxcast_cli_parser_test unit/cli_parser_test.cc)
target_link_libraries(voxcast_cli_parser_test PRIVATE voxcast_cli GTest::gtest_main)
gtest_discover_tests(voxcast_cli_parser_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_cli_test integration/cli_test.cc)
target_link_libraries(voxcast_cli_test PRIVATE voxcast_testing voxcast_render nlohmann_json::nlohmann_json ZLIB::ZLIB GTest::gtest_main)
add_dependencies(voxcast_cli_test voxcast voxcast-server)
gtest_discover_tests(voxcast_cli_test DISCOVERY_TIMEOUT 60)

# Fuzzing (tests/fuzz): one target per decoding API. The corpus replay runs in every test
# run; libFuzzer builds need clang: cmake --preset fuzz.
function(voxcast_fuzz_target name source library corpus)
  add_library(${name}_body OBJECT ${source})
  target_link_libraries(${name}_body PUBLIC ${library})
  add_executable(${name}_replay fuzz/replay_main.cc)
  target_link_libraries(${name}_replay PRIVATE ${name}_body ${library})
  add_test(NAME ${name}_corpus_replay COMMAND ${name}_replay ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/${corpus})
  if(VOXCAST_BUILD_FUZZERS)
    add_executable(${name}_fuzzer ${source})
    target_compile_options(${name}_fuzzer PRIVATE -fsanitize=fuzzer)
    target_link_options(${name}_fuzzer PRIVATE -fsanitize=fuzzer)
    target_link_libraries(${name}_fuzzer PRIVATE ${library})
  endif()
endfunction()
voxcast_fuzz_target(voxcast_volume fuzz/volume_fuzzer.cc voxcast_volume volume)
voxcast_fuzz_target(voxcast_tf fuzz/tf_fuzzer.cc voxcast_tf tf)
add_executable(make_volume_seeds fuzz/make_volume_seeds.cc)
target_link_libraries(make_volume_seeds PRIVATE voxcast_testing voxcast_volume ZLIB::ZLIB)
voxcast_fuzz_target(voxcast_esw fuzz/esw_fuzzer.cc voxcast_esw_decoder esw)
add_executable(make_esw_seeds fuzz/make_esw_seeds.cc)
target_link_libraries(make_esw_seeds PRIVATE voxcast_esw_encoder)
voxcast_fuzz_target(voxcast_keyblock fuzz/keyblock_fuzzer.cc voxcast_keyblock_decoder keyblock)
add_executable(make_keyblock_seeds fuzz/make_keyblock_seeds.cc)
target_link_libraries(make_keyblock_seeds PRIVATE voxcast_keyblock_encoder)
# Render request validation (the flags the CLI and the RenderService share) and the fetch
# path's unit planners over sparse copies (seeded from both codecs' corpora).
voxcast_fuzz_target(voxcast_render_args fuzz/render_args_fuzzer.cc "voxcast_api;voxcast_cli" render_args)
voxcast_fuzz_target(voxcast_unit_plan fuzz/unit_plan_fuzzer.cc "voxcast_esw_decoder;voxcast_keyblock_decoder" esw)
voxcast_fuzz_target(voxcast_pacs fuzz/pacs_fuzzer.cc voxcast_pacs pacs)
voxcast_fuzz_target(voxcast_tokens fuzz/tokens_fuzzer.cc voxcast_auth tokens)
voxcast_fuzz_target(voxcast_range_table fuzz/range_table_fuzzer.cc voxcast_render_service range_table)
voxcast_fuzz_target(voxcast_render_params fuzz/render_params_fuzzer.cc voxcast_api render_params)
voxcast_fuzz_target(voxcast_s3_xml fuzz/s3_xml_fuzzer.cc voxcast_objects s3_xml)
voxcast_fuzz_target(voxcast_cluster_tf fuzz/cluster_tf_fuzzer.cc voxcast_tf_cli cluster_tf)
voxcast_fuzz_target(voxcast_tree_json fuzz/tree_json_fuzzer.cc voxcast_vessel_cli tree_json)
add_test(NAME voxcast_unit_plan_keyblock_corpus_replay
  COMMAND voxcast_unit_plan_replay ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/keyblock)

add_executable(voxcast_render_test unit/render_test.cc unit/render_skip_test.cc unit/render_jitter_test.cc)
target_link_libraries(voxcast_render_test PRIVATE voxcast_render voxcast_metrics voxcast_testing GTest::gtest_main)
add_dependencies(voxcast_render_test voxcast_gl_egl voxcast_gl_osmesa)
gtest_discover_tests(voxcast_render_test DISCOVERY_TIMEOUT 60)

# Framing (fit of the visible part, the box fit) and named views on phantoms with known answers.
add_executable(voxcast_view_framing_test unit/view_framing_test.cc)
target_link_libraries(voxcast_view_framing_test PRIVATE voxcast_render voxcast_api GTest::gtest_main)
gtest_discover_tests(voxcast_view_framing_test DISCOVERY_TIMEOUT 60)
# Orientation and scale of frames (issue 20 item 4) and what is burned into them: direction
# letters, the named views' edges on straight, flipped and oblique acquisitions, mm per pixel,
# the LOSSY label, edge letters and scale bar (FreeType).
add_executable(voxcast_annotation_test unit/annotation_test.cc)
target_link_libraries(voxcast_annotation_test PRIVATE voxcast_overlay voxcast_api voxcast_render voxcast_testing
  GTest::gtest_main)
gtest_discover_tests(voxcast_annotation_test DISCOVERY_TIMEOUT 60)
# Frame codecs: straight alpha, backgrounds, JPEG/PNG/WebP decoded by their own libraries.
add_executable(voxcast_image_codec_test unit/image_codec_test.cc)
target_link_libraries(voxcast_image_codec_test PRIVATE voxcast_render voxcast_metrics GTest::gtest_main)
gtest_discover_tests(voxcast_image_codec_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_keyimage_gl_test unit/keyimage_gl_test.cc)
target_link_libraries(voxcast_keyimage_gl_test PRIVATE voxcast_render voxcast_testing GTest::gtest_main)
add_dependencies(voxcast_keyimage_gl_test voxcast_gl_egl voxcast_gl_osmesa)
gtest_discover_tests(voxcast_keyimage_gl_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_esw_test unit/esw_test.cc)
target_link_libraries(voxcast_esw_test PRIVATE voxcast_esw_encoder voxcast_metrics GTest::gtest_main)
gtest_discover_tests(voxcast_esw_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_esw_motion_test unit/esw_motion_test.cc)
target_link_libraries(voxcast_esw_motion_test PRIVATE voxcast_esw_encoder GTest::gtest_main)
gtest_discover_tests(voxcast_esw_motion_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_codec_peers_test unit/codec_peers_test.cc)
target_link_libraries(voxcast_codec_peers_test PRIVATE voxcast_codec_peers voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_codec_peers_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_esw_format_test unit/esw_format_test.cc)
target_link_libraries(voxcast_esw_format_test PRIVATE voxcast_esw_encoder voxcast_metrics voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_esw_format_test DISCOVERY_TIMEOUT 60)

# Golden files of both container formats (tests/golden/): the encoders still write them byte
# for byte, and they still decode and plan.
add_executable(voxcast_container_golden_test unit/container_golden_test.cc)
target_link_libraries(voxcast_container_golden_test PRIVATE voxcast_esw_encoder voxcast_keyblock_encoder voxcast_testing
  GTest::gtest_main)
gtest_discover_tests(voxcast_container_golden_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_keyimage_test unit/keyimage_test.cc)
target_link_libraries(voxcast_keyimage_test PRIVATE voxcast_keyimage voxcast_keyblock_encoder GTest::gtest_main)
gtest_discover_tests(voxcast_keyimage_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_keyblock_test unit/keyblock_test.cc)
target_link_libraries(voxcast_keyblock_test PRIVATE voxcast_keyblock_encoder GTest::gtest_main)
gtest_discover_tests(voxcast_keyblock_test DISCOVERY_TIMEOUT 60)

# The service (issue 6): store and StudyService/JobService; BlockService and local decode;
# brick cache and RenderService. Servers in these tests listen on 127.0.0.1 only.
add_executable(voxcast_store_test unit/study_store_test.cc unit/study_store_pg_test.cc unit/study_service_test.cc
  unit/ingest_confinement_test.cc unit/serve_config_test.cc)
target_link_libraries(voxcast_store_test PRIVATE voxcast_brick_ranges voxcast_study_service voxcast_store voxcast_codec_cli
  voxcast_esw_encoder voxcast_keyblock_encoder voxcast_metrics voxcast_serve_config voxcast_testing SQLite::SQLite3 PkgConfig::LIBPQ
  DCMTK::dcmdata DCMTK::oflog DCMTK::ofstd gRPC::grpc++ GTest::gtest_main)
gtest_discover_tests(voxcast_store_test DISCOVERY_TIMEOUT 60)

# deploy/k8s without a cluster: manifests parse, the S3 overlay's patches apply to the base.
add_test(NAME deploy_k8s_manifests COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tools/check_k8s.py ${PROJECT_SOURCE_DIR})
# The Docker image's runtime stage installs run-time packages only, and they cover every
# library the built binaries link (no Docker engine needed).
add_test(NAME deploy_runtime_packages COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tools/check_runtime_packages.py
  ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR})

# The storage interface: files and an S3-compatible store (the S3 test double, fake_s3.py).
add_executable(voxcast_object_store_test unit/object_store_test.cc)
target_link_libraries(voxcast_object_store_test PRIVATE voxcast_store voxcast_objects voxcast_esw_encoder voxcast_esw_decoder
  voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_object_store_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_block_service_test unit/block_service_test.cc unit/unit_plan_test.cc)
target_link_libraries(voxcast_block_service_test PRIVATE voxcast_block_service voxcast_client voxcast_store
  voxcast_esw_encoder voxcast_keyblock_encoder voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_block_service_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_render_service_test unit/brick_cache_test.cc unit/render_service_test.cc
  unit/render_scheduler_test.cc)
target_link_libraries(voxcast_render_service_test PRIVATE voxcast_render_service voxcast_client voxcast_store
  voxcast_esw_encoder voxcast_keyblock_encoder voxcast_metrics voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_render_service_test DISCOVERY_TIMEOUT 60)

# Byte-flip and truncation sweeps over real encoded files (issue 7).
add_executable(voxcast_corruption_test unit/corruption_sweep_test.cc)
target_link_libraries(voxcast_corruption_test PRIVATE voxcast_esw_encoder voxcast_keyblock_encoder voxcast_volume
  voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_corruption_test DISCOVERY_TIMEOUT 60)

add_executable(voxcast_observability_test unit/observability_test.cc)
target_link_libraries(voxcast_observability_test PRIVATE voxcast_observability voxcast_service voxcast_client
  voxcast_testing nlohmann_json::nlohmann_json GTest::gtest_main)
gtest_discover_tests(voxcast_observability_test DISCOVERY_TIMEOUT 60)

# Access control, audit and TLS (issue 7): every RPC of every service with and without tokens.
add_executable(voxcast_auth_test unit/auth_test.cc)
target_link_libraries(voxcast_auth_test PRIVATE voxcast_auth voxcast_service voxcast_study_service voxcast_block_service
  voxcast_render_service voxcast_client voxcast_store voxcast_esw_encoder voxcast_testing nlohmann_json::nlohmann_json
  gRPC::grpc++ GTest::gtest_main)
gtest_discover_tests(voxcast_auth_test DISCOVERY_TIMEOUT 60)

# PACS ingest (issue 7): multipart, QIDO and URL parsing; then a real Orthanc in a network
# namespace of the test's own, over DICOMweb and DIMSE C-GET (skipped without Orthanc or root).
add_executable(voxcast_pacs_test unit/pacs_test.cc)
target_link_libraries(voxcast_pacs_test PRIVATE voxcast_pacs GTest::gtest_main)
gtest_discover_tests(voxcast_pacs_test DISCOVERY_TIMEOUT 60)
add_executable(voxcast_pacs_integration_test integration/pacs_test.cc)
target_link_libraries(voxcast_pacs_integration_test PRIVATE voxcast_testing voxcast_volume CURL::libcurl
  nlohmann_json::nlohmann_json GTest::gtest_main)
add_dependencies(voxcast_pacs_integration_test voxcast voxcast-server)
gtest_discover_tests(voxcast_pacs_integration_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 360)

# Vessels and contrast flow commands, trails on every backend (thesis ch. 5).
add_executable(voxcast_vessel_cli_test unit/vessel_cli_test.cc)
target_link_libraries(voxcast_vessel_cli_test PRIVATE voxcast_vessel_cli voxcast_render voxcast_testing
  nlohmann_json::nlohmann_json GTest::gtest_main)
gtest_discover_tests(voxcast_vessel_cli_test DISCOVERY_TIMEOUT 60)

# Numerical stability under hostile values (issue 17 item 7): the findings of a stress run,
# one test each, on small seeded volumes.
add_executable(voxcast_hostile_values_test unit/hostile_values_test.cc)
target_link_libraries(voxcast_hostile_values_test PRIVATE voxcast_volume voxcast_metrics voxcast_render voxcast_tf_auto
  voxcast_esw_encoder voxcast_keyblock_encoder voxcast_codec_cli voxcast_render_service voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_hostile_values_test DISCOVERY_TIMEOUT 60)

# The server under load (16 sessions for 30 s) and under faults placed with strace (SIGKILL
# at three points of an encode and of an upload, ENOSPC at the catalog commit). Alone, so the
# sessions' figures are not another test's.
add_executable(voxcast_load_fault_test integration/load_fault_test.cc)
target_link_libraries(voxcast_load_fault_test PRIVATE voxcast_service_load voxcast_client voxcast_testing voxcast_volume
  nlohmann_json::nlohmann_json GTest::gtest_main)
add_dependencies(voxcast_load_fault_test voxcast voxcast-server)
gtest_discover_tests(voxcast_load_fault_test DISCOVERY_TIMEOUT 60 PROPERTIES RUN_SERIAL TRUE)

# Typed requests (issue 18 item 1): proto -> struct -> proto over every field, the defaults of
# zeros, and the one validation every front end calls.
add_executable(voxcast_requests_test unit/requests_test.cc)
target_link_libraries(voxcast_requests_test PRIVATE voxcast_api voxcast_testing GTest::gtest_main)
gtest_discover_tests(voxcast_requests_test DISCOVERY_TIMEOUT 60)

# The include graph follows the layers of docs/architecture.md (issue 18): no codec includes
# the other, the store and the cache know no codec or renderer, the engine no transport.
add_test(NAME architecture_layers COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tools/check_layers.py ${PROJECT_SOURCE_DIR})

add_executable(voxcast_mpr_test unit/mpr_test.cc)
target_link_libraries(voxcast_mpr_test PRIVATE voxcast_mpr GTest::gtest_main)
gtest_discover_tests(voxcast_mpr_test DISCOVERY_TIMEOUT 60)
