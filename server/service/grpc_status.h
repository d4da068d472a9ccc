// absl::Status <-> grpc::Status on the server side: the one place the two meet (statuses
// are converted to gRPC in one place). Every service returns ToGrpc(...) of its library
// calls' statuses.
#ifndef VOXCAST_SERVER_SERVICE_GRPC_STATUS_H_
#define VOXCAST_SERVER_SERVICE_GRPC_STATUS_H_

#include <string>

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace voxcast {

// Abseil and gRPC use the same canonical codes (OK = 0 ... UNAUTHENTICATED = 16), so the
// number carries over; the message is kept whole.
inline grpc::Status ToGrpc(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  const int code = static_cast<int>(s.code());
  return grpc::Status(code >= 1 && code <= 16 ? static_cast<grpc::StatusCode>(code) : grpc::StatusCode::UNKNOWN,
                      std::string(s.message()));
}

// The reverse, for server code that calls other gRPC services. (Named apart from the client
// library's FromGrpc so a binary may link both.)
inline absl::Status FromGrpcStatus(const grpc::Status& s) {
  if (s.ok()) return absl::OkStatus();
  const int code = static_cast<int>(s.error_code());
  return absl::Status(code >= 1 && code <= 16 ? static_cast<absl::StatusCode>(code) : absl::StatusCode::kUnknown,
                      s.error_message());
}

// The canonical name of a gRPC code ("OK", "PERMISSION_DENIED", ...), as logs write it.
inline const char* GrpcCodeName(grpc::StatusCode code) {
  static constexpr const char* kNames[] = {"OK",
                                           "CANCELLED",
                                           "UNKNOWN",
                                           "INVALID_ARGUMENT",
                                           "DEADLINE_EXCEEDED",
                                           "NOT_FOUND",
                                           "ALREADY_EXISTS",
                                           "PERMISSION_DENIED",
                                           "RESOURCE_EXHAUSTED",
                                           "FAILED_PRECONDITION",
                                           "ABORTED",
                                           "OUT_OF_RANGE",
                                           "UNIMPLEMENTED",
                                           "INTERNAL",
                                           "UNAVAILABLE",
                                           "DATA_LOSS",
                                           "UNAUTHENTICATED"};
  const int c = static_cast<int>(code);
  return c >= 0 && c <= 16 ? kNames[c] : "UNKNOWN";
}

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_GRPC_STATUS_H_
