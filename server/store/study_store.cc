// StudyStore over an object store and a catalog (study_store.h, object_store.h, catalog.h).
//
// This file owns the objects; the catalog (SQLite or PostgreSQL) owns the rows. Object I/O
// happens outside the catalog's connection lock: a large Add does not stall Get and List.
//
// Crash safety, step by step (each Put replaces an object whole: object_store.h):
//   Add:         write the NRRD to ROOT/uploads/.tmp-original-* -> put it as
//                studies/ID/original.nrrd (a durable rename for files) -> commit the rows.
//                A crash before the commit leaves objects without a row: the sweep removes
//                them.
//   AddEncoding: put studies/ID/CODEC-GENERATION.EXT, a name no row has used -> commit the
//                row (the old row of that codec is replaced in the same transaction) ->
//                remove the old row's object and its derived/STEM.* artefacts. A failed
//                commit removes the new object; a crash before the commit leaves the old row
//                and object as they were and an unreferenced new object, a crash after it the
//                new row and object and an unreferenced old one: the sweep removes those.
//   Delete:      commit the row's removal -> remove studies/ID/. A crash in between leaves
//                orphan objects: the sweep removes them.
//
// The sweep of leftovers: with SQLite only an opener alone on the root (an exclusive flock)
// sweeps, and then everything; with PostgreSQL the objects are shared by replicas on several
// machines, which flock cannot see, so one replica at a time sweeps (an advisory lock) and
// only what is older than kSharedSweepAge, which no write in progress is.
#include "server/store/study_store.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <set>
#include <utility>

#include <nlohmann/json.hpp>
#include <openssl/evp.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/store/catalog.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;
using store_internal::Catalog;
using store_internal::ErrnoStatus;
using store_internal::FileExtensionOf;
using store_internal::FileNameOf;
using store_internal::FileStemOf;
using store_internal::LooksLikeEncodingFile;
using store_internal::NoSuchStudy;

const char* StoredCodecName(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return "original";
    case StoredCodec::kEsw: return "esw";
    case StoredCodec::kKeyBlock: return "keyblock";
  }
  return "?";
}

const StoredEncoding* StoredStudy::Find(StoredCodec codec) const {
  for (const StoredEncoding& e : encodings) {
    if (e.codec == codec) return &e;
  }
  return nullptr;
}

const StoredEncoding* StoredStudy::Newest(bool compressed_only) const {
  // `encodings` is in creation order after the original: the last compressed one is newest.
  for (auto it = encodings.rbegin(); it != encodings.rend(); ++it) {
    if (it->codec != StoredCodec::kOriginal && it->unavailable.empty()) return &*it;
  }
  return compressed_only ? nullptr : Find(StoredCodec::kOriginal);
}

std::string StoredEncoding::FileName() const {
  if (key.empty()) return store_internal::FileNameOf(codec);
  return key.substr(key.rfind('/') + 1);
}

absl::Status CheckAvailable(const std::string& study_id, const StoredEncoding& e) {
  if (e.unavailable.empty()) return absl::OkStatus();
  return absl::FailedPreconditionError(absl::StrCat("study ", study_id, ": its ", StoredCodecName(e.codec),
                                                    " encoding is unavailable (", e.unavailable, ")"));
}

std::string DerivedKeyOf(const std::string& study_id, const StoredEncoding& e, const std::string& suffix) {
  std::string stem = e.FileName();
  if (const size_t dot = stem.rfind('.'); dot != std::string::npos) stem.resize(dot);
  return DerivedKey(study_id, stem + suffix);
}

absl::Status CheckQuota(const OwnerUsage& used, uint64_t adding, const StudyQuota& quota) {
  if (quota.max_studies > 0 && used.studies + 1 > quota.max_studies) {
    return absl::ResourceExhaustedError(absl::StrCat("quota: this token's studies number ", used.studies,
                                                     "; it may own at most ", quota.max_studies,
                                                     " (studies= in the tokens file)"));
  }
  if (quota.max_bytes > 0 && used.bytes + adding > quota.max_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat("quota: this token's studies hold ", used.bytes, " bytes and this one ",
                                                     adding, "; it may own at most ", quota.max_bytes,
                                                     " (bytes= in the tokens file)"));
  }
  return absl::OkStatus();
}

namespace store_internal {

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::string FileStemOf(StoredCodec c) { return StoredCodecName(c); }

std::string FileExtensionOf(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return ".nrrd";
    case StoredCodec::kEsw: return ".esw";
    case StoredCodec::kKeyBlock: return ".kbk";
  }
  return ".unknown";
}

