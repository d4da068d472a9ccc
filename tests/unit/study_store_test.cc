// StudyStore (server/store/study_store.h): catalog contents, order, replacement, reopening,
// crash leftovers and concurrent adds, on small seeded phantoms in a fresh directory each;
// once with the SQLite catalog and once with PostgreSQL (a fresh database on the private
// server of pg_test_server.h; skipped, saying why, where that server cannot run).
#include "server/store/study_store.h"

#include <sqlite3.h>
#include <stdlib.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <ostream>
#include <random>
#include <regex>
#include <set>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "tests/testing/test_data.h"
#include "tests/unit/pg_test_server.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;


// A seeded phantom: a bright ball on a gradient, with noise, moving one voxel per frame.
Study Phantom(Dims d, uint32_t seed) {
  Study s = Study::Create(d, VoxelType::kU16).value();
  std::mt19937 rng(seed);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double dx = x - d.x / 2.0 - t, dy = y - d.y / 2.0, dz = z - d.z / 2.0;
          const bool in = dx * dx + dy * dy + dz * dz < 0.1 * d.x * d.x;
          f[s.Index(x, y, z)] = static_cast<uint16_t>((in ? 3000 : 0) + 10 * x + (rng() % 50));
        }
  }
  s.bits_stored = 12;
  s.spacing = {0.5, 0.75, 2.0};
  s.modality = "MR";
  return s;
}




std::unique_ptr<StudyStore> OpenSqliteStore(const std::string& root) {
  auto s = StudyStore::Open(root);
  EXPECT_TRUE(s.ok()) << s.status();
  return s.ok() ? *std::move(s) : nullptr;
}

enum class Catalog { kSqlite, kPostgres };

// The semantics both catalogs share.
class StudyStoreTest : public ::testing::TestWithParam<Catalog> {
 protected:
  void SetUp() override {
    if (postgres()) {
      std::string why;
      options_.catalog_url = pg_test::NewDatabase(&why);
      if (options_.catalog_url.empty()) GTEST_SKIP() << "PostgreSQL tests skipped: " << why;
    }
  }
  bool postgres() const { return GetParam() == Catalog::kPostgres; }
  absl::StatusOr<std::unique_ptr<StudyStore>> Open(const std::string& root) const {
    return StudyStore::Open(root, options_);
  }
  std::unique_ptr<StudyStore> OpenStore(const std::string& root) const {
    auto s = Open(root);
    EXPECT_TRUE(s.ok()) << s.status();
    return s.ok() ? *std::move(s) : nullptr;
  }

  StoreOptions options_;
};

// CTest names the instances by this (gtest_discover_tests puts the value in place of the
// index): Catalogs/StudyStoreTest.NAME/sqlite and .../postgres.
void PrintTo(Catalog c, std::ostream* os) { *os << (c == Catalog::kSqlite ? "sqlite" : "postgres"); }

INSTANTIATE_TEST_SUITE_P(Catalogs, StudyStoreTest, ::testing::Values(Catalog::kSqlite, Catalog::kPostgres));

// Sets the modification time of `p` (and of everything under it) `hours` back.
void Age(const fs::path& p, int hours) {
  const auto t = fs::file_time_type::clock::now() - std::chrono::hours(hours);
  std::error_code ec;
  if (fs::is_directory(p)) {
    for (const auto& e : fs::recursive_directory_iterator(p)) fs::last_write_time(e.path(), t, ec);
  }
  fs::last_write_time(p, t, ec);
  EXPECT_FALSE(ec) << p << ": " << ec.message();
}

