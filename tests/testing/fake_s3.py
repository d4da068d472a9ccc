#!/usr/bin/env python3
"""Test double for the Amazon S3 REST API, as used by voxcast's S3 object store.

The C++ tests start this server as a subprocess. It implements only the subset
of S3 that the object store calls, with path-style addressing (/BUCKET/KEY):

  PUT    /B/K             store the body (Content-Length required); ETag "md5"
  GET    /B/K             the object; Range bytes=A-B | bytes=A- | bytes=-N -> 206;
                          If-Match "etag" (or *) else 412 PreconditionFailed
  HEAD   /B/K             as GET, without a body
  DELETE /B/K             204, whether or not the key existed
  GET    /B?list-type=2   ListObjectsV2 (prefix, continuation-token, max-keys,
                          start-after), at most --page-size keys per page
  HEAD   /B               200 when the bucket exists
  POST   /B/K?uploads=    CreateMultipartUpload: an UploadId
  PUT    /B/K?partNumber=N&uploadId=U   UploadPart (N 1..10000); ETag "md5"
  POST   /B/K?uploadId=U  CompleteMultipartUpload: the parts listed in the body, in
                          ascending order, with their ETags, every part but the last
                          at least --min-part bytes (5 MiB, as S3); the object's ETag
                          is "md5-of-the-parts'-md5s-N"
  DELETE /B/K?uploadId=U  AbortMultipartUpload

Every request must carry an AWS Signature Version 4 Authorization header. The
signature is recomputed here from the request as received, independently of
the client's signing code, so a signing bug in the client fails the tests
instead of surfacing only against real S3.

  fake_s3.py --root DIR --port-file FILE --access-key AK --secret-key SK
             [--region us-east-1] [--bucket NAME ...] [--page-size N] [--log FILE]
             [--session-token T]  (then x-amz-security-token: T is required)
             [--fail-every N]     (every Nth signed request: 503 SlowDown)
             [--min-part BYTES]   (smallest non-last multipart part; 5 MiB)

It listens on 127.0.0.1 on an ephemeral port and, once listening, writes the
port (decimal, newline) to FILE atomically; the file is removed on exit.
Objects are the files DIR/BUCKET/<urllib.parse.quote(key, safe='')> (a leading
"." written as %2E). --log appends "METHOD /path?query RANGE STATUS" per request
(RANGE: the Range header or "-"), written before the response is sent.
SIGTERM or SIGINT stops it with exit status 0.
"""

import argparse, base64, datetime, email.utils, hashlib, hmac, os, re, signal
import secrets, sys, tempfile, threading, urllib.parse
import xml.etree.ElementTree as ET
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from xml.sax.saxutils import escape

S3_NS = "http://s3.amazonaws.com/doc/2006-03-01/"
EMPTY_SHA256 = hashlib.sha256(b"").hexdigest()
MAX_SKEW = datetime.timedelta(minutes=15)
AUTH_RE = re.compile(r"AWS4-HMAC-SHA256 +(.+)$")
RANGE_RE = re.compile(r"bytes=(\d*)-(\d*)$")
BUCKET_RE = re.compile(r"[a-z0-9][a-z0-9.-]{1,61}[a-z0-9]$")


class S3Error(Exception):
    """Becomes an S3 XML error response: status, Code, Message (+ headers)."""

    def __init__(self, status, code, message, headers=None):
        super().__init__(message)
        self.status, self.code, self.message = status, code, message
        self.headers = headers or {}


def uri_encode(s):
    """SigV4's URI encoding: everything but A-Za-z0-9-._~ percent-encoded."""
    return urllib.parse.quote(s, safe="-._~")


def decode(s):
    try:
        return urllib.parse.unquote(s, errors="strict")
    except UnicodeDecodeError:
        raise S3Error(400, "InvalidURI", "Percent-encoding is not valid UTF-8")


def parse_query(raw_query):
    """[(name, value)], percent-decoded; "+" stays a plus, as SigV4 treats it."""
    return [tuple(decode(x) for x in item.partition("=")[::2])
            for item in raw_query.split("&") if item]