std::string FileNameOf(StoredCodec c) { return FileStemOf(c) + FileExtensionOf(c); }

bool LooksLikeEncodingFile(const std::string& name) {
  for (StoredCodec c : {StoredCodec::kEsw, StoredCodec::kKeyBlock}) {
    if (name == FileNameOf(c)) return true;
    if (absl::StartsWith(name, FileStemOf(c) + "-") && absl::EndsWith(name, FileExtensionOf(c))) return true;
  }
  return false;
}


bool ParseCodec(const std::string& name, StoredCodec& out) {
  for (StoredCodec c : {StoredCodec::kOriginal, StoredCodec::kEsw, StoredCodec::kKeyBlock}) {
    if (name == StoredCodecName(c)) {
      out = c;
      return true;
    }
  }
  return false;
}

absl::Status NoSuchStudy(const std::string& id) {
  return absl::NotFoundError(absl::StrCat("study '", id, "' not found"));
}

std::string ParamsToJson(const std::map<std::string, std::string>& params) { return nlohmann::json(params).dump(); }

absl::Status ParamsFromJson(const std::string& json, absl::string_view what, std::map<std::string, std::string>& out) {
  const nlohmann::json params = nlohmann::json::parse(json, nullptr, /*allow_exceptions=*/false);
  if (!params.is_object()) return absl::DataLossError(absl::StrCat(what, " are not a JSON object"));
  for (const auto& [k, v] : params.items()) out[k] = v.is_string() ? v.get<std::string>() : v.dump();
  return absl::OkStatus();
}

absl::StatusOr<StoredStudy> StudyFromRow(const Row& row, absl::string_view catalog) {
  StoredStudy s;
  s.id = row.Text(0);
  s.name = row.Text(1);
  s.dims = {row.Int(2), row.Int(3), row.Int(4), row.Int(5)};
  s.spacing = {row.Real(6), row.Real(7), row.Real(8)};
  absl::StatusOr<VoxelType> type = ParseVoxelType(row.Text(9));
  if (!type.ok()) return absl::DataLossError(absl::StrCat(catalog, ": study ", s.id, ": ", type.status().message()));
  s.type = *type;
  s.bits_stored = static_cast<int>(row.Int(10));
  s.min = row.Real(11);
  s.max = row.Real(12);
  s.original_bytes = static_cast<uint64_t>(row.Int(13));
  s.created_unix_ms = row.Int(14);
  s.owner = row.Text(15);
  s.content_hash = row.Text(16);
  const auto identity = IdentityFields(s);
  for (size_t i = 0; i < identity.size(); ++i) *identity[i] = row.Text(kFirstIdentityColumn + static_cast<int>(i));
  return s;
}

absl::StatusOr<StoredEncoding> EncodingFromRow(const Row& row, const std::string& study_id, absl::string_view catalog) {
  StoredEncoding e;
  const std::string codec = row.Text(1);
  if (!ParseCodec(codec, e.codec)) {
    return absl::DataLossError(absl::StrCat(catalog, ": study ", study_id, ": unknown codec '", codec, "'"));
  }
  VOXCAST_RETURN_IF_ERROR(ParamsFromJson(
      row.Text(2), absl::StrCat(catalog, ": study ", study_id, ": params of its ", codec, " encoding"), e.params));
  e.key = absl::StrCat("studies/", study_id, "/", row.Text(3));
  e.bytes = static_cast<uint64_t>(row.Int(4));
  e.compression_ratio = row.Real(5);
  e.psnr_range_db = row.Real(6);
  e.max_abs_err = row.Real(7);
  e.created_unix_ms = row.Int(8);
  e.unavailable = row.Text(9);
  return e;
}

}  // namespace store_internal

namespace {

// SHA-256, as 64 hex digits, of the dims (x, y, z, t as 64-bit little-endian), the voxel
// type's name and every frame's bytes: equal for two studies exactly when their voxels are
// (SHA-256 has no known collisions). OpenSSL's SHA-256 uses the CPU's SHA extensions where
// there are some.
std::string ContentHash(const Study& study) {
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr);
  for (int64_t d : {study.dims().x, study.dims().y, study.dims().z, study.dims().t}) {
    unsigned char le[8];
    for (int i = 0; i < 8; ++i) le[i] = static_cast<unsigned char>(static_cast<uint64_t>(d) >> (8 * i));
    EVP_DigestUpdate(ctx, le, sizeof(le));
  }
  const absl::string_view type = VoxelTypeName(study.type());
  EVP_DigestUpdate(ctx, type.data(), type.size());
  for (int64_t t = 0; t < study.dims().t; ++t) {
    const std::span<const std::byte> frame = study.FrameBytesView(t);
    EVP_DigestUpdate(ctx, frame.data(), frame.size());
  }
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  EVP_DigestFinal_ex(ctx, md, &len);
  EVP_MD_CTX_free(ctx);
  static constexpr char kHex[] = "0123456789abcdef";
  std::string hex;
  for (unsigned int i = 0; i < len; ++i) {
    hex += kHex[md[i] >> 4];
    hex += kHex[md[i] & 15];
  }
  return hex;
}