TEST_P(StudyStoreTest, AddGetLoadListDelete) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  const Study a = Phantom({12, 10, 6, 2}, 1), b = Phantom({9, 7, 5, 1}, 2);
  auto sa = store->Add(a, "phantom a");
  ASSERT_TRUE(sa.ok()) << sa.status();
  auto sb = store->Add(b, "phantom b");
  ASSERT_TRUE(sb.ok()) << sb.status();
  EXPECT_NE(sa->id, sb->id);
  EXPECT_EQ(sa->id.size(), 16u);
  EXPECT_EQ(sa->id.find_first_not_of("0123456789abcdef"), std::string::npos) << sa->id;

  auto got = store->Get(sa->id);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->name, "phantom a");
  EXPECT_EQ(got->dims, a.dims());
  EXPECT_EQ(got->spacing, a.spacing);
  EXPECT_EQ(got->type, VoxelType::kU16);
  EXPECT_EQ(got->bits_stored, 12);
  EXPECT_EQ(got->modality, "MR");
  EXPECT_EQ(got->min, a.StoredRange().first);
  EXPECT_EQ(got->max, a.StoredRange().second);
  EXPECT_EQ(got->original_bytes, a.TotalBytes());
  EXPECT_EQ(got->created_unix_ms, sa->created_unix_ms);
  EXPECT_GT(got->created_unix_ms, 0);
  EXPECT_EQ(got->dir, store->root() + "/studies/" + sa->id);
  ASSERT_EQ(got->encodings.size(), 1u);
  const StoredEncoding& o = got->encodings[0];
  EXPECT_EQ(o.codec, StoredCodec::kOriginal);
  EXPECT_EQ(o.path, got->dir + "/original.nrrd");
  EXPECT_EQ(o.bytes, fs::file_size(o.path));
  EXPECT_GT(o.bytes, a.TotalBytes());  // raw NRRD: voxels + header
  EXPECT_EQ(o.psnr_range_db, 0);
  EXPECT_EQ(got->Find(StoredCodec::kOriginal), &got->encodings[0]);
  EXPECT_EQ(got->Find(StoredCodec::kEsw), nullptr);
  EXPECT_EQ(got->Newest(/*compressed_only=*/true), nullptr);
  EXPECT_EQ(got->Newest(/*compressed_only=*/false), &got->encodings[0]);

  auto loaded = store->LoadOriginal(sa->id);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  testing::ExpectSameVoxels(a, *loaded);
  EXPECT_EQ(loaded->bits_stored, 12);
  EXPECT_EQ(loaded->modality, "MR");
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(loaded->spacing[i], a.spacing[i], 1e-12);

  auto list = store->List();
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), 2u);
  EXPECT_EQ((*list)[0].id, sa->id);
  EXPECT_EQ((*list)[1].id, sb->id);

  ASSERT_TRUE(store->Delete(sa->id).ok());
  EXPECT_EQ(store->Get(sa->id).status().code(), absl::StatusCode::kNotFound);
  EXPECT_FALSE(fs::exists(got->dir));
  EXPECT_EQ(store->Delete(sa->id).code(), absl::StatusCode::kNotFound);
  list = store->List();
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), 1u);
  EXPECT_EQ((*list)[0].id, sb->id);
  auto lb = store->LoadOriginal(sb->id);
  ASSERT_TRUE(lb.ok()) << lb.status();
  testing::ExpectSameVoxels(b, *lb);
}

TEST_P(StudyStoreTest, ListIsInCreationOrder) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  std::vector<std::string> ids;
  for (int i = 0; i < 6; ++i) {
    auto s = store->Add(Phantom({5, 4, 3, 1}, 10 + i), absl::StrCat("s", i));
    ASSERT_TRUE(s.ok()) << s.status();
    ids.push_back(s->id);
  }
  ASSERT_TRUE(store->Delete(ids[2]).ok());
  ids.erase(ids.begin() + 2);
  auto s = store->Add(Phantom({5, 4, 3, 1}, 99), "late");
  ASSERT_TRUE(s.ok());
  ids.push_back(s->id);
  auto list = store->List();
  ASSERT_TRUE(list.ok());
  std::vector<std::string> got;
  int64_t last = 0;
  for (const StoredStudy& x : *list) {
    got.push_back(x.id);
    EXPECT_GT(x.created_unix_ms, last) << "creation times strictly increase";
    last = x.created_unix_ms;
  }
  EXPECT_EQ(got, ids);
}

