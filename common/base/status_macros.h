// Status propagation macros. Debian 12's Abseil (20220623) ships neither
// ABSL_RETURN_IF_ERROR nor ABSL_ASSIGN_OR_RETURN, so voxcast keeps its own two.
#ifndef VOXCAST_COMMON_BASE_STATUS_MACROS_H_
#define VOXCAST_COMMON_BASE_STATUS_MACROS_H_

#include "absl/status/status.h"
#include "absl/status/statusor.h"

#define VOXCAST_INTERNAL_CONCAT_IMPL(a, b) a##b
#define VOXCAST_INTERNAL_CONCAT(a, b) VOXCAST_INTERNAL_CONCAT_IMPL(a, b)

// Returns from the enclosing function if `expr` (an absl::Status) is not OK.
#define VOXCAST_RETURN_IF_ERROR(expr)                \
  do {                                               \
    ::absl::Status voxcast_status_ = (expr);         \
    if (!voxcast_status_.ok()) return voxcast_status_; \
  } while (false)

// `lhs = value of expr` where expr is an absl::StatusOr<T>; returns its status
// from the enclosing function when it is not OK. `lhs` may declare a variable:
//   VOXCAST_ASSIGN_OR_RETURN(auto study, LoadStudy(path));
#define VOXCAST_ASSIGN_OR_RETURN(lhs, expr)                                   \
  VOXCAST_INTERNAL_ASSIGN_OR_RETURN(                                          \
      VOXCAST_INTERNAL_CONCAT(voxcast_statusor_, __LINE__), lhs, expr)

#define VOXCAST_INTERNAL_ASSIGN_OR_RETURN(statusor, lhs, expr) \
  auto statusor = (expr);                                      \
  if (!statusor.ok()) return std::move(statusor).status();     \
  lhs = std::move(statusor).value()

#endif  // VOXCAST_COMMON_BASE_STATUS_MACROS_H_