// Names of files being written; the sweep removes whatever still carries it.
constexpr char kTmpPrefix[] = ".tmp-";
constexpr char kLockFile[] = ".lock";
// With a shared catalog, leftovers younger than this may be another replica's write in
// progress (an Add, an encode, an upload): the sweep leaves them.
constexpr auto kSharedSweepAge = std::chrono::hours(1);

// Ids the store hands out are [0-9a-f]; anything that could leave studies/ is refused
// before it reaches a path.
bool IsWellFormedId(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-')) return false;
  }
  return true;
}

absl::Status Annotate(const absl::Status& s, absl::string_view prefix) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat(prefix, ": ", s.message()));
}

template <typename T>
absl::StatusOr<T> Annotate(absl::StatusOr<T> v, absl::string_view prefix) {
  if (v.ok()) return v;
  return Annotate(v.status(), prefix);
}

// `s`, prefixed by `prefix` unless its message already names study `id`.
absl::Status AboutStudy(const absl::Status& s, const std::string& id, absl::string_view prefix) {
  if (s.ok() || absl::StrContains(s.message(), id)) return s;
  return Annotate(s, prefix);
}

// The newest modification time (Unix ms) of `p` and, for a directory, of everything under
// it (a write in progress deep in an upload touches only its own directory).
int64_t NewestMtimeMs(const fs::path& p) {
  std::error_code ec;
  auto to_ms = [](fs::file_time_type t) {
    return std::chrono::duration_cast<std::chrono::milliseconds>(
               (t - fs::file_time_type::clock::now() + std::chrono::system_clock::now()).time_since_epoch())
        .count();
  };
  fs::file_time_type newest = fs::last_write_time(p, ec);
  if (ec) return std::numeric_limits<int64_t>::max();  // cannot tell: treat as fresh
  if (fs::is_directory(fs::symlink_status(p, ec))) {
    for (auto it = fs::recursive_directory_iterator(p, ec); !ec && it != fs::recursive_directory_iterator();
         it.increment(ec)) {
      const fs::file_time_type t = fs::last_write_time(it->path(), ec);
      if (ec) return std::numeric_limits<int64_t>::max();
      newest = std::max(newest, t);
    }
  }
  return to_ms(newest);
}

class ObjectStudyStore final : public StudyStore {
 public:
  ObjectStudyStore(std::string root, std::unique_ptr<Catalog> catalog, std::unique_ptr<ObjectStore> objects,
                   int lock_fd, StoreOptions options)
      : StudyStore(std::move(root)),
        catalog_(std::move(catalog)),
        objects_(std::move(objects)),
        lock_fd_(lock_fd),
        options_(std::move(options)) {}
  ~ObjectStudyStore() override {
    catalog_.reset();
    if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
  }

  Catalog& catalog() { return *catalog_; }
  ObjectStore& objects() const override { return *objects_; }