TEST_P(StudyStoreTest, UnknownIdIsNotFoundAndNamed) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  ASSERT_TRUE(store->Add(Phantom({5, 4, 3, 1}, 1), "x").ok());
  for (const std::string id : {"0123456789abcdef", "../studies", "", "ABC"}) {
    const absl::Status g = store->Get(id).status();
    EXPECT_EQ(g.code(), absl::StatusCode::kNotFound) << id;
    EXPECT_TRUE(absl::StrContains(g.message(), absl::StrCat("'", id, "'"))) << g;
    EXPECT_EQ(store->LoadOriginal(id).status().code(), absl::StatusCode::kNotFound) << id;
    EXPECT_EQ(store->Delete(id).code(), absl::StatusCode::kNotFound) << id;
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    EXPECT_EQ(store->AddEncoding(id, e, "bytes").status().code(), absl::StatusCode::kNotFound) << id;
  }
  EXPECT_FALSE(fs::exists(dir.path() + "/studies/0123456789abcdef"));
  auto list = store->List();
  ASSERT_TRUE(list.ok());
  EXPECT_EQ(list->size(), 1u);
}

TEST_P(StudyStoreTest, AddEncodingReplacesTheSameCodec) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  auto s = store->Add(Phantom({8, 8, 4, 2}, 3), "enc");
  ASSERT_TRUE(s.ok());
  StoredEncoding esw;
  esw.codec = StoredCodec::kEsw;
  esw.params = {{"codebook-bits", "10"}, {"compact", ""}};
  esw.compression_ratio = 7.5;
  esw.psnr_range_db = 41.25;
  esw.max_abs_err = 12;
  auto e1 = store->AddEncoding(s->id, esw, std::string(1000, 'a'));
  ASSERT_TRUE(e1.ok()) << e1.status();
  // Each encode under a name of its own: esw-GENERATION.esw.
  EXPECT_TRUE(std::regex_match(e1->path, std::regex(s->dir + "/esw-[0-9a-f]{16}\\.esw"))) << e1->path;
  EXPECT_EQ(e1->bytes, 1000u);
  // An artefact derived from it (a range table) goes with it.
  ASSERT_TRUE(store->objects().Put(DerivedKeyOf(s->id, *e1, ".ranges"), "table").ok());
  StoredEncoding kb;
  kb.codec = StoredCodec::kKeyBlock;
  kb.params = {{"dthres", "0.15"}};
  ASSERT_TRUE(store->AddEncoding(s->id, kb, std::string(300, 'k')).ok());
  {
    auto g = store->Get(s->id);
    ASSERT_TRUE(g.ok());
    ASSERT_EQ(g->encodings.size(), 3u);
    EXPECT_EQ(g->encodings[1].codec, StoredCodec::kEsw);
    EXPECT_EQ(g->encodings[2].codec, StoredCodec::kKeyBlock);
    EXPECT_EQ(g->Newest(true)->codec, StoredCodec::kKeyBlock);
  }
  // A second ESW encode replaces the first: one ESW encoding, the new bytes and numbers, and
  // it is now the newest.
  esw.params = {{"codebook-bits", "8"}};
  esw.psnr_range_db = 30;
  auto e2 = store->AddEncoding(s->id, esw, std::string(200, 'b'));
  ASSERT_TRUE(e2.ok()) << e2.status();
  auto g = store->Get(s->id);
  ASSERT_TRUE(g.ok());
  ASSERT_EQ(g->encodings.size(), 3u);
  EXPECT_EQ(g->encodings[0].codec, StoredCodec::kOriginal);
  EXPECT_EQ(g->encodings[1].codec, StoredCodec::kKeyBlock);
  EXPECT_EQ(g->encodings[2].codec, StoredCodec::kEsw);
  const StoredEncoding* f = g->Find(StoredCodec::kEsw);
  ASSERT_NE(f, nullptr);
  EXPECT_EQ(f->bytes, 200u);
  EXPECT_EQ(f->psnr_range_db, 30);
  EXPECT_EQ(f->params, (std::map<std::string, std::string>{{"codebook-bits", "8"}}));
  EXPECT_EQ(testing::ReadBytes(f->path), std::string(200, 'b'));
  EXPECT_NE(f->path, e1->path);
  EXPECT_FALSE(fs::exists(e1->path)) << "the replaced encoding's file is removed after the switch";
  EXPECT_EQ(store->objects().Get(DerivedKeyOf(s->id, *e1, ".ranges")).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(g->Newest(true), f);
  EXPECT_EQ(g->Find(StoredCodec::kKeyBlock)->params.at("dthres"), "0.15");
  // No temporaries left beside the files.
  for (const auto& e : fs::directory_iterator(g->dir)) {
    EXPECT_FALSE(absl::StartsWith(e.path().filename().string(), ".tmp")) << e.path();
  }
  // The original is Add's, not AddEncoding's.
  StoredEncoding orig;
  orig.codec = StoredCodec::kOriginal;
  const absl::Status bad = store->AddEncoding(s->id, orig, "x").status();
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(absl::StrContains(bad.message(), s->id)) << bad;
  // Delete takes the encodings with it.
  ASSERT_TRUE(store->Delete(s->id).ok());
  EXPECT_FALSE(fs::exists(f->path));
}

