"""Shared fixtures of the lewam Python tests. ctest (tests/python/CMakeLists.txt) sets LEWAM_BUILD_DIR to the build
tree whose python/ folder holds the package, whose bin/ holds lewam-infer / lewam-export and whose
share/lewam/demo.lwm is the demo model. In a cross build the tests run on the target's interpreter under qemu, and
LEWAM_TOOL_EMULATOR (the emulator command line) is put in front of every tool from that bin/ folder."""
import os
from pathlib import Path
import shlex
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


EMULATOR = shlex.split(os.environ.get("LEWAM_TOOL_EMULATOR", ""))


def run(cmd, **kw):
    cmd = [str(c) for c in cmd]
    if EMULATOR and cmd and cmd[0].startswith(str(BUILD / "bin") + os.sep):
        cmd = EMULATOR + cmd
    return subprocess.run(cmd, capture_output=True, text=True, check=False, **kw)


def images(seed, width=128, height=96):
    """Three seeded uint8 RGB camera images (head, left, right)."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8) for _ in range(3)]