  // Removes what a crash can leave behind: temporaries, objects of studies without a row,
  // encoding objects (and their derived artefacts) no row names, the upload scratch folder;
  // then checks every row against its object (VerifyRows). `min_age` > 0: only what was
  // last modified longer ago than that is removed (the objects are shared with writers
  // elsewhere).
  absl::Status Clean(std::chrono::milliseconds min_age) {
    // The rows first, then the objects: every row seen has its object in place before the
    // listing starts (a row commits after its object is put).
    VOXCAST_ASSIGN_OR_RETURN(std::vector<StoredStudy> rows, catalog_->Find(StudyFilter()));
    std::map<std::string, std::set<std::string>> files;  // study -> files its rows name
    for (const StoredStudy& st : rows) {
      auto& f = files[st.id];
      for (const StoredEncoding& e : st.encodings) f.insert(e.FileName());
    }
    const int64_t cutoff = store_internal::NowUnixMs() - min_age.count();
    auto stale = [&](int64_t modified_ms) { return min_age.count() == 0 || modified_ms < cutoff; };
    std::error_code ec;
    const fs::path uploads = fs::path(root_) / "uploads";
    if (min_age.count() == 0) {
      fs::remove_all(uploads, ec);
      if (ec) return absl::InternalError(absl::StrCat(uploads.string(), ": cannot remove: ", ec.message()));
    } else {
      for (const fs::directory_entry& e : fs::directory_iterator(uploads, ec)) {
        if (stale(NewestMtimeMs(e.path()))) fs::remove_all(e.path(), ec);
      }
      ec.clear();
    }
    for (const fs::directory_entry& e : fs::directory_iterator(root_, ec)) {
      const std::string n = e.path().filename().string();
      if (absl::StartsWith(n, kTmpPrefix) && stale(NewestMtimeMs(e.path()))) fs::remove_all(e.path(), ec);
    }
    // Group the objects by study: studies/ID/...
    VOXCAST_ASSIGN_OR_RETURN(std::vector<ObjectInfo> objects, objects_->List("studies/"));
    std::map<std::string, std::vector<const ObjectInfo*>> by_study;
    for (const ObjectInfo& o : objects) {
      const absl::string_view rest = absl::string_view(o.key).substr(8);
      const size_t slash = rest.find('/');
      if (slash == absl::string_view::npos) {  // a stray object straight under studies/
        if (stale(o.modified_unix_ms)) VOXCAST_RETURN_IF_ERROR(objects_->Delete(o.key));
        continue;
      }
      by_study[std::string(rest.substr(0, slash))].push_back(&o);
    }
    std::map<std::string, const ObjectInfo*> present;  // key -> object, of studies with rows
    for (const auto& [id, list] : by_study) {
      auto row = files.find(id);
      if (row == files.end()) {  // a study whose row never committed, or was deleted
        int64_t newest = 0;
        for (const ObjectInfo* o : list) newest = std::max(newest, o->modified_unix_ms);
        if (stale(newest)) VOXCAST_RETURN_IF_ERROR(objects_->DeletePrefix(absl::StrCat("studies/", id, "/")));
        continue;
      }
      std::set<std::string> stems;  // of the files the rows name
      for (const std::string& f : row->second) stems.insert(f.substr(0, f.rfind('.')));
      for (const ObjectInfo* o : list) {
        const std::string name = o->key.substr(9 + id.size());
        const std::string base = name.substr(name.rfind('/') + 1);
        bool unreferenced = false;
        if (name.find('/') == std::string::npos) {
          // An encoding no row names: a newer one's, written by a call that crashed or whose
          // commit failed, or an older one's that a crash left after the switch.
          unreferenced = LooksLikeEncodingFile(name) && !row->second.count(name);
        } else if (absl::StartsWith(name, "derived/")) {
          // An artefact of such an encoding (named after its stem).
          const std::string stem = base.substr(0, base.find('.'));
          unreferenced = (absl::StartsWith(stem, FileStemOf(StoredCodec::kEsw) + "-") ||
                          absl::StartsWith(stem, FileStemOf(StoredCodec::kKeyBlock) + "-")) &&
                         !stems.count(stem);
        }
        if ((absl::StartsWith(base, kTmpPrefix) || unreferenced) && stale(o->modified_unix_ms)) {
          VOXCAST_RETURN_IF_ERROR(objects_->Delete(o->key));
        } else {
          present[o->key] = o;
        }
      }
    }
    // Files: study directories left empty (a crash before their first file) have no objects
    // to list.
    const std::string studies = objects_->LocalPath("studies");
    if (!studies.empty()) {
      for (const fs::directory_entry& e : fs::directory_iterator(studies, ec)) {
        const std::string n = e.path().filename().string();
        if (!files.count(n) && !by_study.count(n) && e.is_directory(ec) && fs::is_empty(e.path(), ec) &&
            stale(NewestMtimeMs(e.path()))) {
          fs::remove(e.path(), ec);
        }
      }
      ec.clear();
    }
    return VerifyRows(rows, present);
  }

