"""Deployment files: docker-compose.yml validates, every service runs a real CLI invocation,
and the Dockerfile's ENTRYPOINT/CMD/USER/VOLUME agree with compose.

No Docker engine is needed: `docker-compose config` (or `docker compose config`) only reads the file.
"""
from __future__ import annotations

import contextlib
import fnmatch
import io
import json
import os
import re
import shlex
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"

# Secure by default (once `formation keys` exists): a one-shot `keys` service makes the keys into a
# volume, and every role speaks mutual TLS with them (tls/ endpoints, FORMATION_KEYS).
SECURE = "\n  keys:" in COMPOSE.read_text()
ENDPOINT = "tls/router:7447" if SECURE else "tcp/router:7447"
ROLES = {"router": "router", "tracker": "tracker", "supervisor": "supervisor",
         **{f"agent{i}": "agent" for i in range(1, 5)}, **({"keys": "keys"} if SECURE else {})}
ONE_SHOT = {"keys"}
# flag dest -> environment variable (the runtime's contract: a flag wins over its variable)
ENV_OF = {"listen": "FORMATION_LISTEN", "connect": "FORMATION_CONNECT", "fleet": "FORMATION_FLEET",
          "id": "FORMATION_ID", "config": "FORMATION_CONFIG", "out": "FORMATION_OUT", "keys": "FORMATION_KEYS"}


# ---------------------------------------------------------------- helpers
def _clean_env():
    """The caller's environment without FORMATION_* (so compose interpolation uses the file's defaults)."""
    return {k: v for k, v in os.environ.items() if not k.startswith("FORMATION_")}


def _compose_tool():
    """(argv prefix, kind) of a compose implementation that can run `config`, or None."""
    if shutil.which("docker-compose"):
        return ["docker-compose"], "v1"
    if shutil.which("docker"):
        r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True, timeout=30)
        if r.returncode == 0:
            return ["docker", "compose"], "v2"
    return None


def _yaml_to_obj(text, tool):
    """Parse YAML: with PyYAML if importable, else with the interpreter that runs docker-compose v1."""
    try:
        import yaml  # noqa: F401
        return yaml.safe_load(text)
    except ImportError:
        pass
    exe = shutil.which(tool[0])
    with open(exe, "rb") as f:
        first = f.readline().decode(errors="replace").strip()
    if not first.startswith("#!"):
        pytest.fail(f"cannot parse YAML: no PyYAML here and {exe} is not a Python script")
    interp = shlex.split(first[2:])
    r = subprocess.run([*interp, "-c", "import sys, json, yaml; print(json.dumps(yaml.safe_load(sys.stdin)))"],
                       input=text, capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        pytest.fail(f"cannot parse YAML with {interp}: {r.stderr}")
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def compose():
    """The compose file as docker-compose resolves it (validated by `config`)."""
    tool = _compose_tool()
    if tool is None:
        pytest.skip("neither the docker-compose binary nor the `docker compose` plugin is installed; "
                    "cannot validate docker-compose.yml")
    argv, kind = tool
    base = [*argv, "-f", str(COMPOSE), "--project-directory", str(ROOT)]
    extra = ["--format", "json"] if kind == "v2" else []
    r = subprocess.run([*base, "config", *extra], capture_output=True, text=True, timeout=60,
                       cwd=ROOT, env=_clean_env())
    assert r.returncode == 0, f"`{' '.join(argv)} config` rejects docker-compose.yml:\n{r.stderr}"
    data = json.loads(r.stdout) if kind == "v2" else _yaml_to_obj(r.stdout, argv)
    assert isinstance(data, dict) and "services" in data, data
    return data


def _parse(argv, env, monkeypatch):
    """Parse ``argv`` with the real CLI under exactly ``env``'s FORMATION_* variables."""
    from formation.cli import build_parser
    for k in list(os.environ):
        if k.startswith("FORMATION_"):
            monkeypatch.delenv(k)
    for k, v in env.items():
        if k.startswith("FORMATION_"):
            monkeypatch.setenv(k, str(v))
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(err):
            ns = build_parser().parse_args([str(a) for a in argv])
    except SystemExit as exc:
        pytest.fail(f"`formation {' '.join(map(str, argv))}` (FORMATION_* = "
                    f"{ {k: v for k, v in env.items() if k.startswith('FORMATION_')} }) "
                    f"is not a valid invocation of the CLI (argparse exited {exc.code}):\n{err.getvalue()}")
    finally:
        for k in list(os.environ):
            if k.startswith("FORMATION_"):
                monkeypatch.delenv(k)
    return {k: v for k, v in vars(ns).items() if not callable(v)}


def _command(service):
    cmd = service.get("command")
    if isinstance(cmd, str):
        cmd = shlex.split(cmd)
    assert isinstance(cmd, list) and cmd, f"service has no command: {service}"
    return [str(c) for c in cmd]


def _as_list(v):
    if v is None:
        return []
    if isinstance(v, (list, tuple)):
        out = []
        for x in v:
            out.extend(_as_list(x))
        return out
    return [s.strip() for s in str(v).split(",") if s.strip()]


def _env_of(service):
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) if "=" in e else (e, "") for e in env)
    return {k: ("" if v is None else str(v)) for k, v in env.items()}