// Every field of every study and encoding, as a string, to compare two catalogs.
std::vector<std::string> Describe(const std::vector<StoredStudy>& v) {
  std::vector<std::string> out;
  for (const StoredStudy& s : v) {
    std::string d = absl::StrCat(s.id, "|", s.name, "|", s.dims.x, "x", s.dims.y, "x", s.dims.z, "x", s.dims.t, "|",
                                 s.spacing[0], ",", s.spacing[1], ",", s.spacing[2], "|", VoxelTypeName(s.type), "|",
                                 s.bits_stored, "|", s.modality, "|", s.min, "|", s.max, "|", s.original_bytes, "|",
                                 s.created_unix_ms, "|", s.dir);
    for (const StoredEncoding& e : s.encodings) {
      absl::StrAppend(&d, "|", StoredCodecName(e.codec), ":", e.path, ":", e.bytes, ":", e.compression_ratio, ":",
                      e.psnr_range_db, ":", e.max_abs_err, ":", e.created_unix_ms);
      for (const auto& [k, val] : e.params) absl::StrAppend(&d, ":", k, "=", val);
    }
    out.push_back(d);
  }
  return out;
}

TEST_P(StudyStoreTest, ReopenSeesTheSameCatalog) {
  testing::ScopedTempDir dir;
  std::vector<std::string> before;
  std::string id0;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    for (int i = 0; i < 3; ++i) {
      auto s = store->Add(Phantom({6, 5, 4, 1 + i}, 20 + i), absl::StrCat("study ", i, " 'quoted' \"name\""));
      ASSERT_TRUE(s.ok());
      if (i == 0) id0 = s->id;
      StoredEncoding e;
      e.codec = i % 2 ? StoredCodec::kKeyBlock : StoredCodec::kEsw;
      e.params = {{"block", "4x4x4"}, {"no-motion", ""}};
      e.compression_ratio = 3.25 + i;
      ASSERT_TRUE(store->AddEncoding(s->id, e, std::string(64 + i, 'z')).ok());
    }
    ASSERT_TRUE(store->Delete((*store->List())[1].id).ok());
    before = Describe(*store->List());
    // A second opener (another server process on the same volume) shares the store: it sees
    // the same catalog, and its sweep does not run while this store is open, so a temporary
    // file in progress here survives it.
    const std::string in_progress = dir.path() + "/studies/.tmp-in-progress";
    { std::ofstream(in_progress) << "half"; }
    auto second = Open(dir.path());
    ASSERT_TRUE(second.ok()) << second.status();
    EXPECT_EQ(Describe(*(*second)->List()), before);
    EXPECT_TRUE(fs::exists(in_progress));
    // What one adds, the other lists.
    Study shared = Study::Create({4, 4, 4, 1}, VoxelType::kU8).value();
    auto added = (*second)->Add(shared, "from the second opener");
    ASSERT_TRUE(added.ok()) << added.status();
    EXPECT_TRUE(store->Get(added->id).ok());
    ASSERT_TRUE(store->Delete(added->id).ok());
    second->reset();
    fs::remove(in_progress);
  }
  ASSERT_EQ(before.size(), 2u);
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  auto list = store->List();
  ASSERT_TRUE(list.ok());
  EXPECT_EQ(Describe(*list), before);
  auto loaded = store->LoadOriginal(id0);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  testing::ExpectSameVoxels(Phantom({6, 5, 4, 1}, 20), *loaded);
  // And the reopened store keeps working, its creation times still increasing.
  auto later = store->Add(Phantom({4, 4, 4, 1}, 5), "after reopen");
  ASSERT_TRUE(later.ok());
  EXPECT_GT(later->created_unix_ms, list->back().created_unix_ms);
  EXPECT_EQ(store->List()->size(), 3u);
}

