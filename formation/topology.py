"""Communication topology as data: an adjacency matrix of the receive graph.

``A[i, j] = 1`` when robot i receives robot j's tracking error (edge ``j -> i``,
0-based indices here, 1-based robot ids in configs and on the wire). The set
of robots i receives from is ``N_i = {j : A[i, j] = 1}``. The Laplacian is
``L = D - A`` with ``D = diag(|N_i|)``.

Presets (docs/design.md, "References and topologies"; for four robots, they generalise to m robots):
A none, B complete, C undirected chain 1-2-..-m, D directed chain 1->2->..->m,
E undirected ring, F directed ring 1->2->..->m->1.
"""
from __future__ import annotations

import re

import numpy as np

PRESETS = {
    "A": "none",
    "B": "complete",
    "C": "path",
    "D": "directed-path",
    "E": "ring",
    "F": "directed-ring",
}
GENERATORS = ("none", "complete", "path", "directed-path", "ring", "directed-ring", "star", "k-nearest")
_EDGE = re.compile(r"^\s*(\d+)\s*->\s*(\d+)\s*$")


def generate(name: str, m: int, k: int = 1) -> np.ndarray:
    """Adjacency ``(m, m)`` of a named graph family on m robots.

    ``star``: robot 1 is the hub, exchanging with every other robot both ways.
    ``k-nearest``: undirected, each robot linked to the k nearest ids on each side
    along the platoon (a path of reach k).
    """
    A = np.zeros((m, m), dtype=np.int8)
    idx = np.arange(m)
    if name == "none":
        pass
    elif name == "complete":
        A[:] = 1
        A[idx, idx] = 0
    elif name in ("path", "directed-path"):
        A[idx[1:], idx[:-1]] = 1          # i receives from i-1
        if name == "path":
            A[idx[:-1], idx[1:]] = 1
    elif name in ("ring", "directed-ring"):
        if m >= 2:
            A[idx, (idx - 1) % m] = 1
            if name == "ring":
                A[idx, (idx + 1) % m] = 1
            A[idx, idx] = 0
    elif name == "star":
        A[0, 1:] = 1
        A[1:, 0] = 1
    elif name == "k-nearest":
        if k < 1:
            raise ValueError("k-nearest needs k >= 1")
        for d in range(1, k + 1):
            A[idx[d:], idx[:-d]] = 1
            A[idx[:-d], idx[d:]] = 1
    else:
        raise ValueError(f"unknown topology generator {name!r}; expected one of {GENERATORS}")
    return A


def preset(letter: str, m: int) -> np.ndarray:
    """Adjacency of preset A..F on m robots."""
    if letter not in PRESETS:
        raise ValueError(f"unknown topology preset {letter!r}; expected one of {sorted(PRESETS)}")
    return generate(PRESETS[letter], m)


def parse_edge(text: str, m: int) -> tuple[int, int]:
    """``"j->i"`` (robot i receives from robot j, 1-based) -> 0-based ``(i, j)``."""
    match = _EDGE.match(text) if isinstance(text, str) else None
    if not match:
        raise ValueError(f"edge {text!r} is not of the form \"j->i\"")
    j, i = int(match.group(1)), int(match.group(2))
    for r in (i, j):
        if not 1 <= r <= m:
            raise ValueError(f"edge {text!r} names robot {r}, but robots are 1..{m}")
    if i == j:
        raise ValueError(f"edge {text!r} is a self-loop")
    return i - 1, j - 1


def from_edges(edges, m: int) -> np.ndarray:
    """Adjacency from a list of ``"j->i"`` strings."""
    A = np.zeros((m, m), dtype=np.int8)
    for e in edges:
        i, j = parse_edge(e, m)
        A[i, j] = 1
    return A


def edges(A: np.ndarray) -> list[str]:
    """The ``"j->i"`` edge list (1-based) of an adjacency matrix, sorted by receiver."""
    return [f"{j + 1}->{i + 1}" for i, j in zip(*np.nonzero(A))]


def in_neighbours(A: np.ndarray, i: int) -> list[int]:
    """0-based ids robot i receives from."""
    return [int(j) for j in np.nonzero(A[i])[0]]


def out_neighbours(A: np.ndarray, j: int) -> list[int]:
    """0-based ids that receive robot j's error."""
    return [int(i) for i in np.nonzero(A[:, j])[0]]


def laplacian(A: np.ndarray) -> np.ndarray:
    """``L = diag(A 1) - A`` of the receive graph (``L_ii = |N_i|``, ``L_ij = -1`` for j in N_i)."""
    A = np.asarray(A, dtype=float)
    return np.diag(A.sum(axis=1)) - A
