add_library(voxcast_service service/server_info_service.cc)
target_link_libraries(voxcast_service PUBLIC voxcast_proto voxcast_base)

# Renderers: the interface, the CPU reference, bricks, image files. No GL here; the GL
# backends live in their own libraries (one per GL provider).
add_library(voxcast_render
  render/render_backend.cc
  render/bricks.cc
  render/view.cc
  render/cpu_raycaster.cc
  render/keyimage_ops.cc
  render/keyimage_cpu.cc
  render/image_io.cc
  render/render_cli.cc
  render/gl_backend_loader.cc)
target_link_libraries(voxcast_render PUBLIC voxcast_tf voxcast_volume
  PRIVATE PNG::PNG JPEG::JPEG OpenEXR::OpenEXR Threads::Threads ${CMAKE_DL_LIBS})

# KeyImage rendering of KeyBlock files (thesis §2.2.2) over any backend with KeyImageOps.
add_library(voxcast_keyimage render/keyimage.cc)
target_link_libraries(voxcast_keyimage PUBLIC voxcast_render voxcast_keyblock_decoder PRIVATE Threads::Threads)

# The codecs the codec benchmark measures ESW against (JPEG 2000, JPEG-LS, zfp, zstd).
# Only the benchmark links this.
add_library(voxcast_codec_peers STATIC bench/codec_peers.cc)
target_link_libraries(voxcast_codec_peers PUBLIC voxcast_volume nlohmann_json::nlohmann_json
  PRIVATE PkgConfig::OPENJP2 charls zfp::zfp PkgConfig::ZSTD)

add_executable(voxcast-server main.cc bench/render_bench.cc bench/codec_bench.cc bench/keyblock_bench.cc codec/esw_cli.cc)
target_link_libraries(voxcast-server PRIVATE voxcast_service voxcast_volume voxcast_render voxcast_keyimage voxcast_metrics voxcast_esw_encoder voxcast_keyblock_encoder voxcast_codec_peers
  nlohmann_json::nlohmann_json gRPC::grpc++)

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