  // Every row against its object: present, of the row's size, and (local files, with a
  // verifier) readable by its codec. A row that fails is marked unavailable with the reason;
  // one marked before whose object now passes is made available again. Transient read
  // errors mark nothing.
  absl::Status VerifyRows(const std::vector<StoredStudy>& rows, const std::map<std::string, const ObjectInfo*>& present) {
    for (const StoredStudy& st : rows) {
      for (const StoredEncoding& e : st.encodings) {
        std::string why;
        auto it = present.find(e.key);
        if (it == present.end()) {
          why = absl::StrCat("its object ", e.key, " is missing");
        } else if (it->second->size != e.bytes) {
          why = absl::StrCat("its object ", e.key, " holds ", it->second->size, " bytes; the catalog describes ", e.bytes);
        } else if (options_.verify_encoding && e.codec != StoredCodec::kOriginal && !objects_->LocalPath(e.key).empty()) {
          absl::StatusOr<std::unique_ptr<container::ByteSource>> src = objects_->Open(e.key);
          absl::Status v = src.ok() ? options_.verify_encoding(e.codec, *std::move(src)) : src.status();
          if (absl::IsDataLoss(v) || absl::IsInvalidArgument(v) || absl::IsUnimplemented(v)) {
            why = absl::StrCat("its object ", e.key, " does not read: ", v.message());
          } else if (!v.ok()) {
            continue;  // cannot tell now
          }
        }
        if (!why.empty()) why += " (found when the store was opened)";
        if (why == e.unavailable) continue;
        VOXCAST_RETURN_IF_ERROR(catalog_->MarkUnavailable(st.id, e.codec, e.FileName(), why));
      }
    }
    return absl::OkStatus();
  }

  using StudyStore::Add;
  absl::StatusOr<OwnerUsage> Usage(const std::string& owner) const override { return catalog_->Usage(owner); }

  absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name, const AddOptions& options) override {
    if (study.dims().t <= 0 || study.dims().VoxelsPerFrame() <= 0) {
      return absl::InvalidArgumentError(absl::StrCat("cannot store '", name, "': the study is empty"));
    }
    // What is stored reads back and renders: finite values, a usable geometry.
    VOXCAST_RETURN_IF_ERROR(ValidateStudy(study, absl::StrCat("cannot store '", name, "'")));
    StoredStudy out;
    out.name = name;
    out.owner = options.owner;
    out.dims = study.dims();
    out.spacing = study.spacing;
    out.type = study.type();
    out.bits_stored = study.bits_stored > 0 ? study.bits_stored : static_cast<int>(8 * VoxelSize(study.type()));
    CopyIdentity(study, out);
    CleanIdentity(out);
    std::tie(out.min, out.max) = study.StoredRange();
    out.original_bytes = study.TotalBytes();
    // Only a series UID makes two studies candidates for being one; without one the hash
    // would never be compared.
    if (!out.series_uid.empty()) out.content_hash = ContentHash(study);
    const bool reuse = options.reuse_same_series && !out.content_hash.empty();
    if (reuse) {
      // Looked up before anything is written, so a re-ingest costs no write; the catalog
      // looks again inside its transaction (InsertStudy) for an add that raced this one.
      VOXCAST_ASSIGN_OR_RETURN(const std::string same,
                               Annotate(catalog_->FindSame(out.owner, out.series_uid, out.content_hash),
                                        absl::StrCat("looking for series ", out.series_uid)));
      if (!same.empty()) {
        absl::StatusOr<StoredStudy> existing = Existing(same);
        if (!absl::IsNotFound(existing.status())) return existing;  // else deleted meanwhile: store this one
      }
    }
    // A fresh id (64 random bits: another writer drawing the same one meanwhile is not a
    // practical concern; the catalog's primary key would refuse the second row).
    std::string id;
    for (int attempt = 0;; ++attempt) {
      if (attempt == 8) return absl::InternalError("could not draw an unused study id");
      id = RandomHexId();
      absl::StatusOr<bool> taken = catalog_->HasStudy(id);
      if (!taken.ok()) return Annotate(taken.status(), "checking a new study id");
      if (!*taken) break;
    }
    out.id = id;
    const std::string prefix = absl::StrCat("studies/", id, "/");
    auto fail = [&](const absl::Status& s) {
      objects_->DeletePrefix(prefix).IgnoreError();
      return s;
    };
    const std::string what = absl::StrCat("study ", id, " ('", name, "')");

    // The NRRD is written to the local scratch folder, then put in place.
    VOXCAST_ASSIGN_OR_RETURN(const std::string staged, StagePath("original", ".nrrd"));
    if (auto s = WriteNrrd(study, staged); !s.ok()) {
      std::remove(staged.c_str());
      return Annotate(s, absl::StrCat(what, ": writing original.nrrd"));
    }
    std::error_code ec;
    const uint64_t file_bytes = fs::file_size(staged, ec);
    if (ec) {
      std::remove(staged.c_str());
      return absl::InternalError(absl::StrCat(staged, ": cannot stat: ", ec.message()));
    }
    const std::string key = prefix + FileNameOf(StoredCodec::kOriginal);
    if (auto s = objects_->PutFile(key, staged); !s.ok()) {
      std::remove(staged.c_str());
      return fail(Annotate(s, what));
    }
    for (const auto& [artefact, bytes] : options.derived) {
      if (auto s = objects_->Put(DerivedKey(id, artefact), bytes); !s.ok()) return fail(Annotate(s, what));
    }

    StoredEncoding original;
    original.codec = StoredCodec::kOriginal;
    original.key = key;
    original.bytes = file_bytes;
    original.compression_ratio = file_bytes ? static_cast<double>(out.original_bytes) / file_bytes : 1.0;
    out.encodings.push_back(std::move(original));
    // The creation time is taken inside the catalog's write transaction (catalog.h). A
    // study found there instead is returned, and what this call wrote goes; should that
    // study be deleted before it is read, this one is added after all.
    for (int attempt = 0;; ++attempt) {
      absl::StatusOr<std::string> same = catalog_->InsertStudy(out, options.quota, reuse && attempt == 0);
      if (!same.ok()) {
        return fail(absl::IsResourceExhausted(same.status()) ? same.status()
                                                             : AboutStudy(same.status(), id, absl::StrCat("adding ", what)));
      }
      if (same->empty()) break;
      absl::StatusOr<StoredStudy> existing = Existing(*same);
      if (!absl::IsNotFound(existing.status())) {
        objects_->DeletePrefix(prefix).IgnoreError();
        return existing;
      }
    }
    Localize(out);
    return out;
  }

  absl::StatusOr<StoredStudy> Get(const std::string& id) const override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    absl::StatusOr<std::vector<StoredStudy>> v = catalog_->Query(id);
    if (!v.ok()) return AboutStudy(v.status(), id, absl::StrCat("reading study ", id));
    if (v->empty()) return NoSuchStudy(id);
    Localize((*v)[0]);
    return std::move((*v)[0]);
  }

  absl::StatusOr<std::vector<StoredStudy>> List(const StudyFilter& filter) const override {
    absl::StatusOr<std::vector<StoredStudy>> v = catalog_->Find(filter);
    if (!v.ok()) return Annotate(v.status(), "listing studies");
    for (StoredStudy& s : *v) Localize(s);
    return v;
  }

  absl::Status Delete(const std::string& id) override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    if (absl::Status s = catalog_->DeleteStudy(id); !s.ok()) return AboutStudy(s, id, absl::StrCat("deleting study ", id));
    // The study is gone once its row is; objects left by a failure here are orphans the
    // next sweep removes, so the delete still succeeded.
    objects_->DeletePrefix(absl::StrCat("studies/", id, "/")).IgnoreError();
    return absl::OkStatus();
  }

  absl::StatusOr<StoredEncoding> AddEncoding(const std::string& id, StoredEncoding e,
                                             const std::string& file_bytes) override {
    if (e.codec == StoredCodec::kOriginal) {
      return absl::InvalidArgumentError(absl::StrCat("study ", id, ": the original is written by Add, not AddEncoding"));
    }
    VOXCAST_RETURN_IF_ERROR(Get(id).status());
    // A name of its own: the old encoding stays whole, and named by its row, until the new
    // row has committed.
    const std::string name = absl::StrCat(FileStemOf(e.codec), "-", RandomHexId(), FileExtensionOf(e.codec));
    const std::string what = absl::StrCat("study ", id, ": ", name);
    e.key = absl::StrCat("studies/", id, "/", name);
    e.path = objects_->LocalPath(e.key);
    e.bytes = file_bytes.size();
    e.unavailable.clear();
    if (e.created_unix_ms == 0) e.created_unix_ms = store_internal::NowUnixMs();
    if (absl::Status put = objects_->Put(e.key, file_bytes); !put.ok()) {
      objects_->Delete(e.key).IgnoreError();
      return Annotate(put, what);
    }
    absl::StatusOr<std::string> replaced = catalog_->ReplaceEncoding(id, e);
    if (!replaced.ok() && replaced.status().code() == absl::StatusCode::kNotFound) {
      // Deleted meanwhile: what the write put there has no row.
      objects_->DeletePrefix(absl::StrCat("studies/", id, "/")).IgnoreError();
      return NoSuchStudy(id);
    }
    if (!replaced.ok()) {
      // The row did not switch (a failed commit rolls back): the old row and object stand;
      // the new object goes, unless the catalog says it did commit after all.
      absl::StatusOr<StoredStudy> now = Get(id);
      const StoredEncoding* cur = now.ok() ? now->Find(e.codec) : nullptr;
      if (!(cur && cur->key == e.key)) {
        if (now.ok()) objects_->Delete(e.key).IgnoreError();  // unknown: the sweep decides
        return AboutStudy(replaced.status(), id, what);
      }
      replaced = std::string();
    }
    if (!replaced->empty() && *replaced != name) RemoveEncodingObjects(id, *replaced);
    return e;
  }

  absl::StatusOr<Study> LoadOriginal(const std::string& id) const override {
    VOXCAST_ASSIGN_OR_RETURN(StoredStudy s, Get(id));
    const StoredEncoding* o = s.Find(StoredCodec::kOriginal);
    if (!o) return absl::DataLossError(absl::StrCat("study ", id, ": the catalog has no original"));
    VOXCAST_RETURN_IF_ERROR(CheckAvailable(id, *o));
    const std::string what = absl::StrCat("study ", id, ": loading the original");
    if (!o->path.empty()) return Annotate(LoadStudy(o->path), what);
    // A remote object: streamed in 8 MiB ranged reads of one version (a replaced object is
    // DataLoss, never two versions mixed) into the local scratch folder for the NRRD reader,
    // so memory stays at one buffer whatever the study's size.
    absl::StatusOr<std::unique_ptr<container::ByteSource>> source = objects_->Open(o->key);
    if (!source.ok()) return Annotate(source.status(), what);
    VOXCAST_ASSIGN_OR_RETURN(const std::string staged, StagePath("load", ".nrrd"));
    std::ofstream out(staged, std::ios::binary);
    constexpr uint64_t kBuffer = 8 << 20;
    std::string buffer(kBuffer, '\0');
    for (uint64_t at = 0, size = (*source)->size(); at < size && out;) {
      const size_t n = static_cast<size_t>(std::min(kBuffer, size - at));
      if (absl::Status r = (*source)->Read(at, n, buffer.data()); !r.ok()) {
        out.close();
        std::remove(staged.c_str());
        return Annotate(r, what);
      }
      out.write(buffer.data(), static_cast<std::streamsize>(n));
      at += n;
    }
    out.close();
    if (!out) {
      std::remove(staged.c_str());
      return absl::ResourceExhaustedError(absl::StrCat(staged, ": cannot stage ", o->key));
    }
    absl::StatusOr<Study> study = LoadStudy(staged);
    std::remove(staged.c_str());
    return Annotate(std::move(study), what);
  }

 private:
  // Study `id`, found already stored by an Add, flagged as such.
  absl::StatusOr<StoredStudy> Existing(const std::string& id) const {
    VOXCAST_ASSIGN_OR_RETURN(StoredStudy s, Get(id));
    s.existing = true;
    return s;
  }

  // The local directory and file fields of `s`, where the objects are files.
  void Localize(StoredStudy& s) const {
    s.dir = objects_->LocalPath(absl::StrCat("studies/", s.id));
    for (StoredEncoding& e : s.encodings) e.path = objects_->LocalPath(e.key);
  }

  // A fresh temporary path in ROOT/uploads (created if needed).
  absl::StatusOr<std::string> StagePath(absl::string_view what, absl::string_view ext) const {
    const std::string dir = root_ + "/uploads";
    std::error_code ec;
    fs::create_directories(dir, ec);
    if (ec) return absl::InternalError(absl::StrCat(dir, ": cannot create: ", ec.message()));
    return absl::StrCat(dir, "/", kTmpPrefix, what, "-", RandomHexId(6), ext);
  }


  // Removes encoding object `file` of study `id` and its derived artefacts (derived/STEM.*).
  void RemoveEncodingObjects(const std::string& id, const std::string& file) {
    objects_->Delete(absl::StrCat("studies/", id, "/", file)).IgnoreError();
    const std::string stem = file.substr(0, file.rfind('.'));
    auto derived = objects_->List(DerivedKey(id, stem + "."));
    if (!derived.ok()) return;
    for (const ObjectInfo& o : *derived) objects_->Delete(o.key).IgnoreError();
  }

  std::unique_ptr<Catalog> catalog_;
  std::unique_ptr<ObjectStore> objects_;
  int lock_fd_;  // SQLite: the shared flock on ROOT/.lock; -1 with PostgreSQL
  StoreOptions options_;
};

