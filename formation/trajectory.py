"""Reference trajectories r_i(t) with analytic velocity and acceleration.

Every kind is a centre path ``c(t)`` plus a rigid, non-rotating formation
offset per robot: ``r_i(t) = c(t) + (d_i, 0)`` with
``d_i = ((m+1)/2 - i) * spacing`` (m), so robot 1 is the right-most, robot m
the left-most, and every ``|r_i - r_j|`` is constant (docs/design.md, "References and topologies").
Hence ``r'_i = c'`` (m/s) and ``r''_i = c''`` (m/s^2) for every robot.

Kinds:

``platoon-rectangle``
    The rounded rectangle at distance ``R = corner_radius`` around the box
    ``[-a/2, a/2] x [-b/2, b/2]`` (``a = length_x``, ``b = length_y``), driven
    clockwise at constant speed ``v = speed`` from ``(0, b/2 + R)`` heading +x.
    ``c' = v t_hat`` is continuous; ``c'' = v psi' n_left`` with
    ``psi' = -v/R`` on arcs and 0 on straights (it jumps at segment ends).
``circle``
    Radius ``radius`` about the origin, clockwise at constant speed from
    ``(0, radius)`` heading +x.
``figure-eight``
    ``c = (a/2 sin(W t), b/2 sin(2 W t))`` with ``W`` set so that the mean
    speed over a lap is ``speed``; the speed never reaches zero.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

KINDS = ("platoon-rectangle", "circle", "figure-eight")


def formation_offsets(robots: int, spacing: float) -> np.ndarray:
    """Rigid offsets ``(m, 2)``: ``d_i = ((m+1)/2 - i) spacing`` along x, 0 along y."""
    i = np.arange(1, robots + 1, dtype=float)
    off = np.zeros((robots, 2))
    off[:, 0] = ((robots + 1) / 2.0 - i) * spacing
    return off


def _rounded_rectangle_segments(a: float, b: float, R: float):
    """Segments ``(kind, length, start_point, start_heading)``; kind 0 straight, 1 clockwise arc."""
    segs = []
    p = np.array([0.0, b / 2 + R])
    psi = 0.0
    plan = [(0, a / 2), (1, math.pi * R / 2), (0, b), (1, math.pi * R / 2), (0, a),
            (1, math.pi * R / 2), (0, b), (1, math.pi * R / 2), (0, a / 2)]
    for kind, length in plan:
        segs.append((kind, length, p.copy(), psi))
        if kind == 0:
            p = p + length * np.array([math.cos(psi), math.sin(psi)])
        else:
            centre = p + R * np.array([math.sin(psi), -math.cos(psi)])
            psi = psi - length / R
            p = centre + R * np.array([-math.sin(psi), math.cos(psi)])
    return segs


@dataclass(frozen=True)
class CentrePath:
    """A centre path; ``at(t)`` returns ``(c, c', c'')`` as ``(2,)`` arrays (m, m/s, m/s^2)."""

    kind: str
    speed: float
    length_x: float = 1.0
    length_y: float = 0.5
    corner_radius: float = 0.25
    radius: float = 0.5

    def __post_init__(self):
        if self.kind == "platoon-rectangle":
            segs = _rounded_rectangle_segments(self.length_x, self.length_y, self.corner_radius)
            lengths = np.array([s[1] for s in segs])
            object.__setattr__(self, "_segs", segs)
            object.__setattr__(self, "_starts", np.concatenate([[0.0], np.cumsum(lengths)[:-1]]))
            object.__setattr__(self, "_perimeter", float(lengths.sum()))
            object.__setattr__(self, "_starts_list", self._starts.tolist())
            object.__setattr__(self, "_segs_f", [(k, n, tuple(p.tolist()), float(psi)) for k, n, p, psi in segs])
        elif self.kind == "figure-eight":
            A, B = self.length_x / 2, self.length_y / 2
            phi = np.linspace(0.0, 2 * math.pi, 20001)
            ds = np.sqrt((A * np.cos(phi)) ** 2 + (2 * B * np.cos(2 * phi)) ** 2)
            lap = float(np.sum(0.5 * (ds[1:] + ds[:-1]) * np.diff(phi)))
            object.__setattr__(self, "_W", 2 * math.pi * self.speed / lap)
            object.__setattr__(self, "_perimeter", lap)
        elif self.kind == "circle":
            object.__setattr__(self, "_perimeter", 2 * math.pi * self.radius)
        else:
            raise ValueError(f"unknown trajectory kind {self.kind!r}; expected one of {KINDS}")

    @property
    def lap_time(self) -> float:
        """Seconds per lap."""
        return self._perimeter / self.speed

    def at(self, t: float):
        """``(c, c', c'')`` at t (s) as ``(2,)`` arrays (m, m/s, m/s^2)."""
        c, cd, cdd = self.at_floats(t)
        return np.array(c), np.array(cd), np.array(cdd)

    def at_floats(self, t: float):
        """``(c, c', c'')`` at t (s) as pairs of floats (what :meth:`at` puts in arrays)."""
        if self.kind == "platoon-rectangle":
            return self._rectangle(t)
        if self.kind == "circle":
            R, v = self.radius, self.speed
            ph = v * t / R
            s, c = math.sin(ph), math.cos(ph)
            return (R * s, R * c), (v * c, -v * s), (-(v * v / R) * s, -(v * v / R) * c)
        A, B, W = self.length_x / 2, self.length_y / 2, self._W
        s1, c1 = math.sin(W * t), math.cos(W * t)
        s2, c2 = math.sin(2 * W * t), math.cos(2 * W * t)
        return (A * s1, B * s2), (A * W * c1, 2 * B * W * c2), (-A * W * W * s1, -4 * B * W * W * s2)

    def _rectangle(self, t: float):
        v, R = self.speed, self.corner_radius
        s = math.fmod(v * t, self._perimeter)
        if s < 0:
            s += self._perimeter
        idx = bisect.bisect_right(self._starts_list, s) - 1
        kind, _length, (p0x, p0y), psi0 = self._segs_f[idx]
        sigma = s - self._starts_list[idx]
        if kind == 0:
            tx, ty = math.cos(psi0), math.sin(psi0)
            return (p0x + sigma * tx, p0y + sigma * ty), (v * tx, v * ty), (0.0, 0.0)
        cx, cy = p0x + R * math.sin(psi0), p0y + R * -math.cos(psi0)
        psi = psi0 - sigma / R
        sp, cp = math.sin(psi), math.cos(psi)
        vpd = v * (-v / R)                     # v psi', psi' = -v/R on a clockwise arc
        return (cx + R * -sp, cy + R * cp), (v * cp, v * sp), (vpd * -sp, vpd * cp)


class Reference:
    """References of the whole fleet: ``at(t) -> (r, r', r'')``, each ``(m, 2)``."""

    def __init__(self, path: CentrePath, robots: int, spacing: float):
        self.path = path
        self.robots = robots
        self.offsets = formation_offsets(robots, spacing)

    def at(self, t: float):
        c, cd, cdd = self.path.at(t)
        r = self.offsets + c
        rd = np.broadcast_to(cd, r.shape)
        rdd = np.broadcast_to(cdd, r.shape)
        return r, rd, rdd

    def at_rows(self, t: float, rows: slice):
        """``(r, r', r'')`` of the robots ``rows`` (a slice of 0-based ids): ``r`` ``(n, 2)``, and
        ``r'``, ``r''`` ``(1, 2)``, the same for every robot (they broadcast against n rows). What a
        robot brain needs per frame, without building the rest of the fleet (the same floats as
        those rows of :meth:`at`)."""
        c, cd, cdd = self.path.at(t)
        return self.offsets[rows] + c, cd[None, :], cdd[None, :]

    def positions(self, times, out=None) -> np.ndarray:
        """``r`` of every robot at each of ``times`` (s): ``(len(times), m, 2)``, written into ``out``
        when given. The same floats as ``at_rows(t, slice(None))[0]`` per time (``d_i + c(t)``),
        with one array operation for all of them instead of one per time."""
        c = np.array([self.path.at_floats(t)[0] for t in times], dtype=float).reshape(-1, 1, 2)
        if out is None:
            out = np.empty((c.shape[0], self.robots, 2))
        return np.add(self.offsets, c, out=out)

    def pose0(self) -> np.ndarray:
        """Reference poses ``(m, 3)`` at t = 0, heading along r'(0)."""
        r, rd, _ = self.at(0.0)
        out = np.zeros((self.robots, 3))
        out[:, :2] = r
        out[:, 2] = np.arctan2(rd[:, 1], rd[:, 0])
        return out


def from_config(traj) -> Reference:
    """Build the fleet reference from a resolved ``[trajectory]`` table (a dict)."""
    path = CentrePath(kind=traj["kind"], speed=traj["speed"], length_x=traj["length_x"],
                      length_y=traj["length_y"], corner_radius=traj["corner_radius"],
                      radius=traj["radius"])
    return Reference(path, traj["robots"], traj["spacing"])
