"""Build ``formation-base:local``: a Python base image made from Debian's packages only.

For a Docker engine without any image registry (nothing can be pulled, so ``python:3.11-slim`` is
not available). ``make base-image`` runs this with the project's virtual environment::

    .venv/bin/python tools/base_image.py              # build, or say it is up to date
    .venv/bin/python tools/base_image.py --force      # rebuild even if up to date
    .venv/bin/python tools/base_image.py --key        # print the cache key and exit

What it does (root, Debian host):

1. The Debian release is this machine's (``VERSION_CODENAME`` of ``/etc/os-release``) and the
   mirror is the one this machine's apt already uses for it (``apt-get indextargets``: the
   ``Packages`` index of that codename from origin Debian). Nothing about the mirror is stored in
   the repository.
2. ``debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,passwd`` of that
   release into a temporary directory (``apt-get install debootstrap`` first if it is missing).
   The project needs Python >= 3.11 (``requires-python``); the release's ``python3`` is checked
   against it before anything else is done.
3. A wheelhouse, made on the host (``pip download``, binary wheels for the image's Python), of
   exactly the distributions the host's environment has installed for the project's runtime
   dependencies (so the image computes with the same numpy as ``formation reference`` on the host),
   plus the build backend (``setuptools``) that ``pip install /src`` needs. It goes to
   ``/opt/wheelhouse`` in the image, and the image sets ``PIP_NO_INDEX=1`` and
   ``PIP_FIND_LINKS=/opt/wheelhouse``: the ``Dockerfile``'s ``pip install`` then needs no network.
4. ``docker import`` of the tree as ``formation-base:local``, labelled with a cache key: the SHA-256
   of this script, the release, the mirror, the python3 version and the pinned wheel list. When the
   image with that key already exists, nothing is done (``make base-image`` a second time is a
   no-op that takes about a second).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMAGE = "formation-base:local"
KEY_LABEL = "org.formation.base.key"
PACKAGES = ["python3", "python3-venv", "python3-pip", "passwd"]
WHEELHOUSE = "/opt/wheelhouse"


class BuildError(RuntimeError):
    pass


def log(msg):
    print(f"base-image: {msg}", flush=True)


def run(cmd, **kw):
    """Run a command, raising BuildError with its output's tail when it fails."""
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if p.returncode != 0:
        tail = "\n".join((p.stdout + p.stderr).strip().splitlines()[-15:])
        raise BuildError(f"`{' '.join(map(str, cmd))}` exited {p.returncode}:\n{tail}")
    return p.stdout


# ---------------------------------------------------------------- inputs
def os_release(path="/etc/os-release"):
    out = {}
    for line in Path(path).read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            out[k] = v.strip().strip('"')
    return out


def debian_mirror(codename):
    """The mirror URI this machine's apt uses for ``codename`` (main suite, origin Debian)."""
    fmt = "$(REPO_URI)\t$(CODENAME)\t$(SUITE)\t$(RELEASE)\t$(IDENTIFIER)\t$(ORIGIN)\t$(COMPONENT)"
    out = run(["apt-get", "indextargets", "--format", fmt])
    for line in out.splitlines():
        parts = line.split("\t")
        if len(parts) != 7:
            continue
        uri, code, _suite, release, ident, origin, comp = parts
        if ident == "Packages" and origin == "Debian" and comp == "main" and release == codename:
            return uri
    raise BuildError(f"this machine's apt has no Debian 'main' source for {codename!r} "
                     "(apt-get indextargets lists none); cannot choose a mirror")


def ensure_debootstrap():
    if shutil.which("debootstrap"):
        return
    log("debootstrap is missing: apt-get install debootstrap")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    p = subprocess.run(["apt-get", "install", "-y", "--no-install-recommends", "debootstrap"],
                       capture_output=True, text=True, env=env)
    if p.returncode != 0:
        run(["apt-get", "update"], env=env)
        run(["apt-get", "install", "-y", "--no-install-recommends", "debootstrap"], env=env)


def _norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def pinned_requirements():
    """``name==version`` of the project's runtime dependency closure as installed on the host."""
    from packaging.markers import default_environment
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    env = default_environment()
    todo = [Requirement(r) for r in project["project"]["dependencies"]]
    pins = {}
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate(dict(env, extra="")):
            continue
        name = _norm(req.name)
        if name in pins:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise BuildError(f"{req.name} is not installed in {sys.prefix}: run `make install` first")
        if not req.specifier.contains(dist.version, prereleases=True):
            raise BuildError(f"installed {req.name} {dist.version} does not satisfy {req}")
        pins[name] = dist.version
        todo.extend(Requirement(r) for r in (dist.requires or []))
    build = project["build-system"]["requires"]
    return sorted(f"{n}=={v}" for n, v in pins.items()) + sorted(build)


def cache_key(codename, mirror, python_version, requirements):
    h = hashlib.sha256()
    h.update(Path(__file__).read_bytes())
    h.update(json.dumps([codename, mirror, python_version, PACKAGES, requirements]).encode())
    return h.hexdigest()[:16]