def canonical_request(method, raw_path, raw_query, get_all, signed, payload_hash):
    """The SigV4 canonical request; get_all(name) -> that header's values or None.
    Each path segment is decoded and re-encoded once (S3 does not double-encode)."""
    uri = "/".join(uri_encode(decode(seg)) for seg in raw_path.split("/"))
    params = sorted((uri_encode(n), uri_encode(v)) for n, v in parse_query(raw_query))
    headers = "".join("%s:%s\n" % (h, ",".join(re.sub(" +", " ", v.strip())
                                              for v in get_all(h) or []))
                      for h in signed)
    return "\n".join([method, uri, "&".join("%s=%s" % p for p in params), headers,
                      ";".join(signed), payload_hash])


def signature(secret, scope, amz_date, creq):
    """(hex signature, string to sign); scope = (date, region, service)."""
    to_sign = "\n".join(["AWS4-HMAC-SHA256", amz_date, "/".join(scope) + "/aws4_request",
                         hashlib.sha256(creq.encode()).hexdigest()])
    key = ("AWS4" + secret).encode()
    for part in list(scope) + ["aws4_request"]:
        key = hmac.new(key, part.encode(), hashlib.sha256).digest()
    return hmac.new(key, to_sign.encode(), hashlib.sha256).hexdigest(), to_sign


def key_to_file(key):
    name = urllib.parse.quote(key, safe="")
    if name.startswith("."):  # "." and ".." must not name the directories
        name = "%2E" + name[1:]
    if len(name.encode()) > 255:
        raise S3Error(400, "KeyTooLongError", "Key too long for this test server")
    return name


