# Libraries with no gRPC and no GL; both server and client link them.

add_library(voxcast_base INTERFACE)
target_include_directories(voxcast_base INTERFACE ${PROJECT_SOURCE_DIR})
target_link_libraries(voxcast_base INTERFACE absl::status absl::statusor absl::strings)

# Strict per-command parsing and help for both binaries (base/cli.h).
add_library(voxcast_cli base/cli.cc)
target_link_libraries(voxcast_cli PUBLIC voxcast_base)

add_library(voxcast_volume
  volume/study.cc
  volume/nrrd.cc
  volume/metaimage.cc
  volume/nifti.cc
  volume/dicom.cc
  volume/numpy.cc
  volume/volume_io.cc
  volume/read_policy.cc
  volume/study_json.cc
  volume/box.cc
  volume/bricks.cc
  volume/internal/raw_samples.cc
  volume/internal/text_header.cc
  volume/internal/siemens_csa.cc
  volume/internal/jpeg2000.cc
)
target_link_libraries(voxcast_volume
  PUBLIC voxcast_base
  PRIVATE DCMTK::dcmdata DCMTK::dcmjpeg DCMTK::dcmjpls DCMTK::oflog DCMTK::ofstd
          voxcast_nifticlib PkgConfig::LIBZIP PkgConfig::OPENJP2 ZLIB::ZLIB nlohmann_json::nlohmann_json absl::str_format)

# Multiplanar reading (slices, windows, orientation, measurement): geometry and sampling
# through a BrickSource, no renderer and no codec.
add_library(voxcast_mpr mpr/orientation.cc mpr/window.cc mpr/slice.cc)
target_link_libraries(voxcast_mpr PUBLIC voxcast_volume)

add_library(voxcast_metrics metrics/metrics.cc)
target_link_libraries(voxcast_metrics PUBLIC voxcast_volume)

add_library(voxcast_tf tf/transfer_function.cc)
target_link_libraries(voxcast_tf PUBLIC voxcast_volume PRIVATE nlohmann_json::nlohmann_json)

# Cluster bounding polygons on the LH histogram (thesis §4.3.6): convex hulls, the diagonal
# window, overlap disambiguation. Plain geometry, so it links nothing of the volume model.
add_library(voxcast_tf_polygons tf/lh_polygons.cc)
target_include_directories(voxcast_tf_polygons PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(voxcast_tf_polygons PUBLIC absl::status absl::strings)

# Automatic transfer-function design (thesis ch. 4): LH pre-processing (tf/lh.h), mean
# shift, hierarchical clustering and visual parameters (tf/auto_tf.h).
add_library(voxcast_tf_auto tf/lh.cc tf/auto_tf.cc)
target_link_libraries(voxcast_tf_auto PUBLIC voxcast_volume voxcast_tf voxcast_tf_polygons
  PRIVATE nlohmann_json::nlohmann_json Threads::Threads)

# Contrast flow in vessel trees (thesis §5.2): conical Hagen-Poiseuille segments, filling.
add_library(voxcast_flow flow/poiseuille.cc flow/network.cc)
target_include_directories(voxcast_flow PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(voxcast_flow PUBLIC absl::status absl::statusor absl::strings)

# Vascular reconstruction (thesis §5.1): region growing, skeleton to tree, centrelines,
# radii, generalized-cylinder meshes.
add_library(voxcast_vessel vessel/region_growing.cc vessel/thinning.cc vessel/tree.cc vessel/model.cc)
target_link_libraries(voxcast_vessel PUBLIC voxcast_volume PRIVATE absl::str_format)

# The container both codecs write (docs/formats/container.md): header and footer, units and
# their CRC-32C (zstd optional), byte sources (files, memory, sparse copies), the metadata
# unit. Below both codecs and the store; the codecs depend on it, never on each other.
add_library(voxcast_container codec/container/crc32c.cc codec/container/byte_source.cc
  codec/container/sparse_source.cc codec/container/container.cc codec/container/metadata.cc
  codec/container/unit_reader.cc codec/container/unit_writer.cc)
target_link_libraries(voxcast_container PUBLIC voxcast_volume nlohmann_json::nlohmann_json PRIVATE PkgConfig::ZSTD)

# ESW codec (thesis ch. 3). The decoder is what the thin client links; the encoder adds
# codebook training and motion estimation on top of it.
add_library(voxcast_esw_decoder codec/esw/cube.cc codec/esw/format.cc codec/esw/brick_codec.cc codec/esw/decoder.cc
  codec/esw/unit_plan.cc)
target_link_libraries(voxcast_esw_decoder PUBLIC voxcast_container voxcast_volume PRIVATE nlohmann_json::nlohmann_json)
add_library(voxcast_esw_encoder codec/esw/codebook.cc codec/esw/motion.cc codec/esw/encoder.cc)
target_link_libraries(voxcast_esw_encoder PUBLIC voxcast_esw_decoder)

# KeyBlock codec (thesis ch. 2): the decoder (what the client links) and the encoder with
# BIRCH clustering. Both sit on the container, not on ESW.
add_library(voxcast_keyblock_decoder codec/keyblock/format.cc codec/keyblock/decoder.cc codec/keyblock/unit_plan.cc)
target_link_libraries(voxcast_keyblock_decoder PUBLIC voxcast_container voxcast_volume PRIVATE nlohmann_json::nlohmann_json)
add_library(voxcast_keyblock_encoder codec/keyblock/birch.cc codec/keyblock/encoder.cc)
target_link_libraries(voxcast_keyblock_encoder PUBLIC voxcast_keyblock_decoder voxcast_base)
