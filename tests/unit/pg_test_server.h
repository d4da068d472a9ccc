// A private PostgreSQL server for the store tests (defined in study_store_pg_test.cc): one per
// test binary, started by the first test that asks for a database and stopped when the
// binary's tests end. Unix socket only (no TCP), trust authentication, fsync off.
#ifndef VOXCAST_TESTS_UNIT_PG_TEST_SERVER_H_
#define VOXCAST_TESTS_UNIT_PG_TEST_SERVER_H_

#include <string>

namespace voxcast {
namespace pg_test {

// The libpq connection string of a fresh, empty database on the test server; "" when there
// is no server (not root, no PostgreSQL binaries, initdb or start failed), with the reason
// in `*why` for GTEST_SKIP.
std::string NewDatabase(std::string* why);

// Runs `sql` on `conninfo`; "" on success, else the server's message.
std::string Exec(const std::string& conninfo, const std::string& sql);

}  // namespace pg_test
}  // namespace voxcast

#endif  // VOXCAST_TESTS_UNIT_PG_TEST_SERVER_H_