// Creates ROOT/studies and returns ROOT's absolute path.
absl::StatusOr<std::string> PrepareRoot(const std::string& root) {
  if (root.empty()) return absl::InvalidArgumentError("the store needs a root directory");
  std::error_code ec;
  fs::create_directories(fs::path(root) / "studies", ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(root, ": cannot create the store: ", ec.message()));
  const std::string abs = fs::weakly_canonical(fs::absolute(root), ec).string();
  if (ec) return absl::InternalError(absl::StrCat(root, ": cannot resolve: ", ec.message()));
  return abs;
}

// Files under ROOT (keys "studies/..."), or the object store `url` names.
absl::StatusOr<std::unique_ptr<ObjectStore>> OpenObjects(const std::string& abs, const std::string& url) {
  if (url.empty()) return OpenFileObjectStore(abs);
  return OpenObjectStore(url);
}

absl::StatusOr<std::unique_ptr<StudyStore>> OpenWithSqlite(const std::string& abs, const StoreOptions& options) {
  const std::string& objects_url = options.objects_url;
  // Several server processes may share one store on one node (replicas over one volume;
  // SQLite's WAL lets them all read and write the catalog). Each holds a shared lock on the
  // store's lock file while it is open; only an opener that can take the lock exclusively -
  // no one else has the store open - sweeps leftovers, so the sweep never deletes another
  // process's files in progress. The lock goes with the file descriptor (also when the
  // process dies).
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<ObjectStore> objects, OpenObjects(abs, objects_url));
  const std::string lock_path = abs + "/" + kLockFile;
  const int lock_fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0600);
  if (lock_fd < 0) return ErrnoStatus(errno, lock_path, "cannot open the store's lock file");
  bool alone = ::flock(lock_fd, LOCK_EX | LOCK_NB) == 0;
  if (!alone && errno != EWOULDBLOCK) {
    const int err = errno;
    ::close(lock_fd);
    return ErrnoStatus(err, lock_path, "cannot lock");
  }
  if (!alone && ::flock(lock_fd, LOCK_SH) != 0) {  // waits out another opener's sweep
    const int err = errno;
    ::close(lock_fd);
    return ErrnoStatus(err, lock_path, "cannot lock");
  }
  absl::StatusOr<std::unique_ptr<Catalog>> catalog = store_internal::OpenSqliteCatalog(abs + "/catalog.sqlite");
  if (!catalog.ok()) {
    ::close(lock_fd);
    return catalog.status();
  }
  auto store = std::make_unique<ObjectStudyStore>(abs, *std::move(catalog), std::move(objects), lock_fd, options);
  if (alone) {
    VOXCAST_RETURN_IF_ERROR(store->Clean(std::chrono::milliseconds::zero()));
    if (::flock(lock_fd, LOCK_SH) != 0) return ErrnoStatus(errno, lock_path, "cannot share the lock");
  }
  return std::unique_ptr<StudyStore>(std::move(store));
}

