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




// A phantom of one patient's series: identity as a DICOM series carries it.
Study Identified(uint32_t seed, const std::string& patient, const std::string& study_uid, const std::string& modality,
                 const std::string& date) {
  Study s = Phantom({6, 5, 4, 1}, seed);
  s.patient_id = patient;
  s.patient_name = patient + "^Name";
  s.study_uid = study_uid;
  s.series_uid = absl::StrCat(study_uid, ".", seed);
  s.modality = modality;
  s.study_date = date;
  s.study_time = "093000";
  s.study_description = "study of " + patient;
  s.series_description = absl::StrCat("series ", seed);
  s.body_part_examined = "CHEST";
  s.accession_number = absl::StrCat("A", seed);
  return s;
}

// The studies under the store's objects: their directories.
size_t StudyDirectories(const std::string& root) {
  size_t n = 0;
  for (const auto& d : fs::directory_iterator(root + "/studies")) n += d.is_directory();
  return n;
}

// What the catalogs of schema 3 add to a schema 2 one, dropped again (SQLite and PostgreSQL
// both take this): a catalog as the previous server left it.
constexpr char kDowngradeTo2[] =
    "DROP INDEX studies_by_series; ALTER TABLE studies DROP COLUMN content_hash; ALTER TABLE studies DROP COLUMN "
    "patient_id; ALTER TABLE studies DROP COLUMN patient_name; ALTER TABLE studies DROP COLUMN study_uid; ALTER TABLE "
    "studies DROP COLUMN series_uid; ALTER TABLE studies DROP COLUMN study_date; ALTER TABLE studies DROP COLUMN "
    "study_time; ALTER TABLE studies DROP COLUMN study_description; ALTER TABLE studies DROP COLUMN "
    "series_description; ALTER TABLE studies DROP COLUMN body_part_examined; ALTER TABLE studies DROP COLUMN "
    "accession_number;";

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

// Every identity field and the content hash are catalog columns: they come back from Get
// and List, and after the store is opened again, whatever the original's file keeps.
TEST_P(StudyStoreTest, IdentitySurvivesReopen) {
  testing::ScopedTempDir dir;
  Study in = Identified(1, "PAT-1", "1.2.3", "CT", "20200102");
  in.patient_name = "M\xfcller^J\xf6rg";  // ISO 8859-1 bytes, as a careless writer leaves them
  in.study_description = "line\nbreak";
  std::string id, hash;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    auto added = store->Add(in, "identified");
    ASSERT_TRUE(added.ok()) << added.status();
    id = added->id;
    hash = added->content_hash;
    EXPECT_EQ(hash.size(), 64u);
    EXPECT_EQ(hash.find_first_not_of("0123456789abcdef"), std::string::npos) << hash;
    EXPECT_FALSE(added->existing);
    // No series UID, no hash: nothing would ever be compared with it.
    Study plain = Phantom({6, 5, 4, 1}, 1);
    EXPECT_EQ(store->Add(plain, "plain")->content_hash, "");
  }
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  for (const StoredStudy& s : {store->Get(id).value(), store->List().value().at(0)}) {
    EXPECT_EQ(s.id, id);
    EXPECT_EQ(s.modality, "CT");
    EXPECT_EQ(s.patient_id, "PAT-1");
    EXPECT_EQ(s.patient_name, "M\xc3\xbcller^J\xc3\xb6rg") << "stored as UTF-8";
    EXPECT_EQ(s.study_uid, "1.2.3");
    EXPECT_EQ(s.series_uid, "1.2.3.1");
    EXPECT_EQ(s.study_date, "20200102");
    EXPECT_EQ(s.study_time, "093000");
    EXPECT_EQ(s.study_description, "line break");
    EXPECT_EQ(s.series_description, "series 1");
    EXPECT_EQ(s.body_part_examined, "CHEST");
    EXPECT_EQ(s.accession_number, "A1");
    EXPECT_EQ(s.content_hash, hash);
    EXPECT_FALSE(s.existing);
  }
}

