# The client library: typed calls to every service, and local decoding of fetched units
# (lib/fetch.h) through the same readers the server uses.
add_library(voxcast_client lib/client.cc lib/fetch.cc)
target_link_libraries(voxcast_client PUBLIC voxcast_proto voxcast_base voxcast_volume voxcast_esw_decoder
  voxcast_keyblock_decoder gRPC::grpc++)

add_executable(voxcast main.cc remote.cc slice.cc)
target_link_libraries(voxcast PRIVATE voxcast_cli voxcast_client voxcast_api voxcast_engine voxcast_overlay voxcast_mpr voxcast_volume voxcast_esw_decoder voxcast_keyblock_decoder voxcast_metrics nlohmann_json::nlohmann_json)
