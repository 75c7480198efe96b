"""--foxglove: a WebSocket client (subprotocol foxglove.sdk.v1) watches a run live.

It connects during a realtime run, is advertised the channels, subscribes to all of them and
receives messages for every robot; the run completes and its record is whole.
"""
from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
import time

import pytest
import websockets

from formation import launch
from runtime_helpers import ROOT, LiveSystem, summary, write_config

CONFIG = """
[experiment]
name = "live"
duration = 6.0
mode = "realtime"
fleet = "{fleet}"
[topology]
preset = "E"
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
"""

ROBOTS = 4
MESSAGE_DATA = 0x01        # server -> client binary opcode: uint32 subscription id, uint64 log time, payload


async def watch(url, deadline):
    """Subscribe to every channel advertised; returns ``(advertised topics, topic -> count, log times)``."""
    ws = None
    while ws is None:
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=2)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    assert ws.subprotocol == "foxglove.sdk.v1"
    topics, counts, times = {}, {}, []
    need = {f"/robot/{i}/{c}" for i in range(1, ROBOTS + 1) for c in ("pose", "measured", "error", "cmd")}
    need |= {"/scene", "/links", "/indicators"}
    next_sub = 1
    try:
        while time.monotonic() < deadline and not need <= {t for t, n in counts.items() if n >= 3}:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        topics[next_sub] = c["topic"]
                        subs.append({"id": next_sub, "channelId": c["id"]})
                        next_sub += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if raw[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", raw, 1)
                t = topics[sub]
                counts[t] = counts.get(t, 0) + 1
                times.append(log_time)
    finally:
        await ws.close()
    return set(topics.values()), counts, times


def test_live_view_during_a_run(tmp_path):
    fleet = "live1"
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet=fleet))
    port = launch.free_port()
    system = LiveSystem(tmp_path, agents=ROBOTS, fleet=fleet)
    sup = None
    try:
        sup = subprocess.Popen([sys.executable, "-m", "formation.cli", "supervisor", "--config", str(cfg),
                                "--out", str(tmp_path / "out"), "--connect", system.endpoint, "--wait", "30",
                                "--foxglove", f"127.0.0.1:{port}"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        advertised, counts, times = asyncio.run(watch(f"ws://127.0.0.1:{port}", time.monotonic() + 40))
        out, err = sup.communicate(timeout=60)
    finally:
        if sup is not None and sup.poll() is None:
            sup.kill()
            sup.wait()
        system.stop()
    assert sup.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in err                         # the supervisor prints the URL
    for i in range(1, ROBOTS + 1):
        for c in ("pose", "measured", "reference", "error", "cmd"):
            assert f"/robot/{i}/{c}" in advertised
            if c != "reference":
                assert counts.get(f"/robot/{i}/{c}", 0) >= 3, (i, c, counts)
    assert {"/scene", "/links", "/indicators", "/events"} <= advertised
    assert counts.get("/scene", 0) >= 3 and counts.get("/links", 0) >= 1
    # log times: wall clock at the run's start plus experiment time, so within this test's minute
    assert all(abs(t / 1e9 - time.time()) < 120 for t in times)
    s = summary(tmp_path / "out")
    assert s["complete"] and s["error"] is None


def test_bad_address_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "formation.cli", "run", "--config", "x.toml", "--out",
                        str(tmp_path / "o"), "--foxglove", "localhost:http"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == ["formation: error: --foxglove localhost:http: expected [HOST:]PORT "
                                             "with PORT in 0..65535"]


@pytest.mark.parametrize("text,expected", [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                           ("[::1]:0", ("::1", 0))])
def test_parse_address(text, expected):
    from formation import live
    assert live.parse_address(text) == expected
