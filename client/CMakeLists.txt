add_library(voxcast_client lib/client.cc)
target_link_libraries(voxcast_client PUBLIC voxcast_proto voxcast_base gRPC::grpc++)

add_executable(voxcast main.cc)
target_link_libraries(voxcast PRIVATE voxcast_client voxcast_volume voxcast_esw_decoder voxcast_keyblock_decoder voxcast_metrics nlohmann_json::nlohmann_json)
