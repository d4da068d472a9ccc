# Access control (bearer tokens, per-study globs) and the audit log of every service
# (service/auth.h). libcrypto (libssl-dev) for SHA-256 and constant-time comparison.
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
add_library(voxcast_auth service/auth.cc)
target_link_libraries(voxcast_auth PUBLIC voxcast_base gRPC::grpc++ absl::function_ref absl::str_format
  PRIVATE OpenSSL::Crypto nlohmann_json::nlohmann_json)

add_library(voxcast_service service/server_info_service.cc)
target_link_libraries(voxcast_service PUBLIC voxcast_proto voxcast_base voxcast_auth)

# Encoder flags as `voxcast-server encode` and encode jobs parse them (one validator).
add_library(voxcast_codec_cli codec/esw_cli.cc codec/keyblock_cli.cc)
target_link_libraries(voxcast_codec_cli PUBLIC voxcast_esw_encoder voxcast_keyblock_encoder voxcast_base)

# The storage interface (store/object_store.h): files on a volume, or an S3-compatible object
# store over libcurl (SigV4 signing) with libxml2 for its listings.
add_library(voxcast_objects store/file_object_store.cc store/s3_object_store.cc store/s3_xml.cc store/random_id.cc)
target_link_libraries(voxcast_objects PUBLIC voxcast_container absl::status absl::statusor absl::strings
  PRIVATE CURL::libcurl LibXml2::LibXml2 OpenSSL::Crypto absl::time Threads::Threads)

# The study store: objects per study and their catalog (store/study_store.h): SQLite by
# default, PostgreSQL (libpq) for replicas on several machines (store/catalog.h); libcrypto for
# the voxels' content hash (a re-ingest of a stored series is found by it).
add_library(voxcast_store store/study_store.cc store/sqlite_catalog.cc store/postgres_catalog.cc)
target_link_libraries(voxcast_store PUBLIC voxcast_volume voxcast_objects PRIVATE SQLite::SQLite3 PkgConfig::LIBPQ OpenSSL::Crypto
  nlohmann_json::nlohmann_json Threads::Threads)

# StudyService and JobService: ingest, list, get, delete; batch encode jobs.
add_library(voxcast_encode_jobs engine/encode_jobs.cc)
target_link_libraries(voxcast_encode_jobs PUBLIC voxcast_api voxcast_store
  PRIVATE voxcast_esw_decoder voxcast_keyblock_decoder voxcast_metrics voxcast_brick_ranges Threads::Threads)

# Ingest (path, upload, PACS) and the studies' thumbnails, PNG through the renderers' image files.
add_library(voxcast_ingest engine/ingest.cc engine/thumbnail.cc)
target_link_libraries(voxcast_ingest PUBLIC voxcast_store voxcast_volume PRIVATE voxcast_pacs voxcast_render Threads::Threads)

add_library(voxcast_study_service service/study_service.cc service/job_service.cc)
target_link_libraries(voxcast_study_service PUBLIC voxcast_proto voxcast_store voxcast_auth voxcast_api voxcast_encode_jobs
  voxcast_ingest PRIVATE voxcast_metrics Threads::Threads)

# Ingest from a PACS (server/pacs/pacs.h): DICOMweb over libcurl, DIMSE C-FIND/C-GET over
# DCMTK's dcmnet; the retrieved files go through the DICOM loader.
add_library(voxcast_pacs pacs/pacs.cc pacs/pacs_types.cc pacs/multipart.cc pacs/qido.cc pacs/dicomweb_client.cc
  pacs/dimse_client.cc)
target_link_libraries(voxcast_pacs PUBLIC voxcast_volume voxcast_base absl::status absl::statusor absl::strings absl::str_format
  PRIVATE CURL::libcurl DCMTK::dcmnet DCMTK::dcmdata DCMTK::oflog DCMTK::ofstd nlohmann_json::nlohmann_json)

# BlockService: an encoding's units byte for byte, for clients that decode locally.
add_library(voxcast_unit_fetch engine/unit_fetch.cc)
target_link_libraries(voxcast_unit_fetch PUBLIC voxcast_api voxcast_store voxcast_esw_decoder voxcast_keyblock_decoder)

add_library(voxcast_block_service service/block_service.cc)
target_link_libraries(voxcast_block_service PUBLIC voxcast_proto voxcast_store voxcast_auth voxcast_unit_fetch)

# Renderers: the interface, the CPU reference, image files. No GL here; the GL backends live
# in their own libraries (one per GL provider). Bricks (common/volume/bricks.h) come from
# voxcast_volume, below both the renderers and the brick cache.
add_library(voxcast_render
  render/render_backend.cc
  render/view.cc
  render/trails.cc
  render/cpu_raycaster.cc
  render/keyimage_ops.cc
  render/keyimage_cpu.cc
  render/image_io.cc
  render/render_cli.cc
  render/gl_backend_loader.cc)
target_link_libraries(voxcast_render PUBLIC voxcast_tf voxcast_volume
  PRIVATE PNG::PNG JPEG::JPEG PkgConfig::WEBP ZLIB::ZLIB OpenEXR::OpenEXR Threads::Threads ${CMAKE_DL_LIBS})

# Annotations burned into frames (orientation letters, scale bar, source label) through
# FreeType; apart from voxcast_render so the GL plugins link no font code.
add_library(voxcast_overlay render/overlay.cc)
target_link_libraries(voxcast_overlay PUBLIC voxcast_render voxcast_mpr PRIVATE Freetype::Freetype)

# KeyImage rendering of KeyBlock files (thesis §2.2.2) over any backend with KeyImageOps.
add_library(voxcast_keyimage render/keyimage.cc)
target_link_libraries(voxcast_keyimage PUBLIC voxcast_render voxcast_keyblock_decoder PRIVATE Threads::Threads)