class Store:
    """One flat directory per bucket. Writes go to a temp file and os.replace();
    one lock orders replace/unlink against open/list, and a reader keeps the
    version it opened even if a PUT replaces it meanwhile."""

    def __init__(self, root, buckets):
        self.root, self.buckets, self.lock = root, set(buckets), threading.Lock()
        self.tmp = os.path.join(root, ".fake_s3_tmp")  # never a valid bucket name
        for d in [self.tmp] + [os.path.join(root, b) for b in self.buckets]:
            os.makedirs(d, exist_ok=True)
        self.md5 = {}  # path -> ((mtime_ns, size), hex md5)
        self.uploads = {}  # upload id -> {bucket, key, parts: {number: (md5, bytes)}}

    def path(self, bucket, key=""):
        """The object's file, or the bucket's directory for key ""."""
        if bucket not in self.buckets:
            raise S3Error(404, "NoSuchBucket", "The specified bucket does not exist")
        d = os.path.join(self.root, bucket)
        return os.path.join(d, key_to_file(key)) if key else d

    def _etag(self, path, f):  # caller holds the lock
        st = os.fstat(f.fileno())
        stamp, cached = (st.st_mtime_ns, st.st_size), self.md5.get(path)
        if cached is None or cached[0] != stamp:
            cached = self.md5[path] = (stamp, hashlib.md5(f.read()).hexdigest())
            f.seek(0)
        return st.st_size, st.st_mtime, cached[1]

    def put(self, bucket, key, data):
        path = self.path(bucket, key)
        fd, tmp = tempfile.mkstemp(dir=self.tmp)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        with self.lock:
            os.replace(tmp, path)
            st = os.stat(path)
            etag = hashlib.md5(data).hexdigest()
            self.md5[path] = ((st.st_mtime_ns, st.st_size), etag)
        return etag

    def create_upload(self, bucket, key):
        self.path(bucket, key)  # NoSuchBucket, bad keys
        upload = secrets.token_hex(16)
        with self.lock:
            self.uploads[upload] = {"bucket": bucket, "key": key, "parts": {}}
        return upload

    def _upload(self, bucket, key, upload):  # caller holds the lock
        u = self.uploads.get(upload)
        if u is None or u["bucket"] != bucket or u["key"] != key:
            raise S3Error(404, "NoSuchUpload", "The specified upload does not exist.")
        return u

    def put_part(self, bucket, key, upload, number, data):
        etag = hashlib.md5(data).hexdigest()
        with self.lock:
            self._upload(bucket, key, upload)["parts"][number] = (etag, data)
        return etag

    def complete(self, bucket, key, upload, listed, min_part):
        """listed: [(number, etag)] from the request body."""
        with self.lock:
            parts = self._upload(bucket, key, upload)["parts"]
            if not listed:
                raise S3Error(400, "MalformedXML", "No parts listed")
            numbers = [n for n, _ in listed]
            if numbers != sorted(set(numbers)):
                raise S3Error(400, "InvalidPartOrder", "Parts must be listed in ascending order")
            for i, (n, etag) in enumerate(listed):
                if n not in parts or parts[n][0] != etag:
                    raise S3Error(400, "InvalidPart", "Part %d is missing or its ETag differs" % n)
                if i + 1 < len(listed) and len(parts[n][1]) < min_part:
                    raise S3Error(400, "EntityTooSmall", "Part %d is smaller than the minimum" % n)
            data = b"".join(parts[n][1] for n, _ in listed)
            del self.uploads[upload]
        self.put(bucket, key, data)
        digest = hashlib.md5(b"".join(bytes.fromhex(e) for _, e in listed)).hexdigest()
        return "%s-%d" % (digest, len(listed))

    def abort(self, bucket, key, upload):
        with self.lock:
            self._upload(bucket, key, upload)
            del self.uploads[upload]

    def open(self, bucket, key):
        """(open file, size, mtime, etag)."""
        path = self.path(bucket, key)
        with self.lock:
            try:
                f = open(path, "rb")
            except FileNotFoundError:
                raise S3Error(404, "NoSuchKey", "The specified key does not exist.")
            return (f,) + self._etag(path, f)

    def delete(self, bucket, key):
        path = self.path(bucket, key)
        with self.lock:
            self.md5.pop(path, None)
            if os.path.exists(path):
                os.unlink(path)

    def list(self, bucket):
        """[(key, size, mtime, etag)] in byte-wise key order."""
        d, out = self.path(bucket), []
        with self.lock:
            for name in os.listdir(d):
                with open(os.path.join(d, name), "rb") as f:
                    out.append((urllib.parse.unquote(name),) + self._etag(f.name, f))
        return sorted(out, key=lambda e: e[0].encode())


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive; every response has Content-Length
    disable_nagle_algorithm = True  # headers and body go out at once (no delayed-ACK stalls)
    server_version = "fake_s3"
    cfg = store = log_file = None  # set by main()
    log_lock = threading.Lock()
    fail_lock, served = threading.Lock(), 0  # --fail-every

    def log_request(self, code="-", size="-"):  # stderr stays quiet; see --log
        pass

    def reply(self, status, body=b"", headers=None, content_type=None):
        if self.log_file:  # first, so a client holding the response sees the line
            with self.log_lock:
                self.log_file.write("%s %s %s %d\n" % (
                    self.command, self.path, self.headers.get("Range", "-"), status))
                self.log_file.flush()
        headers = dict(headers or {})
        headers.setdefault("Content-Length", str(len(body)))
        if content_type:
            headers["Content-Type"] = content_type
        if self.close_connection:
            headers["Connection"] = "close"
        self.send_response(status)
        for name, value in headers.items():
            self.send_header(name, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def handle_s3(self):
        raw_path, _, raw_query = self.path.partition("?")
        try:
            body = self.read_body()  # always, so the connection stays in step
            self.authenticate(raw_path, raw_query, body)
            if self.cfg.fail_every:  # --fail-every N: every Nth request is refused
                with Handler.fail_lock:
                    Handler.served += 1
                    refuse = Handler.served % self.cfg.fail_every == 0
                if refuse:
                    raise S3Error(503, "SlowDown", "Please reduce your request rate.")
            self.dispatch(raw_path, raw_query, body)
        except ConnectionError:  # the client went away mid-response
            self.close_connection = True
        except Exception as e:
            if not isinstance(e, S3Error):  # a bug here: say so, don't hang
                print("fake_s3: internal error: %r" % e, file=sys.stderr)
                e = S3Error(500, "InternalError", repr(e))
            xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<Error><Code>%s</Code>'
                   "<Message>%s</Message><Resource>%s</Resource></Error>" % (
                       e.code, escape(e.message), escape(urllib.parse.unquote(raw_path))))
            if self.command == "HEAD":  # no body follows, so announce none
                e.headers["Content-Length"] = "0"
            self.reply(e.status, xml.encode(), e.headers, "application/xml")

    # Every method is authenticated first; dispatch() rejects what is unsupported.
    do_GET = do_HEAD = do_PUT = do_DELETE = do_POST = do_PATCH = do_OPTIONS = handle_s3

    def read_body(self):
        if "Transfer-Encoding" in self.headers:
            self.close_connection = True  # the body's end is unknown
            raise S3Error(501, "NotImplemented", "Transfer-Encoding is not supported")
        length = self.headers.get("Content-Length")
        if length is None:  # a PUT is refused for it after authentication
            return None if self.command == "PUT" else b""
        if not length.strip().isdigit():
            self.close_connection = True
            raise S3Error(400, "InvalidArgument", "Bad Content-Length")
        return self.rfile.read(int(length))

    def authenticate(self, raw_path, raw_query, body):
        m = AUTH_RE.match(self.headers.get("Authorization", ""))
        fields = dict(p.strip().partition("=")[::2] for p in m.group(1).split(",")) if m else {}
        if not {"Credential", "SignedHeaders", "Signature"} <= fields.keys():
            raise S3Error(403, "AccessDenied", "Missing or malformed AWS4-HMAC-SHA256 "
                          "Authorization header")
        cred = fields["Credential"].split("/")
        if len(cred) != 5:
            raise S3Error(400, "AuthorizationHeaderMalformed", "Malformed Credential")
        access_key, date, region, service, terminal = cred
        if access_key != self.cfg.access_key:
            raise S3Error(403, "InvalidAccessKeyId", "Unknown access key " + access_key)
        if region != self.cfg.region or service != "s3" or terminal != "aws4_request":
            raise S3Error(400, "AuthorizationHeaderMalformed", "Credential scope must "
                          "be DATE/%s/s3/aws4_request" % self.cfg.region)
        signed = fields["SignedHeaders"].split(";")
        if "host" not in signed or "x-amz-date" not in signed:
            raise S3Error(403, "AccessDenied", "host and x-amz-date must be signed")
        unsigned = [h.lower() for h in self.headers.keys()
                    if h.lower().startswith("x-amz-") and h.lower() not in signed]
        if unsigned:  # as S3 does: every x-amz-* header must be signed
            raise S3Error(403, "AccessDenied", "Unsigned headers: " + ",".join(unsigned))
        amz_date = self.headers.get("x-amz-date", "")
        try:
            when = datetime.datetime.strptime(amz_date, "%Y%m%dT%H%M%SZ").replace(
                tzinfo=datetime.timezone.utc)
        except ValueError:
            raise S3Error(403, "AccessDenied", "x-amz-date must be YYYYMMDDTHHMMSSZ")
        if date != amz_date[:8]:
            raise S3Error(400, "AuthorizationHeaderMalformed",
                          "Credential date is not the date of x-amz-date")
        if abs(datetime.datetime.now(datetime.timezone.utc) - when) > MAX_SKEW:
            raise S3Error(403, "RequestTimeTooSkewed",
                          "x-amz-date is more than 15 minutes from the server's time")
        if self.cfg.session_token is not None and \
                self.headers.get("x-amz-security-token") != self.cfg.session_token:
            raise S3Error(403, "InvalidToken", "Missing or wrong x-amz-security-token")
        payload_hash = self.headers.get("x-amz-content-sha256")
        if payload_hash is None:
            raise S3Error(400, "InvalidRequest", "Missing x-amz-content-sha256")
        creq = canonical_request(self.command, raw_path, raw_query,
                                 self.headers.get_all, signed, payload_hash)
        expected, to_sign = signature(self.cfg.secret_key, cred[1:4], amz_date, creq)
        if not hmac.compare_digest(expected.encode(), fields["Signature"].encode("latin-1")):
            raise S3Error(403, "SignatureDoesNotMatch", "Signature mismatch. Server "
                          "canonical request:\n%s\nString to sign:\n%s" % (creq, to_sign))
        if payload_hash not in ("UNSIGNED-PAYLOAD", hashlib.sha256(body or b"").hexdigest()):
            raise S3Error(400, "XAmzContentSHA256Mismatch",
                          "x-amz-content-sha256 is not the SHA-256 of the body")

    def dispatch(self, raw_path, raw_query, body):
        bucket, _, key = raw_path.lstrip("/").partition("/")
        bucket, key, query = decode(bucket), decode(key), dict(parse_query(raw_query))
        if not bucket:
            raise S3Error(405, "MethodNotAllowed", "Service-level requests unsupported")
        self.store.path(bucket, key)  # NoSuchBucket before anything else
        if not key:
            if self.command == "GET" and query.get("list-type") == "2":
                return self.list_objects(bucket, query)
            if self.command == "HEAD":
                return self.reply(200)
            raise S3Error(405, "MethodNotAllowed", "Only ListObjectsV2 on a bucket")
        if self.command == "POST" and "uploads" in query:
            upload = self.store.create_upload(bucket, key)
            xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<InitiateMultipartUploadResult xmlns="%s">'
                   "<Bucket>%s</Bucket><Key>%s</Key><UploadId>%s</UploadId>"
                   "</InitiateMultipartUploadResult>" % (S3_NS, escape(bucket), escape(key), upload))
            return self.reply(200, xml.encode(), content_type="application/xml")
        if self.command == "PUT" and "uploadId" in query:
            if body is None:
                raise S3Error(411, "MissingContentLength", "Content-Length required")
            number = query.get("partNumber", "")
            if not number.isdigit() or not 1 <= int(number) <= 10000:
                raise S3Error(400, "InvalidArgument", "Part number must be 1..10000")
            etag = self.store.put_part(bucket, key, query["uploadId"], int(number), body)
            return self.reply(200, headers={"ETag": '"%s"' % etag})
        if self.command == "POST" and "uploadId" in query:
            try:
                root = ET.fromstring(body or b"")
            except ET.ParseError:
                raise S3Error(400, "MalformedXML", "The XML you provided was not well-formed")
            listed = []
            for part in root.iter():
                if part.tag.rsplit("}", 1)[-1] != "Part":
                    continue
                fields = {c.tag.rsplit("}", 1)[-1]: (c.text or "") for c in part}
                if not fields.get("PartNumber", "").isdigit():
                    raise S3Error(400, "MalformedXML", "A part without a PartNumber")
                listed.append((int(fields["PartNumber"]), fields.get("ETag", "").strip('"')))
            etag = self.store.complete(bucket, key, query["uploadId"], listed, self.cfg.min_part)
            xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<CompleteMultipartUploadResult xmlns="%s">'
                   "<Bucket>%s</Bucket><Key>%s</Key><ETag>&quot;%s&quot;</ETag>"
                   "</CompleteMultipartUploadResult>" % (S3_NS, escape(bucket), escape(key), etag))
            return self.reply(200, xml.encode(), content_type="application/xml")
        if self.command == "DELETE" and "uploadId" in query:
            self.store.abort(bucket, key, query["uploadId"])
            return self.reply(204)
        if self.command == "PUT":
            if body is None:
                raise S3Error(411, "MissingContentLength", "Content-Length required")
            return self.reply(200, headers={"ETag": '"%s"' % self.store.put(bucket, key, body)})
        if self.command == "DELETE":
            self.store.delete(bucket, key)
            return self.reply(204)
        if self.command not in ("GET", "HEAD"):
            raise S3Error(405, "MethodNotAllowed", "Unsupported method on an object")
        f, size, mtime, etag = self.store.open(bucket, key)
        with f:
            match = self.headers.get("If-Match")  # before Range, as S3 does
            if match is not None and not {"*", etag} & {
                    t.strip().strip('"') for t in match.split(",")}:
                raise S3Error(412, "PreconditionFailed",
                              "At least one of the pre-conditions you specified did not hold")
            headers = {"ETag": '"%s"' % etag, "Accept-Ranges": "bytes",
                       "Last-Modified": email.utils.formatdate(mtime, usegmt=True)}
            start, end, status = self.byte_range(size, headers)
            headers["Content-Length"] = str(end - start + 1)
            f.seek(start)
            data = f.read(end - start + 1) if self.command == "GET" else b""
        self.reply(status, data, headers, "application/octet-stream")

    def byte_range(self, size, headers):
        """(first, last, status) for the Range header; sets Content-Range."""
        rng = self.headers.get("Range")
        if rng is None:
            return 0, size - 1, 200
        m = RANGE_RE.match(rng.strip())
        if not m or m.groups() == ("", ""):
            raise S3Error(400, "InvalidArgument", "Unsupported Range: " + rng)
        first, last = m.groups()
        if first == "":  # suffix: the last N bytes; bytes=-0 is unsatisfiable
            start, end = (max(0, size - int(last)) if int(last) else size), size - 1
        else:
            start, end = int(first), min(int(last), size - 1) if last else size - 1
            if last and int(last) < start:
                raise S3Error(400, "InvalidArgument", "Range ends before it starts")
        if start >= size:
            raise S3Error(416, "InvalidRange", "The requested range is not satisfiable",
                          {"Content-Range": "bytes */%d" % size})
        headers["Content-Range"] = "bytes %d-%d/%d" % (start, end, size)
        return start, end, 206

    def list_objects(self, bucket, query):
        for unsupported in ("delimiter", "encoding-type", "fetch-owner"):
            if unsupported in query:
                raise S3Error(501, "NotImplemented", unsupported + " is not supported")
        prefix, after = query.get("prefix", ""), query.get("start-after", "")
        max_keys = query.get("max-keys", "1000")
        if not max_keys.isdigit():
            raise S3Error(400, "InvalidArgument", "max-keys must be a non-negative int")
        max_keys, token = int(max_keys), query.get("continuation-token")
        if token is not None:  # the token is the last key returned, base64url
            try:
                after = base64.urlsafe_b64decode(token.encode()).decode()
            except ValueError:
                raise S3Error(400, "InvalidArgument", "Invalid continuation token")
        entries = [e for e in self.store.list(bucket)
                   if e[0].startswith(prefix) and e[0].encode() > after.encode()]
        limit = min(max_keys, self.cfg.page_size)
        page, truncated = entries[:limit], 0 < limit < len(entries)  # max-keys=0: false
        xml = ['<?xml version="1.0" encoding="UTF-8"?>\n<ListBucketResult xmlns="%s">'
               "<Name>%s</Name><Prefix>%s</Prefix>" % (S3_NS, escape(bucket), escape(prefix))]
        if token is not None:
            xml.append("<ContinuationToken>%s</ContinuationToken>" % escape(token))
        if "start-after" in query:
            xml.append("<StartAfter>%s</StartAfter>" % escape(query["start-after"]))
        xml.append("<KeyCount>%d</KeyCount><MaxKeys>%d</MaxKeys><IsTruncated>%s"
                   "</IsTruncated>" % (len(page), max_keys, str(truncated).lower()))
        if truncated:
            xml.append("<NextContinuationToken>%s</NextContinuationToken>"
                       % base64.urlsafe_b64encode(page[-1][0].encode()).decode())
        for key, size, mtime, etag in page:
            t = datetime.datetime.fromtimestamp(mtime, datetime.timezone.utc)
            xml.append("<Contents><Key>%s</Key><LastModified>%s.%03dZ</LastModified>"
                       "<ETag>&quot;%s&quot;</ETag><Size>%d</Size><StorageClass>STANDARD"
                       "</StorageClass></Contents>" % (
                           escape(key), t.strftime("%Y-%m-%dT%H:%M:%S"),
                           t.microsecond // 1000, etag, size))
        xml.append("</ListBucketResult>")
        self.reply(200, "".join(xml).encode(), None, "application/xml")


def main():
    p = argparse.ArgumentParser(description="S3 test double for voxcast's tests")
    p.add_argument("--root", required=True)
    p.add_argument("--port-file", required=True)
    p.add_argument("--access-key", required=True)
    p.add_argument("--secret-key", required=True)
    p.add_argument("--region", default="us-east-1")
    p.add_argument("--bucket", action="append", default=[])
    p.add_argument("--page-size", type=int, default=1000)
    p.add_argument("--log")
    p.add_argument("--session-token")
    p.add_argument("--fail-every", type=int, default=0,
                   help="answer every Nth authenticated request 503 SlowDown (retry tests)")
    p.add_argument("--min-part", type=int, default=5 << 20,
                   help="smallest multipart part but the last (S3: 5 MiB)")
    cfg = p.parse_args()
    for b in cfg.bucket:
        if not BUCKET_RE.match(b):
            p.error("invalid bucket name: " + b)
    if cfg.page_size < 1:
        p.error("--page-size must be at least 1")
    Handler.cfg, Handler.store = cfg, Store(cfg.root, cfg.bucket)
    if cfg.log:
        Handler.log_file = open(cfg.log, "a", encoding="utf-8")

    ThreadingHTTPServer.request_queue_size = 128  # parallel connects, no SYN drops
    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    server.daemon_threads = True
    stop = lambda signum, frame: threading.Thread(target=server.shutdown).start()
    signal.signal(signal.SIGTERM, stop)  # shutdown() waits for serve_forever(),
    signal.signal(signal.SIGINT, stop)   # so it runs on another thread

    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(cfg.port_file)),
                               prefix=".port-")
    with os.fdopen(fd, "w") as f:
        f.write("%d\n" % server.server_address[1])
    os.replace(tmp, cfg.port_file)  # the parent never reads a half-written port
    try:
        server.serve_forever(poll_interval=0.1)
    finally:
        server.server_close()
        if os.path.exists(cfg.port_file):
            os.unlink(cfg.port_file)
    return 0


if __name__ == "__main__":
    sys.exit(main())
