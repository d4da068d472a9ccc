add_library(voxcast_service service/server_info_service.cc)
target_link_libraries(voxcast_service PUBLIC voxcast_proto voxcast_base)

# Renderers: the interface, the CPU reference, bricks, image files. No GL here; the GL
# backends live in their own libraries (one per GL provider).
add_library(voxcast_render
  render/render_backend.cc
  render/bricks.cc
  render/view.cc
  render/cpu_raycaster.cc
  render/image_io.cc
  render/render_cli.cc
  render/gl_backend_loader.cc)
target_link_libraries(voxcast_render PUBLIC voxcast_tf voxcast_volume
  PRIVATE PNG::PNG JPEG::JPEG OpenEXR::OpenEXR Threads::Threads ${CMAKE_DL_LIBS})

add_executable(voxcast-server main.cc)
target_link_libraries(voxcast-server PRIVATE voxcast_service voxcast_volume voxcast_render
  nlohmann_json::nlohmann_json gRPC::grpc++)