// List's filters, each alone and combined, with the page token's "created after"; date
// bounds are inclusive, and a study without a date is outside every range.
TEST_P(StudyStoreTest, ListFiltersByPatientStudyModalityAndDates) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  std::vector<std::string> ids;
  for (const Study& s : {Identified(1, "P1", "1.1", "CT", "20200101"), Identified(2, "P1", "1.1", "MR", "20200101"),
                         Identified(3, "P1", "1.2", "CT", "20200315"), Identified(4, "P2", "2.1", "CT", "20201231"),
                         Identified(5, "P2", "2.1", "MR", ""), Identified(6, "P3", "3.1", "CT", "20210101")}) {
    ids.push_back(store->Add(s, s.series_description).value().id);
  }
  auto list = [&](const StudyFilter& f) {
    std::vector<std::string> got;
    auto v = store->List(f);
    EXPECT_TRUE(v.ok()) << v.status();
    if (v.ok()) {
      for (const StoredStudy& s : *v) got.push_back(s.id);
    }
    return got;
  };
  auto pick = [&](std::initializer_list<int> which) {
    std::vector<std::string> out;
    for (int i : which) out.push_back(ids[i]);
    return out;
  };
  EXPECT_EQ(list({}), ids);
  EXPECT_EQ(list({.patient_id = "P1"}), pick({0, 1, 2}));
  EXPECT_EQ(list({.patient_id = "P"}), pick({})) << "exact, not a prefix";
  EXPECT_EQ(list({.study_uid = "2.1"}), pick({3, 4}));
  EXPECT_EQ(list({.modality = "MR"}), pick({1, 4}));
  EXPECT_EQ(list({.study_date_from = "20200101", .study_date_to = "20200101"}), pick({0, 1})) << "one day, both ends";
  EXPECT_EQ(list({.study_date_from = "20200316"}), pick({3, 5}));
  EXPECT_EQ(list({.study_date_to = "20200315"}), pick({0, 1, 2})) << "the undated study is outside";
  EXPECT_EQ(list({.study_date_from = "20200315", .study_date_to = "20201231"}), pick({2, 3}));
  EXPECT_EQ(list({.patient_id = "P1", .modality = "CT"}), pick({0, 2}));
  EXPECT_EQ(list({.patient_id = "P2", .study_uid = "2.1", .modality = "CT", .study_date_to = "20211231"}), pick({3}));
  EXPECT_EQ(list({.patient_id = "P2", .modality = "PT"}), pick({}));
  // After a creation time, as a page token says.
  const int64_t second = store->Get(ids[1])->created_unix_ms;
  EXPECT_EQ(list({.modality = "CT", .created_after_unix_ms = second}), pick({2, 3, 5}));
  // A value is data, never SQL.
  EXPECT_EQ(list({.patient_id = "P1' OR '1'='1"}), pick({}));
  EXPECT_EQ(list({.modality = "CT') OR ('1'='1"}), pick({}));
}

// A series stored again for the same owner, with the same voxels, is the stored study:
// flagged `existing`, and nothing new is written. Other voxels under the same series UID,
// another owner, or an add that does not ask, store a new study.
TEST_P(StudyStoreTest, ReuseSameSeriesReturnsTheStoredStudy) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  const Study series = Identified(7, "P7", "7.7", "CT", "20220202");
  AddOptions reuse{"owner-a", StudyQuota{}, true, {{"note.txt", "first"}}};
  auto first = store->Add(series, "first", reuse);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_FALSE(first->existing);
  reuse.derived = {{"note.txt", "second"}};
  auto again = store->Add(series, "again", reuse);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_TRUE(again->existing);
  EXPECT_EQ(again->id, first->id);
  EXPECT_EQ(again->name, "first") << "the stored study, as stored";
  EXPECT_EQ(again->encodings.size(), 1u);
  EXPECT_EQ(store->List()->size(), 1u);
  EXPECT_EQ(StudyDirectories(dir.path()), 1u);
  EXPECT_EQ(store->objects().Get(DerivedKey(first->id, "note.txt")).value(), "first") << "nothing was written";
  EXPECT_TRUE(!fs::exists(dir.path() + "/uploads") || fs::is_empty(dir.path() + "/uploads"));
  EXPECT_FALSE(store->Get(first->id)->existing) << "a flag of the answer, not of the row";

  // The same series UID over other voxels: another study.
  Study edited = series;
  edited.Frame<uint16_t>(0)[5] ^= 1;
  auto other = store->Add(edited, "edited", reuse);
  ASSERT_TRUE(other.ok()) << other.status();
  EXPECT_FALSE(other->existing);
  EXPECT_NE(other->id, first->id);
  EXPECT_NE(other->content_hash, first->content_hash);
  // Another owner stores its own copy; an add that does not ask for reuse stores anyway.
  auto theirs = store->Add(series, "theirs", AddOptions{"owner-b", StudyQuota{}, true});
  ASSERT_TRUE(theirs.ok());
  EXPECT_FALSE(theirs->existing);
  auto plain = store->Add(series, "plain", AddOptions{"owner-a"});
  ASSERT_TRUE(plain.ok());
  EXPECT_FALSE(plain->existing);
  EXPECT_EQ(plain->content_hash, first->content_hash);
  // The oldest equal one is what a later reuse finds.
  EXPECT_EQ(store->Add(series, "third", reuse)->id, first->id);
  // A quota that is full does not refuse what stores nothing.
  EXPECT_EQ(store->Add(series, "full", AddOptions{"owner-b", StudyQuota{1, 0}, true})->id, theirs->id);
  EXPECT_EQ(store->List()->size(), 4u);
  EXPECT_EQ(StudyDirectories(dir.path()), 4u);
}

