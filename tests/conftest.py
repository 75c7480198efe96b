"""Shared, generic test helpers (keep this small: only things several test files need)."""
from __future__ import annotations

import copy
import os
import subprocess
import sys

import numpy as np
import pytest

from formation import config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FORMATION_BIN = os.path.join(os.path.dirname(sys.executable), "formation")


def resolved(raw: dict | None = None) -> dict:
    """A resolved configuration from a raw (TOML-shaped) dict; every missing key defaulted."""
    return config.resolve(copy.deepcopy(raw or {}))


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (scipy is not a dependency).

    Works for defective matrices (repeated eigenvalues with Jordan blocks), unlike an
    eigendecomposition. Accurate to ~1e-14 relative for the small matrices of the tests.
    """
    M = np.asarray(M, dtype=float)
    n = M.shape[0]
    norm = np.linalg.norm(M, 1)
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0 else 0
    A = M / 2.0 ** s
    E = np.eye(n)
    term = np.eye(n)
    for j in range(1, 25):
        term = term @ A / j
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def run_formation(args, cwd=None, timeout=120):
    """Run the installed ``formation`` console script; returns the CompletedProcess (text mode)."""
    exe = FORMATION_BIN if os.path.exists(FORMATION_BIN) else None
    cmd = [exe, *args] if exe else [sys.executable, "-m", "formation.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd or REPO, timeout=timeout)


@pytest.fixture
def write_toml(tmp_path):
    """``write_toml(text, name="cfg.toml") -> path`` of a config file under tmp_path."""
    def _write(text, name="cfg.toml"):
        p = tmp_path / name
        p.write_text(text)
        return str(p)
    return _write
