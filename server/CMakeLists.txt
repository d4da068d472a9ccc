add_library(voxcast_service service/server_info_service.cc)
target_link_libraries(voxcast_service PUBLIC voxcast_proto voxcast_base)

add_executable(voxcast-server main.cc)
target_link_libraries(voxcast-server PRIVATE voxcast_service voxcast_volume
  nlohmann_json::nlohmann_json gRPC::grpc++)
