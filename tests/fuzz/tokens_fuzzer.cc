// Fuzz target for the bearer-token file (`serve --auth-tokens`, server/service/auth.h): a
// malformed file is refused naming its line, never by crashing, and a refusal never quotes
// a token (the first field of a line of three or more fields, 16 or more characters long, is
// a token, whatever else is wrong with it; quota fields may follow).
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/strings/str_split.h"
#include "server/service/auth.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > 65536) return 0;
  const std::string text(reinterpret_cast<const char*>(data), size);
  auto a = voxcast::Authorizer::FromText(text, "tokens");
  if (a.ok()) return 0;
  const std::string message(a.status().message());
  if (message.empty()) std::abort();
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    std::vector<absl::string_view> f = absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    if (f.size() >= 3 && f[0].size() >= 16 && f[0][0] != '#' && message.find(std::string(f[0])) != std::string::npos) {
      std::abort();  // the refusal quotes a token
    }
  }
  return 0;
}