TEST_P(StudyStoreTest, OpenRemovesWhatACrashLeaves) {
  testing::ScopedTempDir dir;
  std::string id, original, kbk;
  std::vector<std::string> before;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    auto s = store->Add(Phantom({7, 6, 5, 2}, 4), "survivor");
    ASSERT_TRUE(s.ok());
    id = s->id;
    original = s->encodings[0].path;
    StoredEncoding e;
    e.codec = StoredCodec::kKeyBlock;
    auto added = store->AddEncoding(id, e, "keyblock bytes");
    ASSERT_TRUE(added.ok());
    kbk = added->path;
    ASSERT_TRUE(store->objects().Put(DerivedKeyOf(id, *added, ".ranges"), "its table").ok());
    before = Describe(*store->List());
  }
  // What a crash can leave: a study directory whose row never committed (with a complete
  // original in it), temporaries in the root, in studies/ and in a study directory, an
  // encoding file renamed into place whose row never committed, an upload in progress.
  const std::string studies = dir.path() + "/studies";
  const std::string orphan = studies + "/00000000deadbeef";
  fs::create_directories(orphan + "/derived");
  fs::copy_file(original, orphan + "/original.nrrd");
  testing::WriteBytes(orphan + "/derived/tf.json", "{}");
  testing::WriteBytes(studies + "/" + id + "/.tmp-esw.esw-0a1b", "half a file");
  testing::WriteBytes(studies + "/" + id + "/.tmp-original-77.nrrd.tmp", "half a file");
  testing::WriteBytes(studies + "/" + id + "/esw-00000000000000aa.esw", "put, row not committed");
  testing::WriteBytes(studies + "/" + id + "/keyblock-00000000000000bb.kbk", "the replaced one, left by a crash");
  fs::create_directories(studies + "/" + id + "/derived");
  testing::WriteBytes(studies + "/" + id + "/derived/keyblock-00000000000000bb.ranges", "its table");
  testing::WriteBytes(studies + "/" + id + "/esw.esw", "a legacy name no row names");
  testing::WriteBytes(studies + "/.tmp-stray", "x");
  testing::WriteBytes(dir.path() + "/.tmp-stray", "x");
  fs::create_directories(dir.path() + "/uploads/0123/dicom");
  testing::WriteBytes(dir.path() + "/uploads/0123/dicom/IM1", "partial upload");
  if (postgres()) {
    // A shared root: the sweep takes only what is over an hour old (SweepLeaves... in
    // study_store_pg_test.cc shows fresh files survive).
    for (const std::string& p : {orphan, studies + "/" + id + "/.tmp-esw.esw-0a1b",
                                 studies + "/" + id + "/.tmp-original-77.nrrd.tmp", studies + "/" + id + "/esw.esw",
                                 studies + "/" + id + "/esw-00000000000000aa.esw",
                                 studies + "/" + id + "/keyblock-00000000000000bb.kbk",
                                 studies + "/" + id + "/derived/keyblock-00000000000000bb.ranges",
                                 studies + "/.tmp-stray", dir.path() + "/.tmp-stray", dir.path() + "/uploads/0123"}) {
      Age(p, 2);
    }
  }

  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  EXPECT_FALSE(fs::exists(orphan));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/.tmp-esw.esw-0a1b"));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/.tmp-original-77.nrrd.tmp"));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/esw.esw"));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/esw-00000000000000aa.esw"));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/keyblock-00000000000000bb.kbk"));
  EXPECT_FALSE(fs::exists(studies + "/" + id + "/derived/keyblock-00000000000000bb.ranges"));
  EXPECT_FALSE(fs::exists(studies + "/.tmp-stray"));
  EXPECT_FALSE(fs::exists(dir.path() + "/.tmp-stray"));
  // Uploads of other replicas may be in progress: with PostgreSQL only the old one goes.
  EXPECT_FALSE(fs::exists(dir.path() + (postgres() ? "/uploads/0123" : "/uploads")));
  // The committed study is intact, files and catalog.
  EXPECT_EQ(testing::ReadBytes(kbk), "keyblock bytes");
  EXPECT_EQ(store->objects().Get("studies/" + id + "/derived/" + fs::path(kbk).stem().string() + ".ranges").value_or(""),
            "its table");
  auto list = store->List();
  ASSERT_TRUE(list.ok());
  EXPECT_EQ(Describe(*list), before);
  auto loaded = store->LoadOriginal(id);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  testing::ExpectSameVoxels(Phantom({7, 6, 5, 2}, 4), *loaded);
  std::set<std::string> left;
  for (const auto& e : fs::directory_iterator(studies)) left.insert(e.path().filename().string());
  EXPECT_EQ(left, std::set<std::string>{id});
}

