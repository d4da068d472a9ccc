#!/usr/bin/env python3
"""Checks the include graph against the layers of docs/architecture.md.

Every #include "..." of a project file is an arrow from the including file's folder to the
included file's folder. An arrow the rules below forbid fails the check, naming the file,
the line and the rule. Run: tools/check_layers.py [REPO_ROOT]
"""
import os
import re
import sys

# (from-prefix, to-prefix, why). A file under `from` may not include a file under `to`.
FORBIDDEN = [
    ("common/", "server/", "common/ is below the server: both sides link it"),
    ("common/", "client/", "common/ is below the client"),
    ("common/", "voxcast/v1/", "common/ has no gRPC or protobuf"),
    ("common/codec/keyblock/", "common/codec/esw/", "the codecs share common/codec/container, not each other"),
    ("common/codec/esw/", "common/codec/keyblock/", "the codecs share common/codec/container, not each other"),
    ("common/codec/container/", "common/codec/esw/", "the container is below both codecs"),
    ("common/codec/container/", "common/codec/keyblock/", "the container is below both codecs"),
    ("server/store/", "common/codec/esw/", "the store keeps bytes; it knows the container, not a codec"),
    ("server/store/", "common/codec/keyblock/", "the store keeps bytes; it knows the container, not a codec"),
    ("server/store/", "server/render/", "the store is below rendering"),
    ("server/cache/", "server/render/", "the brick cache sits on the brick geometry of common/volume"),
    ("server/cache/", "server/engine/", "the cache is below the engine"),
    ("server/render/", "server/engine/", "backends are below the engine"),
    ("server/render/", "server/service/", "backends are below the services"),
    ("server/api/", "server/engine/", "typed requests are below the engine"),
    ("server/api/", "server/service/", "typed requests are below the services"),
    ("server/engine/", "server/service/", "the engine knows no transport: services adapt it"),
    ("server/engine/", "grpcpp/", "the engine knows no transport: services adapt it"),
    ("client/lib/", "server/", "the client library decodes with common/ alone"),
]

INCLUDE = re.compile(r'^\s*#\s*include\s*[<"]([^">]+)[">]')
SOURCES = (".h", ".cc")


def main():
    root = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), ".."))
    bad = []
    for top in ("common", "server", "client"):
        for folder, _, files in os.walk(os.path.join(root, top)):
            for name in files:
                if not name.endswith(SOURCES):
                    continue
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, root)
                with open(path, encoding="utf-8") as f:
                    for number, line in enumerate(f, 1):
                        m = INCLUDE.match(line)
                        if not m:
                            continue
                        target = m.group(1)
                        for src, dst, why in FORBIDDEN:
                            if rel.startswith(src) and target.startswith(dst):
                                bad.append(f"{rel}:{number}: includes {target}: {why}")
    for b in bad:
        print(b)
    print(f"{len(bad)} forbidden include(s)" if bad else "include graph follows docs/architecture.md")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
