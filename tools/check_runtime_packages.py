#!/usr/bin/env python3
"""Checks the Docker image's runtime stage without a Docker engine: every shared library the
built binaries and GL plugins link (their ELF NEEDED entries) comes from a package listed in
deploy/runtime-packages.txt (or one every Debian image has), and the runtime stage installs
that list and nothing else: no install-deps.sh, no -dev package, no compiler.

  tools/check_runtime_packages.py REPO_ROOT BUILD_DIR
"""
import os
import re
import subprocess
import sys

# In every debian:12 image already (apt itself needs them).
BASE = {"libc6", "libgcc-s1", "libstdc++6"}
BINARIES = ["voxcast-server", "voxcast", "libvoxcast_gl_egl.so", "libvoxcast_gl_osmesa.so"]


def needed(path):
    out = subprocess.run(["readelf", "-d", path], check=True, capture_output=True, text=True).stdout
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out)


def library_paths():
    out = subprocess.run(["/sbin/ldconfig", "-p"], check=True, capture_output=True, text=True).stdout
    paths = {}
    for line in out.splitlines():
        m = re.match(r"\s*(\S+) \(([^)]*)\) => (\S+)", line)
        if m and "64" in m.group(2):
            paths.setdefault(m.group(1), m.group(3))
    return paths


def package_of(path):
    for p in (path, os.path.realpath(path)):
        r = subprocess.run(["dpkg", "-S", p], capture_output=True, text=True)
        if r.returncode == 0:
            return r.stdout.split(":")[0].strip()
    return None


def main():
    root, build = sys.argv[1], sys.argv[2]
    with open(os.path.join(root, "deploy", "runtime-packages.txt"), encoding="utf-8") as f:
        listed = {l.split("#")[0].strip() for l in f} - {""}
    problems = []
    libs = library_paths()
    for name in BINARIES:
        path = os.path.join(build, name)
        if not os.path.exists(path):
            problems.append(f"{path}: not built")
            continue
        for soname in needed(path):
            lib = libs.get(soname)
            if lib is None:
                problems.append(f"{name}: {soname} is not installed here")
                continue
            pkg = package_of(lib)
            if pkg is None:
                problems.append(f"{name}: {soname} ({lib}) belongs to no package")
            elif pkg not in listed and pkg not in BASE:
                problems.append(f"{name}: {soname} comes from {pkg}, which deploy/runtime-packages.txt lacks")
    for pkg in listed:
        if pkg.endswith("-dev") or pkg in {"build-essential", "cmake", "gcc", "g++", "clang"}:
            problems.append(f"deploy/runtime-packages.txt: {pkg} is a build package")
    with open(os.path.join(root, "deploy", "Dockerfile"), encoding="utf-8") as f:
        docker = f.read()
    stages = re.split(r"^FROM ", docker, flags=re.M)
    runtime = [s for s in stages if s.startswith("debian:12 AS runtime")]
    if len(runtime) != 1:
        problems.append("deploy/Dockerfile: no single 'FROM debian:12 AS runtime' stage")
    else:
        stage = runtime[0]
        if "install-deps.sh" in stage:
            problems.append("deploy/Dockerfile: the runtime stage runs install-deps.sh (build packages)")
        if "runtime-packages.txt" not in stage:
            problems.append("deploy/Dockerfile: the runtime stage does not install deploy/runtime-packages.txt")
        if "--auth-tokens" not in stage:
            problems.append("deploy/Dockerfile: the runtime entrypoint serves without --auth-tokens")
    if not os.path.exists(os.path.join(root, ".dockerignore")):
        problems.append(".dockerignore is missing")
    for p in problems:
        print(p)
    if problems:
        return 1
    print(f"{len(BINARIES)} binaries: every linked library is in deploy/runtime-packages.txt ({len(listed)} packages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