absl::StatusOr<std::unique_ptr<StudyStore>> OpenWithPostgres(const std::string& abs, const StoreOptions& options) {
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<ObjectStore> objects, OpenObjects(abs, options.objects_url));
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<Catalog> catalog, store_internal::OpenPostgresCatalog(options.catalog_url));
  auto store = std::make_unique<ObjectStudyStore>(abs, std::move(catalog), std::move(objects), -1, options);
  ObjectStudyStore* s = store.get();
  VOXCAST_RETURN_IF_ERROR(s->catalog().SweepExclusively([s] {
    return s->Clean(std::chrono::duration_cast<std::chrono::milliseconds>(kSharedSweepAge));
  }));
  return std::unique_ptr<StudyStore>(std::move(store));
}

}  // namespace

std::string DerivedKey(const std::string& study_id, const std::string& name) {
  return absl::StrCat(DerivedPrefix(study_id), name);
}
std::string DerivedPrefix(const std::string& study_id) { return absl::StrCat("studies/", study_id, "/derived/"); }

absl::StatusOr<std::unique_ptr<StudyStore>> StudyStore::Open(const std::string& root) {
  return Open(root, StoreOptions());
}

absl::StatusOr<std::unique_ptr<StudyStore>> StudyStore::Open(const std::string& root, const StoreOptions& options) {
  VOXCAST_ASSIGN_OR_RETURN(const std::string abs, PrepareRoot(root));
  if (options.catalog_url.empty()) return OpenWithSqlite(abs, options);
  return OpenWithPostgres(abs, options);
}

}  // namespace voxcast
