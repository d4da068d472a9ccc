# Generated protobuf + gRPC code is its own library; server and client link it.
add_library(voxcast_proto
  voxcast/v1/server.proto
  voxcast/v1/study.proto
  voxcast/v1/job.proto
  voxcast/v1/block.proto
  voxcast/v1/render.proto)
target_link_libraries(voxcast_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_include_directories(voxcast_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET voxcast_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET voxcast_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR}
  PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