def _flag(cmd, name):
    """Value following ``name`` in ``cmd`` (all of them for repeated flags)."""
    vals = [cmd[i + 1] for i, a in enumerate(cmd[:-1]) if a == name]
    vals += [a.split("=", 1)[1] for a in cmd if a.startswith(name + "=")]
    return vals


def _dockerfile():
    """Dockerfile instructions as (KEYWORD, argument text), continuation lines joined."""
    text = DOCKERFILE.read_text()
    text = re.sub(r"\\\s*\n", " ", text)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        kw, _, rest = line.partition(" ")
        out.append((kw.upper(), rest.strip()))
    return out


def _exec_form(arg):
    try:
        v = json.loads(arg)
    except json.JSONDecodeError:
        return None
    return v if isinstance(v, list) and all(isinstance(x, str) for x in v) else None


# ---------------------------------------------------------------- compose
def test_compose_services(compose):
    services = compose["services"]
    assert set(services) == set(ROLES), f"services {sorted(services)}, want {sorted(ROLES)}"
    for name, svc in services.items():
        cmd = _command(svc)
        assert cmd[0] == ROLES[name], f"{name}: command {cmd} should start with the role {ROLES[name]!r}"
        assert cmd[0] != "formation", f"{name}: the image's ENTRYPOINT is already `formation`"
    # the router listens on all interfaces of its container, on 7447, and publishes it
    router = services["router"]
    assert _flag(_command(router), "--listen") == [ENDPOINT.split("/")[0] + "/0.0.0.0:7447"]
    ports = json.dumps(router.get("ports", []))
    assert "7447" in ports, f"router must publish 7447/tcp: {router.get('ports')}"
    assert "healthcheck" in router, "router needs a healthcheck so the clients start after it listens"
    for name in ROLES:
        if name in ("router", *ONE_SHOT):
            continue
        svc = services[name]
        cmd = _command(svc)
        assert _flag(cmd, "--connect") == [ENDPOINT], f"{name}: explicit endpoint {ENDPOINT} expected: {cmd}"
        assert _env_of(svc).get("FORMATION_CONNECT") == ENDPOINT, f"{name}: FORMATION_CONNECT"
        if name != "supervisor":      # the supervisor's fleet is its config's [experiment] fleet
            assert _env_of(svc).get("FORMATION_FLEET"), f"{name}: FORMATION_FLEET must be set (one fleet for all)"
        deps = svc.get("depends_on") or {}
        assert "router" in deps, f"{name} must depend on the router"
        if isinstance(deps, dict):
            assert deps["router"].get("condition") == "service_healthy", f"{name}: wait for a healthy router"
    assert "FORMATION_CONNECT" not in _env_of(router), "the router must not connect to itself"
    fleets = {_env_of(services[n]).get("FORMATION_FLEET") for n in ROLES if n not in ("router", "supervisor", *ONE_SHOT)}
    assert len(fleets) == 1, f"every role must use the same fleet, got {fleets}"
    for i in range(1, 5):
        cmd = _command(services[f"agent{i}"])
        assert _flag(cmd, "--id") == [str(i)], f"agent{i}: --id {i} expected: {cmd}"
        assert _env_of(services[f"agent{i}"]).get("FORMATION_ID") == str(i)