def image_key():
    p = subprocess.run(["docker", "image", "inspect", IMAGE, "--format",
                        "{{ index .Config.Labels \"" + KEY_LABEL + "\" }}"], capture_output=True, text=True)
    return p.stdout.strip() if p.returncode == 0 else None


def release_python():
    """Upstream version of the python3 package apt would install here (this release), e.g. '3.11.2'."""
    m = re.search(r"Candidate: (\d+\.\d+\.\d+)", run(["apt-cache", "policy", "python3"]))
    if not m:
        raise BuildError("apt knows no installable python3 package for this release")
    return m.group(1)


def check_python(version):
    need = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    from packaging.specifiers import SpecifierSet
    if not SpecifierSet(need).contains(version):
        raise BuildError(f"this Debian release's python3 is {version}, but the project requires Python {need}; "
                         "build on a newer Debian release, or use the official image with internet access")


# ---------------------------------------------------------------- steps
def wheelhouse(dest: Path, requirements, python_version):
    major_minor = ".".join(python_version.split(".")[:2])
    run([sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
         "--only-binary=:all:", "--python-version", major_minor, "--dest", str(dest), *requirements])
    return sorted(p.name for p in dest.iterdir())


def debootstrap(target: Path, codename, mirror):
    run(["debootstrap", "--variant=minbase", "--components=main", f"--include={','.join(PACKAGES)}",
         codename, str(target), mirror])
    # what the image does not need: the downloaded .debs and apt's lists
    for sub in ("var/cache/apt/archives", "var/lib/apt/lists"):
        d = target / sub
        for p in d.glob("*"):
            if p.is_file():
                p.unlink()


def image_python(target: Path):
    """The python3 of the debootstrapped tree, run in it (major.minor.micro)."""
    return run(["chroot", str(target), "/usr/bin/python3", "-c",
                "import platform; print(platform.python_version())"]).strip()


def docker_import(target: Path, key, codename, mirror, python_version):
    changes = ["ENV PIP_NO_INDEX=1", f"ENV PIP_FIND_LINKS={WHEELHOUSE}", "ENV LANG=C.UTF-8",
               f"LABEL {KEY_LABEL}={key}", f"LABEL org.formation.base.debian={codename}",
               f"LABEL org.formation.base.python={python_version}", 'CMD ["python3"]']
    argv = ["docker", "import"]
    for c in changes:
        argv += ["--change", c]
    argv += ["-", IMAGE]
    tar = subprocess.Popen(["tar", "--numeric-owner", "-C", str(target), "-c", "."], stdout=subprocess.PIPE)
    try:
        p = subprocess.run(argv, stdin=tar.stdout, capture_output=True, text=True)
    finally:
        tar.stdout.close()
        tar.wait()
    if p.returncode != 0 or tar.returncode != 0:
        raise BuildError(f"docker import failed: {p.stderr.strip()}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="rebuild even when the image is up to date")
    ap.add_argument("--key", action="store_true", help="print the cache key and exit")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    try:
        rel = os_release()
        if rel.get("ID") != "debian" and "debian" not in rel.get("ID_LIKE", ""):
            raise BuildError(f"this is not a Debian machine ({rel.get('PRETTY_NAME')}); "
                             "the base image is made by debootstrap of the machine's Debian release")
        codename = rel.get("VERSION_CODENAME") or ""
        if not codename:
            raise BuildError("/etc/os-release has no VERSION_CODENAME")
        mirror = debian_mirror(codename)
        py = release_python()
        check_python(py)
        reqs = pinned_requirements()
        key = cache_key(codename, mirror, py, reqs)
        if args.key:
            print(key)
            return 0
        if shutil.which("docker") is None:
            raise BuildError("no docker command")
        if not args.force and image_key() == key:
            log(f"{IMAGE} is up to date (Debian {codename}, python3 {py}, key {key}); nothing to do")
            return 0
        if os.geteuid() != 0:
            raise BuildError("debootstrap needs root: run `sudo make base-image`")
        ensure_debootstrap()
        log(f"Debian {codename} from {mirror} (this machine's apt source), python3 {py}")
        with tempfile.TemporaryDirectory(prefix="formation-base-", dir="/var/tmp") as tmp:
            target = Path(tmp) / "root"
            t = time.monotonic()
            debootstrap(target, codename, mirror)
            got = image_python(target)
            check_python(got)
            log(f"debootstrap done in {time.monotonic() - t:.0f} s (python3 {got} in the tree)")
            t = time.monotonic()
            wheels = wheelhouse(target / WHEELHOUSE.lstrip("/"), reqs, got)
            log(f"wheelhouse: {len(wheels)} wheels in {time.monotonic() - t:.0f} s ({', '.join(reqs)})")
            t = time.monotonic()
            docker_import(target, key, codename, mirror, got)
            log(f"docker import done in {time.monotonic() - t:.0f} s")
        log(f"built {IMAGE} (key {key}) in {time.monotonic() - t0:.0f} s")
        return 0
    except BuildError as exc:
        print(f"base-image: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