// A stored copy whose original cannot be read is no answer: the series is stored anew.
TEST_P(StudyStoreTest, ReuseSkipsAStudyWhoseOriginalIsUnavailable) {
  testing::ScopedTempDir dir;
  const Study series = Identified(8, "P8", "8.8", "MR", "");
  const AddOptions reuse{"", StudyQuota{}, true};
  std::string broken;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    broken = store->Add(series, "broken", reuse).value().id;
  }
  fs::resize_file(dir.path() + "/studies/" + broken + "/original.nrrd", 10);
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  ASSERT_FALSE(store->Get(broken)->Find(StoredCodec::kOriginal)->unavailable.empty());
  auto fresh = store->Add(series, "fresh", reuse);
  ASSERT_TRUE(fresh.ok()) << fresh.status();
  EXPECT_FALSE(fresh->existing);
  EXPECT_NE(fresh->id, broken);
  EXPECT_EQ(store->Add(series, "again", reuse)->id, fresh->id);
}

// Adds of one series racing each other store it once (the catalog decides inside its write
// transaction); every caller gets that study, and the losers' files are gone.
TEST_P(StudyStoreTest, ConcurrentAddsOfOneSeriesStoreItOnce) {
  testing::ScopedTempDir dir;
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  const Study series = Identified(9, "P9", "9.9", "CT", "20230303");
  constexpr int kThreads = 6;
  std::vector<std::string> ids(kThreads);
  std::vector<int> existing(kThreads, -1);
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      auto s = store->Add(series, absl::StrCat("t", t), AddOptions{"", StudyQuota{}, true});
      if (!s.ok()) return;
      ids[t] = s->id;
      existing[t] = s->existing;
    });
  }
  for (auto& th : threads) th.join();
  ASSERT_EQ(store->List()->size(), 1u);
  const std::string id = store->List()->at(0).id;
  int stored = 0;
  for (int t = 0; t < kThreads; ++t) {
    EXPECT_EQ(ids[t], id) << t;
    stored += existing[t] == 0;
  }
  EXPECT_EQ(stored, 1);
  EXPECT_EQ(StudyDirectories(dir.path()), 1u);
}

// Derived artefacts go in with the original, before the row, and stay: the sweep at open
// keeps what is not an encoding's.
TEST_P(StudyStoreTest, DerivedArtefactsArePutWithTheOriginal) {
  testing::ScopedTempDir dir;
  std::string id;
  {
    auto store = OpenStore(dir.path());
    ASSERT_TRUE(store);
    id = store->Add(Phantom({5, 5, 3, 1}, 11), "with", AddOptions{"", StudyQuota{}, false, {{"a.png", "PNG!"}}})
             .value()
             .id;
    EXPECT_EQ(store->objects().Get(DerivedKey(id, "a.png")).value(), "PNG!");
    // A name that is not a key is refused, and leaves nothing.
    auto bad = store->Add(Phantom({5, 5, 3, 1}, 12), "bad", AddOptions{"", StudyQuota{}, false, {{"../x", "no"}}});
    EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument) << bad.status();
    EXPECT_EQ(StudyDirectories(dir.path()), 1u);
  }
  auto store = OpenStore(dir.path());
  ASSERT_TRUE(store);
  EXPECT_EQ(store->objects().Get(DerivedKey(id, "a.png")).value(), "PNG!");
}