def test_compose_supervisor_results_volume(compose):
    sup = compose["services"]["supervisor"]
    cmd = _command(sup)
    assert _flag(cmd, "--config") == ["experiments/scenario1.toml"], cmd
    out = _flag(cmd, "--out")
    assert len(out) == 1 and out[0].startswith("/results/"), f"--out must be inside the /results volume: {cmd}"
    vols = sup.get("volumes") or []
    named = [v for v in vols if isinstance(v, dict) and v.get("type") == "volume" and v.get("target") == "/results"]
    named += [v for v in vols if isinstance(v, str) and v.split(":")[1:2] == ["/results"]
              and not v.startswith((".", "/"))]
    assert named, f"supervisor must mount a named volume at /results: {vols}"
    source = named[0]["source"] if isinstance(named[0], dict) else named[0].split(":")[0]
    assert source in (compose.get("volumes") or {}), f"volume {source!r} is not declared at top level"
    # the config comes from the repository's experiments/ (mounted over the image's copy)
    exp = [v for v in vols if isinstance(v, dict) and v.get("target") == "/app/experiments"]
    exp += [v for v in vols if isinstance(v, str) and v.split(":")[1:2] == ["/app/experiments"]]
    assert exp, f"supervisor should mount ./experiments at /app/experiments: {vols}"


def test_compose_file_documents_abort_on_container_exit():
    head = []
    for line in COMPOSE.read_text().splitlines():
        if not line.startswith("#"):
            break
        head.append(line)
    head = "\n".join(head)
    assert "--abort-on-container-exit" in head, "the header comment must say how `up` ends"
    assert "docker compose up" in head


def test_scenario1_config_exists_and_fleet_matches(compose):
    """The supervisor's config is in the repository, is valid, and names the fleet the tracker and
    agents are started with (the supervisor takes its fleet from the config)."""
    path = ROOT / "experiments" / "scenario1.toml"
    assert path.is_file(), f"{path.relative_to(ROOT)} (the supervisor's config in compose) does not exist yet"
    from formation import config
    raw = tomllib.loads(path.read_text())
    if "sweep" in raw:
        try:
            from formation import sweep
        except ImportError as exc:
            pytest.fail(f"{path.name} has a [sweep] table but the runtime has no sweep support: {exc}")
        base, _specs = sweep.load_sweep(str(path))
    else:
        base = config.load(str(path))
    fleet = base["experiment"]["fleet"]
    for name in ROLES:
        if name in ("router", "supervisor", *ONE_SHOT):
            continue
        got = _env_of(compose["services"][name]).get("FORMATION_FLEET")
        assert got == fleet, (f"{name}: FORMATION_FLEET={got!r} but {path.name} runs fleet {fleet!r}; "
                              "the supervisor would wait for participants that never show up")