TEST_P(StudyStoreTest, ConcurrentAddsAllAppearOnce) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  constexpr int kThreads = 4, kEach = 6;
  std::vector<std::vector<std::string>> ids(kThreads);
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kEach; ++i) {
        auto s = store->Add(Phantom({6, 6, 3, 1}, 100 * t + i), absl::StrCat("t", t, "-", i));
        if (s.ok()) ids[t].push_back(s->id);
        // Readers meanwhile see only complete studies.
        auto list = store->List();
        if (list.ok()) {
          for (const StoredStudy& x : *list) {
            if (x.encodings.empty() || !fs::exists(x.encodings[0].path)) ids[t].push_back("incomplete " + x.id);
          }
        }
      }
    });
  }
  for (auto& th : threads) th.join();
  std::multiset<std::string> added;
  for (const auto& v : ids) {
    EXPECT_EQ(v.size(), static_cast<size_t>(kEach));
    added.insert(v.begin(), v.end());
  }
  auto list = store->List();
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), static_cast<size_t>(kThreads * kEach));
  std::multiset<std::string> listed, names;
  for (const StoredStudy& s : *list) {
    listed.insert(s.id);
    names.insert(s.name);
  }
  EXPECT_EQ(listed, added);
  EXPECT_EQ(std::set<std::string>(listed.begin(), listed.end()).size(), listed.size());
  EXPECT_EQ(std::set<std::string>(names.begin(), names.end()).size(), names.size());
  for (int t = 0; t < kThreads; ++t)
    for (int i = 0; i < kEach; ++i) EXPECT_EQ(names.count(absl::StrCat("t", t, "-", i)), 1u);
}