# The codecs the codec benchmark measures ESW against (JPEG 2000, JPEG-LS, zfp, zstd).
# Only the benchmark links this.
add_library(voxcast_codec_peers STATIC bench/codec_peers.cc)
target_link_libraries(voxcast_codec_peers PUBLIC voxcast_volume nlohmann_json::nlohmann_json
  PRIVATE PkgConfig::OPENJP2 charls zfp::zfp PkgConfig::ZSTD)

# Prometheus metrics (an interceptor on every RPC, scrape-time collectors) and structured logs.
add_library(voxcast_observability service/observability.cc)
target_link_libraries(voxcast_observability PUBLIC voxcast_base prometheus-cpp::core prometheus-cpp::pull gRPC::grpc++
  PRIVATE nlohmann_json::nlohmann_json)

# Brick range tables of encodings (derived/): written by encode jobs, read by the render path.
add_library(voxcast_brick_ranges cache/brick_ranges.cc)
target_link_libraries(voxcast_brick_ranges PUBLIC voxcast_volume voxcast_store PRIVATE voxcast_container)

# The decoded-brick cache and RenderService (one-shot frames and streamed sessions).
# Typed requests and results: the one conversion between each request's proto and its
# struct, the one validation of each, and the render flags of both command lines.
add_library(voxcast_api api/requests.cc api/results.cc api/render_flags.cc api/source_facts.cc)
target_link_libraries(voxcast_api PUBLIC voxcast_proto voxcast_store voxcast_render voxcast_tf_auto voxcast_vessel voxcast_mpr
  voxcast_esw_encoder voxcast_keyblock_encoder PRIVATE voxcast_codec_cli)

# The engine every front end calls: opened encodings, the brick cache, render workers and
# their scheduler, render sessions, transfer-function designs and vessel trees.
add_library(voxcast_engine cache/brick_cache.cc engine/volumes.cc engine/analysis.cc engine/render_engine.cc
  engine/render_session.cc engine/render_scheduler.cc engine/frame_encoding.cc engine/slice_render.cc)
target_link_libraries(voxcast_engine PUBLIC voxcast_api voxcast_mpr voxcast_store voxcast_render voxcast_keyimage voxcast_brick_ranges
  voxcast_vessel_cli PRIVATE voxcast_overlay voxcast_tf_cli voxcast_esw_decoder voxcast_keyblock_decoder Threads::Threads)

add_library(voxcast_render_service service/render_service.cc)
target_link_libraries(voxcast_render_service PUBLIC voxcast_proto voxcast_engine voxcast_auth PRIVATE Threads::Threads)

# `tf auto` and cluster transfer functions for `render --tf tf.json` (common/tf/auto_tf.h).
add_library(voxcast_tf_cli tf/tf_cli.cc)
target_link_libraries(voxcast_tf_cli PUBLIC voxcast_tf_auto voxcast_base PRIVATE voxcast_api voxcast_render voxcast_volume nlohmann_json::nlohmann_json)

# `vessels` and `flow` (thesis ch. 5): modelling, tree.json, contrast filling, trails.
add_library(voxcast_vessel_cli vessel/vessel_cli.cc)
target_link_libraries(voxcast_vessel_cli PUBLIC voxcast_vessel voxcast_flow voxcast_render voxcast_api voxcast_base
  PRIVATE nlohmann_json::nlohmann_json absl::str_format)

# serve's own settings: sizes, memory bounds, ingest roots, loopback (serve_config.h).
add_library(voxcast_serve_config serve_config.cc)
target_link_libraries(voxcast_serve_config PUBLIC voxcast_volume voxcast_base)

# Render sessions as clients drive them (bench service, the load test).
add_library(voxcast_service_load bench/service_load.cc)
target_link_libraries(voxcast_service_load PUBLIC voxcast_proto voxcast_base gRPC::grpc++)

add_executable(voxcast-server main.cc commands.cc bench/service_bench.cc bench/render_bench.cc bench/codec_bench.cc bench/keyblock_bench.cc bench/tf_bench.cc bench/vessel_bench.cc
  bench/frame_codec_bench.cc)
target_link_libraries(voxcast-server PRIVATE voxcast_cli voxcast_serve_config voxcast_service_load voxcast_client voxcast_vessel_cli voxcast_tf_cli voxcast_observability voxcast_service voxcast_codec_cli voxcast_study_service voxcast_block_service
  voxcast_render_service voxcast_auth voxcast_volume voxcast_render voxcast_overlay voxcast_keyimage voxcast_metrics voxcast_esw_encoder voxcast_keyblock_encoder voxcast_codec_peers
  nlohmann_json::nlohmann_json gRPC::grpc++ PNG::PNG JPEG::JPEG)  # PNG, JPEG: bench frame-codec's old frame path

# GL backends as plugins, one per GL provider (see render/gl_backend_loader.h). Each links
# the CPU-side render library statically and exports one C entry point.
add_library(voxcast_gl_egl MODULE render/gl/gl_raycaster.cc render/gl/gl_keyimage.cc render/gl/egl_context.cc)
target_link_libraries(voxcast_gl_egl PRIVATE voxcast_render OpenGL::EGL OpenGL::OpenGL)
add_library(voxcast_gl_osmesa MODULE render/gl/gl_raycaster.cc render/gl/gl_keyimage.cc render/gl/osmesa_context.cc)
target_link_libraries(voxcast_gl_osmesa PRIVATE voxcast_render PkgConfig::OSMESA)
foreach(plugin voxcast_gl_egl voxcast_gl_osmesa)
  set_target_properties(${plugin} PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
endforeach()
add_dependencies(voxcast-server voxcast_gl_egl voxcast_gl_osmesa)
