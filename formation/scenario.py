"""A resolved configuration turned into the arrays the loop runs on.

Shared by the in-process reference simulation and by every process of the
distributed runtime, so they all derive the same frame period, references,
graph, initial poses and perturbation frames from the same config dict.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import topology, trajectory
from .controller import Gains
from .unicycle import wrap_angle


def frame_period(cfg) -> float:
    """Delta = 1 / camera_rate (s)."""
    return 1.0 / cfg["arena"]["camera_rate"]


def frame_count(cfg) -> int:
    """l = round(duration / Delta)."""
    return int(round(cfg["experiment"]["duration"] / frame_period(cfg)))


def first_frame_at_or_after(t, dt) -> int:
    """The first k with ``k * dt >= t`` (computed on the same floats as the loop's t_k)."""
    k = max(0, int(math.ceil(t / dt)))
    while k > 0 and (k - 1) * dt >= t:
        k -= 1
    while k * dt < t:
        k += 1
    return k


def adjacency(cfg) -> np.ndarray:
    """Receive-graph adjacency ``(m, m)`` from the ``[topology]`` table."""
    t, m = cfg["topology"], cfg["trajectory"]["robots"]
    if t.get("edges") is not None:
        return topology.from_edges(t["edges"], m)
    if t.get("generator") is not None:
        return topology.generate(t["generator"], m, t.get("k", 1))
    return topology.preset(t.get("preset") or "A", m)


def topology_label(cfg) -> str:
    t = cfg["topology"]
    if t.get("edges") is not None:
        return "edges:" + ",".join(t["edges"])
    if t.get("generator") is not None:
        return t["generator"] + (f"(k={t['k']})" if t["generator"] == "k-nearest" else "")
    return t.get("preset") or "A"


@dataclass
class Perturbation:
    frame: int
    robot: int            # 0-based
    offset: np.ndarray | None
    pose: np.ndarray | None

    def apply(self, q_i):
        """New pose of the robot: absolute ``pose`` or ``offset`` from the current one."""
        out = np.array(self.pose, dtype=float) if self.pose is not None else q_i + self.offset
        out[2] = wrap_angle(out[2])
        return out


def perturbations(entries, dt) -> list[Perturbation]:
    """Perturbation objects, in frame order, from validated ``[[perturbation]]`` entries
    (:func:`formation.config.perturbations`) at frame period dt (s)."""
    out = [Perturbation(first_frame_at_or_after(p["t"], dt), p["robot"] - 1,
                        None if p["offset"] is None else np.asarray(p["offset"], dtype=float),
                        None if p["pose"] is None else np.asarray(p["pose"], dtype=float))
           for p in entries]
    out.sort(key=lambda p: p.frame)
    return out


@dataclass
class Scenario:
    cfg: dict
    m: int
    dt: float
    frames: int
    reference: trajectory.Reference
    A: np.ndarray
    receivers: np.ndarray      # edge arrays sorted by receiver then sender (0-based)
    senders: np.ndarray
    gains: Gains
    pose0: np.ndarray           # (m, 3) initial true poses
    perturbations: list = field(default_factory=list)
    latency_frames: int = 0

    @property
    def seed(self) -> int:
        return self.cfg["experiment"]["seed"]

    @property
    def comm(self) -> dict:
        return self.cfg["communication"]

    @property
    def limits(self) -> tuple[float, float]:
        a = self.cfg["arena"]
        return a["wheel_speed_max"], a["axle_length"]

    def in_neighbours(self, i) -> list[int]:
        return topology.in_neighbours(self.A, i)


def build(cfg) -> Scenario:
    m = cfg["trajectory"]["robots"]
    dt = frame_period(cfg)
    ref = trajectory.from_config(cfg["trajectory"])
    A = adjacency(cfg)
    recv, send = np.nonzero(A)          # row-major: sorted by receiver, then sender
    pose0 = ref.pose0()
    for item in cfg["initial"]:
        pose0[item["robot"] - 1] += np.asarray(item["offset"], dtype=float)
    pose0[:, 2] = wrap_angle(pose0[:, 2])
    perts = perturbations(cfg["perturbation"], dt)
    latency_frames = int(round(cfg["arena"]["latency"] / dt))
    return Scenario(cfg=cfg, m=m, dt=dt, frames=frame_count(cfg), reference=ref, A=A,
                    receivers=recv.astype(np.intp), senders=send.astype(np.intp),
                    gains=Gains.from_config(cfg["gains"]), pose0=pose0,
                    perturbations=perts, latency_frames=latency_frames)
