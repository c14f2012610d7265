"""Shared fixtures of the lewam Python tests. ctest (tests/python/CMakeLists.txt) sets LEWAM_BUILD_DIR to the build
tree whose python/ folder holds the package, whose bin/ holds lewam-infer / lewam-export and whose
share/lewam/demo.lwm is the demo model."""
import os
from pathlib import Path
import subprocess

import numpy as np
import pytest

BUILD = Path(os.environ.get("LEWAM_BUILD_DIR", Path(__file__).resolve().parents[2] / "build" / "release"))


@pytest.fixture(scope="session")
def build_dir():
    return BUILD


@pytest.fixture(scope="session")
def demo():
    path = BUILD / "share" / "lewam" / "demo.lwm"
    assert path.is_file(), f"{path} missing: build the demo-weights target"
    return str(path)


@pytest.fixture(scope="session")
def tool():
    def path(name):
        exe = BUILD / "bin" / name
        assert exe.is_file(), f"{exe} missing: build it"
        return str(exe)
    return path


def run(cmd, **kw):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False, **kw)


def images(seed, width=128, height=96):
    """Three seeded uint8 RGB camera images (head, left, right)."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8) for _ in range(3)]