// Open checks every row against its object: a file that is missing, of another size than the
// row says, or that its codec cannot read (a verifier) makes the row unavailable, never
// served; a new encode replaces it; an object that is whole again is available again.
TEST_P(StudyStoreTest, OpenMarksRowsWhoseObjectsDisagreeUnavailable) {
  testing::ScopedTempDir dir;
  std::string id;
  StoredEncoding esw, kbk;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    id = store->Add(Phantom({6, 6, 4, 1}, 8), "checked").value().id;
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    esw = store->AddEncoding(id, e, "ESW!" + std::string(100, 'e')).value();
    e.codec = StoredCodec::kKeyBlock;
    kbk = store->AddEncoding(id, e, "KBK!" + std::string(60, 'k')).value();
  }
  // The ESW file is cut short (a disk that filled, a hand that slipped), the KeyBlock file
  // is overwritten with as many bytes of something else.
  fs::resize_file(esw.path, 50);
  testing::WriteBytes(kbk.path, "XXXX" + std::string(60, 'k'));
  options_.verify_encoding = [](StoredCodec, std::unique_ptr<container::ByteSource> src) -> absl::Status {
    char head[4];
    VOXCAST_RETURN_IF_ERROR(src->Read(0, 4, head));
    if (std::string(head, 4) == "XXXX") return absl::DataLossError(absl::StrCat(src->name(), ": bad magic"));
    return absl::OkStatus();
  };
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    auto s = store->Get(id).value();
    const StoredEncoding* e = s.Find(StoredCodec::kEsw);
    ASSERT_NE(e, nullptr);
    EXPECT_TRUE(absl::StrContains(e->unavailable, "holds 50 bytes")) << e->unavailable;
    EXPECT_TRUE(absl::StrContains(e->unavailable, "104")) << e->unavailable;
    const StoredEncoding* k = s.Find(StoredCodec::kKeyBlock);
    ASSERT_NE(k, nullptr);
    EXPECT_TRUE(absl::StrContains(k->unavailable, "bad magic")) << k->unavailable;
    EXPECT_EQ(CheckAvailable(id, *k).code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_EQ(s.Newest(true), nullptr) << "an unavailable encoding is never the one a request gets";
    EXPECT_EQ(s.Newest(false)->codec, StoredCodec::kOriginal);
    EXPECT_TRUE(s.Find(StoredCodec::kOriginal)->unavailable.empty());
    EXPECT_TRUE(store->LoadOriginal(id).ok());
    // A new encode of the codec replaces the unavailable row.
    StoredEncoding again;
    again.codec = StoredCodec::kEsw;
    ASSERT_TRUE(store->AddEncoding(id, again, "ESW!" + std::string(10, 'f')).ok());
    EXPECT_TRUE(store->Get(id)->Find(StoredCodec::kEsw)->unavailable.empty());
  }
  // The KeyBlock file put back whole; the original removed.
  testing::WriteBytes(kbk.path, "KBK!" + std::string(60, 'k'));
  fs::remove(dir.path() + "/studies/" + id + "/original.nrrd");
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    auto s = store->Get(id).value();
    EXPECT_TRUE(s.Find(StoredCodec::kKeyBlock)->unavailable.empty()) << s.Find(StoredCodec::kKeyBlock)->unavailable;
    EXPECT_TRUE(absl::StrContains(s.Find(StoredCodec::kOriginal)->unavailable, "missing"));
    const absl::Status load = store->LoadOriginal(id).status();
    EXPECT_EQ(load.code(), absl::StatusCode::kFailedPrecondition) << load;
    EXPECT_TRUE(absl::StrContains(load.message(), "unavailable")) << load;
  }
}

// Quotas are counted per owner in the catalog's write transaction: studies and stored bytes.
TEST_P(StudyStoreTest, QuotasBoundWhatAnOwnerAdds) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  const Study small = Phantom({8, 8, 4, 1}, 9);
  AddOptions a{"owner-a", StudyQuota{2, 0}};
  ASSERT_TRUE(store->Add(small, "a1", a).ok());
  auto a2 = store->Add(small, "a2", a);
  ASSERT_TRUE(a2.ok());
  auto a3 = store->Add(small, "a3", a);
  EXPECT_EQ(a3.status().code(), absl::StatusCode::kResourceExhausted) << a3.status();
  EXPECT_TRUE(absl::StrContains(a3.status().message(), "at most 2")) << a3.status();
  // Another owner is counted apart; no quota, no limit.
  ASSERT_TRUE(store->Add(small, "b1", AddOptions{"owner-b", StudyQuota{1, 0}}).ok());
  ASSERT_TRUE(store->Add(small, "free", AddOptions{"owner-a", StudyQuota{}}).ok());
  const OwnerUsage used = store->Usage("owner-a").value();
  EXPECT_EQ(used.studies, 3);
  EXPECT_EQ(used.bytes, 3 * a2->encodings[0].bytes);
  EXPECT_EQ(store->Get(a2->id)->owner, "owner-a");
  // Bytes: every encoding of the owner's studies counts.
  StoredEncoding e;
  e.codec = StoredCodec::kEsw;
  ASSERT_TRUE(store->AddEncoding(a2->id, e, std::string(5000, 'e')).ok());
  EXPECT_EQ(store->Usage("owner-a")->bytes, used.bytes + 5000);
  const uint64_t one = a2->encodings[0].bytes;
  auto over = store->Add(small, "c", AddOptions{"owner-c", StudyQuota{0, one - 1}});
  EXPECT_EQ(over.status().code(), absl::StatusCode::kResourceExhausted) << over.status();
  EXPECT_TRUE(store->Add(small, "c", AddOptions{"owner-c", StudyQuota{0, one}}).ok());
  // A refused add leaves nothing behind.
  size_t dirs = 0;
  for (const auto& d : fs::directory_iterator(dir.path() + "/studies")) dirs += d.is_directory();
  EXPECT_EQ(dirs, store->List()->size());
}