// A version 2 catalog (the previous server's) is upgraded in place: its rows read, with
// empty identities and no hash (so never reused), and new rows keep theirs.
TEST(StudyStoreSqlite, VersionTwoCatalogIsUpgradedAndItsRowsStillRead) {
  testing::ScopedTempDir dir;
  std::string old_id;
  {
    auto store = OpenSqliteStore(dir.path());
    old_id = store->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "old").value().id;
  }
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir.path() + "/catalog.sqlite").c_str(), &db), SQLITE_OK);
    char* err = nullptr;
    ASSERT_EQ(sqlite3_exec(db, (std::string(kDowngradeTo2) + "PRAGMA user_version=2;").c_str(), nullptr, nullptr, &err),
              SQLITE_OK)
        << (err ? err : "");
    sqlite3_close(db);
  }
  auto store = OpenSqliteStore(dir.path());
  ASSERT_TRUE(store);
  auto old = store->Get(old_id);
  ASSERT_TRUE(old.ok()) << old.status();
  EXPECT_EQ(old->name, "old");
  EXPECT_EQ(old->modality, "CT") << "a column since version 1";
  EXPECT_EQ(old->patient_id, "");
  EXPECT_EQ(old->content_hash, "");
  EXPECT_TRUE(store->LoadOriginal(old_id).ok());
  const AddOptions reuse{"", StudyQuota{}, true};
  auto added = store->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "new", reuse);
  ASSERT_TRUE(added.ok()) << added.status();
  EXPECT_FALSE(added->existing) << "a row without a hash is never reused";
  EXPECT_EQ(store->List(StudyFilter{.patient_id = "P1"})->size(), 1u);
  EXPECT_EQ(store->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "again", reuse)->id, added->id);
}

// The same for PostgreSQL, from version 2 and from version 1 (the upgrades run one after
// the other in the schema transaction).
TEST(StudyStorePgUpgrade, OlderDatabasesAreUpgradedAndTheirRowsStillRead) {
  for (const int from : {2, 1}) {
    SCOPED_TRACE(absl::StrCat("from version ", from));
    std::string why;
    StoreOptions options;
    options.catalog_url = pg_test::NewDatabase(&why);
    if (options.catalog_url.empty()) GTEST_SKIP() << "PostgreSQL tests skipped: " << why;
    testing::ScopedTempDir dir;
    std::string old_id;
    {
      auto store = StudyStore::Open(dir.path(), options);
      ASSERT_TRUE(store.ok()) << store.status();
      old_id = (*store)->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "old").value().id;
    }
    std::string downgrade = absl::StrCat(kDowngradeTo2, "UPDATE voxcast_schema SET version = 2;");
    if (from == 1) {
      absl::StrAppend(&downgrade, "DROP INDEX studies_by_owner; ALTER TABLE studies DROP COLUMN owner; ",
                      "ALTER TABLE encodings DROP COLUMN unavailable; UPDATE voxcast_schema SET version = 1;");
    }
    ASSERT_EQ(pg_test::Exec(options.catalog_url, downgrade), "");
    auto store = StudyStore::Open(dir.path(), options);
    ASSERT_TRUE(store.ok()) << store.status();
    auto old = (*store)->Get(old_id);
    ASSERT_TRUE(old.ok()) << old.status();
    EXPECT_EQ(old->name, "old");
    EXPECT_EQ(old->patient_id, "");
    EXPECT_EQ(old->owner, "");
    const AddOptions reuse{"", StudyQuota{}, true};
    auto added = (*store)->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "new", reuse);
    ASSERT_TRUE(added.ok()) << added.status();
    EXPECT_FALSE(added->existing);
    EXPECT_EQ((*store)->Add(Identified(1, "P1", "1.1", "CT", "20200101"), "again", reuse)->id, added->id);
    EXPECT_EQ((*store)->List(StudyFilter{.patient_id = "P1"})->size(), 1u);
    ASSERT_EQ(pg_test::Exec(options.catalog_url, "DO $$ BEGIN IF (SELECT MAX(version) FROM voxcast_schema) <> 3 THEN "
                                                 "RAISE EXCEPTION 'not version 3'; END IF; END $$"),
              "");
  }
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
    const std::string downgrade = absl::StrCat(kDowngradeTo2,
        "UPDATE encodings SET file = 'esw.esw' WHERE codec = 'esw';"
        "DROP INDEX studies_by_owner; ALTER TABLE studies DROP COLUMN owner;"
        "ALTER TABLE encodings DROP COLUMN unavailable; PRAGMA user_version=1;");
    char* err = nullptr;
    ASSERT_EQ(sqlite3_exec(db, downgrade.c_str(), nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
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
    EXPECT_EQ(version, 3);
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