@pytest.mark.parametrize("name", sorted(ROLES))
def test_compose_command_is_real_cli_invocation(compose, name, monkeypatch):
    """Each command parses with the real parser; flags alone suffice; the environment variables
    the service sets resolve to the same arguments as its flags (flag and variable never drift)."""
    svc = compose["services"][name]
    cmd = _command(svc)
    env = _env_of(svc)
    _parse(cmd, {}, monkeypatch)                       # the flags alone are a complete invocation
    if name in ONE_SHOT:                               # `formation keys` has flags only
        return
    with_env = _parse(cmd, env, monkeypatch)           # as the container runs it
    from_env = _parse([cmd[0]], env, monkeypatch)      # the role name alone, settings from FORMATION_*
    for dest, var in ENV_OF.items():
        if var in env:
            assert dest in with_env, f"{name}: sets {var} but the {cmd[0]!r} parser has no --{dest}"
            assert _as_list(with_env[dest]) == _as_list(env[var]), \
                f"{name}: --{dest} is {with_env[dest]!r} but {var}={env[var]!r}"
    assert from_env == with_env, (f"{name}: `formation {cmd[0]}` with the service's environment resolves to "
                                  f"{from_env}, but its command line resolves to {with_env}")


# ---------------------------------------------------------------- Dockerfile
def test_dockerfile_entrypoint_cmd_user_volume(monkeypatch):
    ins = _dockerfile()
    kws = [k for k, _ in ins]
    # the base image is a build argument whose default is the official image (users with internet)
    assert kws[:2] == ["ARG", "FROM"], f"the Dockerfile starts with ARG BASE_IMAGE=..., FROM ${{BASE_IMAGE}}: {ins[:2]}"
    name, _, default = ins[0][1].partition("=")
    assert name == "BASE_IMAGE" and re.fullmatch(r"python:3\.11(\.\d+)?-slim", default), f"base image: {ins[0]}"
    assert ins[1][1] in ("${BASE_IMAGE}", "$BASE_IMAGE"), f"FROM must use the build argument: {ins[1]}"
    assert any(k == "RUN" and re.search(r"pip install (\S*/src|\.)(\s|$)", a) for k, a in ins), \
        "the image must `pip install` the project itself"
    entry = [a for k, a in ins if k == "ENTRYPOINT"]
    assert len(entry) == 1 and _exec_form(entry[0]) == ["formation"], f"ENTRYPOINT must be [\"formation\"]: {entry}"
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert "formation" in scripts, "the ENTRYPOINT is the `formation` console script of pyproject.toml"
    users = [a for k, a in ins if k == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0"), f"the image must run as a non-root user: {users}"
    vols = " ".join(a for k, a in ins if k == "VOLUME")
    assert "/results" in vols, "the results directory must be a VOLUME"
    assert any(k == "EXPOSE" and "7447" in a for k, a in ins), "EXPOSE 7447 (the router port)"
    workdir = [a for k, a in ins if k == "WORKDIR"]
    assert workdir and workdir[-1] == "/app", "compose's relative --config experiments/... needs WORKDIR /app"
    assert any("/app/experiments" in a for k, a in ins if k in ("RUN", "COPY")), "experiments/ must be in the image"
    # the default CMD is a valid invocation too (argparse's --help exits 0)
    cmd = [a for k, a in ins if k == "CMD"]
    assert len(cmd) == 1 and _exec_form(cmd[0]), f"CMD must be one exec-form list: {cmd}"
    from formation.cli import build_parser
    try:
        build_parser().parse_args(_exec_form(cmd[0]))
    except SystemExit as exc:
        assert exc.code in (0, None), f"image CMD {cmd[0]} is not a valid `formation` invocation"


def test_compose_uses_the_dockerfile_image(compose):
    for name, svc in compose["services"].items():
        build = svc.get("build")
        ctx = build.get("context") if isinstance(build, dict) else build
        assert ctx and Path(ctx).resolve() == ROOT, f"{name}: build context must be the repository root: {build}"
        dockerfile = build.get("dockerfile", "Dockerfile") if isinstance(build, dict) else "Dockerfile"
        assert Path(ROOT, dockerfile).resolve() == DOCKERFILE.resolve(), f"{name}: uses {dockerfile}"
        assert "entrypoint" not in svc, f"{name}: must keep the image's ENTRYPOINT `formation`"
    images = {svc.get("image") for svc in compose["services"].values()}
    assert len(images) == 1 and None not in images, f"one image for every role, got {images}"


def test_compose_base_image_health_and_limits(compose):
    """FORMATION_BASE_IMAGE reaches the build (default: the official image); every service has a
    Zenoh healthcheck for its own role and a memory limit; the long-lived roles restart on failure."""
    for name, svc in compose["services"].items():
        args = (svc.get("build") or {}).get("args") or {}
        if isinstance(args, list):
            args = dict(a.split("=", 1) for a in args)
        assert args.get("BASE_IMAGE") == "python:3.11-slim", f"{name}: build args {args}"
        if name in ONE_SHOT:
            assert str(svc.get("restart")) == "no" and svc.get("mem_limit"), f"{name}: one-shot, limited"
            continue
        test = (svc.get("healthcheck") or {}).get("test")
        assert test and list(test)[:4] == ["CMD", "python", "-m", "formation.health"], f"{name}: healthcheck {test}"
        assert list(test)[4] == ROLES[name], f"{name}: its healthcheck probes {test[4]!r}, not its role"
        assert svc.get("mem_limit"), f"{name}: no memory limit"
        want = "no" if name == "supervisor" else "on-failure"
        assert str(svc.get("restart")) == want, f"{name}: restart {svc.get('restart')!r}, want {want!r}"
    text = COMPOSE.read_text()
    assert "${FORMATION_BASE_IMAGE:-python:3.11-slim}" in text


def test_compose_is_secure_by_default_when_the_project_has_keys(compose):
    """Once `formation keys` exists, the stack uses it: the keys service fills the `keys` volume, every
    role waits for it, mounts it read-only and speaks mutual TLS (FORMATION_KEYS=/keys, tls/ endpoints)."""
    from formation.cli import build_parser
    sub = next(a for a in build_parser()._actions if getattr(a, "choices", None) and "router" in a.choices)
    if "keys" not in sub.choices:
        pytest.skip("`formation keys` is missing (issue 9), so the stack cannot be secure yet")
    assert SECURE, "`formation keys` exists, but docker-compose.yml has no keys service"
    services = compose["services"]
    keys = services["keys"]
    assert _command(keys)[:3] == ["keys", "--out", "/keys"] and _flag(_command(keys), "--robots") == ["4"]
    for name in ROLES:
        if name in ONE_SHOT:
            continue
        svc = services[name]
        assert _env_of(svc).get("FORMATION_KEYS") == "/keys", f"{name}: FORMATION_KEYS=/keys"
        vols = json.dumps(svc.get("volumes") or [])
        assert "/keys" in vols, f"{name}: must mount the keys volume: {vols}"
        deps = svc.get("depends_on") or {}
        assert isinstance(deps, dict) and deps.get("keys", {}).get("condition") == "service_completed_successfully", \
            f"{name}: must wait for the keys service: {deps}"
    assert "keys" in (compose.get("volumes") or {})


def test_dockerignore_keeps_what_the_build_needs():
    pats = [p.strip() for p in DOCKERIGNORE.read_text().splitlines() if p.strip() and not p.startswith("#")]
    needed = ["pyproject.toml", "README.md", "experiments/paper-1.toml"]
    pkg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    needed += [f"{d}/__init__.py" for d in pkg.get("package-dir", {}).values()]
    for path in needed:
        for p in pats:
            neg = p.startswith("!")
            pat = p.lstrip("!").rstrip("/")
            hit = fnmatch.fnmatch(path, pat) or fnmatch.fnmatch(path, pat + "/*") or \
                fnmatch.fnmatch(path.split("/")[0], pat)
            assert neg or not hit, f".dockerignore pattern {p!r} drops {path}, which the image build needs"
    for junk in (".venv", ".git", "results"):
        assert junk in pats, f".dockerignore should exclude {junk}"