// A version 1 catalog (fixed file names, no owners) is upgraded in place and reads on.
TEST(StudyStoreSqlite, VersionOneCatalogIsUpgradedAndItsFilesStillRead) {
  testing::ScopedTempDir dir;
  std::string id;
  {
    auto store = OpenSqliteStore(dir.path());
    id = store->Add(Phantom({6, 5, 4, 1}, 3), "old").value().id;
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    const StoredEncoding added = store->AddEncoding(id, e, "old esw bytes").value();
    // As a version 1 store named it.
    fs::rename(added.path, dir.path() + "/studies/" + id + "/esw.esw");
  }
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir.path() + "/catalog.sqlite").c_str(), &db), SQLITE_OK);
    const char* downgrade =
        "UPDATE encodings SET file = 'esw.esw' WHERE codec = 'esw';"
        "DROP INDEX studies_by_owner; ALTER TABLE studies DROP COLUMN owner;"
        "ALTER TABLE encodings DROP COLUMN unavailable; PRAGMA user_version=1;";
    char* err = nullptr;
    ASSERT_EQ(sqlite3_exec(db, downgrade, nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
    sqlite3_close(db);
  }
  auto store = OpenSqliteStore(dir.path());
  ASSERT_TRUE(store);
  auto s = store->Get(id);
  ASSERT_TRUE(s.ok()) << s.status();
  const StoredEncoding* e = s->Find(StoredCodec::kEsw);
  ASSERT_NE(e, nullptr);
  EXPECT_EQ(e->FileName(), "esw.esw");
  EXPECT_TRUE(e->unavailable.empty()) << e->unavailable;
  EXPECT_EQ(testing::ReadBytes(e->path), "old esw bytes");
  EXPECT_EQ(s->owner, "");
  // A new encode takes a generation name and removes the old file.
  StoredEncoding again;
  again.codec = StoredCodec::kEsw;
  ASSERT_TRUE(store->AddEncoding(id, again, "new").ok());
  EXPECT_FALSE(fs::exists(dir.path() + "/studies/" + id + "/esw.esw"));
}

TEST(StudyStoreSqlite, CatalogOfANewerSchemaIsRefused) {
  testing::ScopedTempDir dir;
  { ASSERT_TRUE(OpenSqliteStore(dir.path())); }
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir.path() + "/catalog.sqlite").c_str(), &db), SQLITE_OK);
    int version = -1;
    sqlite3_exec(
        db, "PRAGMA user_version",
        [](void* v, int, char** values, char**) {
          *static_cast<int*>(v) = std::atoi(values[0]);
          return 0;
        },
        &version, nullptr);
    EXPECT_EQ(version, 2);
    ASSERT_EQ(sqlite3_exec(db, "PRAGMA user_version=99", nullptr, nullptr, nullptr), SQLITE_OK);
    sqlite3_close(db);
  }
  auto s = StudyStore::Open(dir.path());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kFailedPrecondition) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "99")) << s.status();
}

TEST_P(StudyStoreTest, EmptyStudyIsRefused) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  EXPECT_EQ(store->Add(Study(), "empty").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(store->List()->empty());
  EXPECT_TRUE(fs::is_empty(dir.path() + "/studies"));
}

}  // namespace
}  // namespace voxcast
