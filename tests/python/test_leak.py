"""1,000 infer() calls leave the resident set flat (the runtime allocates nothing per call; the output arrays
are freed)."""
import os

import pytest

import lewam
from conftest import images


def rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif("libasan" in os.environ.get("LD_PRELOAD", ""),
                    reason="under ASan freed memory stays resident in its quarantine by design, so RSS measures "
                           "nothing; the release build runs this test")
def test_thousand_calls_keep_rss_flat(demo):
    p = lewam.Policy(demo, backend="cpu", threads=1)
    imgs = images(8)
    for _ in range(50):  # first-touch of every buffer, allocator warm-up
        p.infer(*imgs, 0)
    before = rss_bytes()
    for k in range(1000):
        p.infer(*imgs, k % 3)
        p.last_timings()
    grown = rss_bytes() - before
    # A leak of one 32x14 float32 chunk per call would be 1.8 MB here.
    assert grown < 512 * 1024, f"RSS grew by {grown} bytes over 1000 calls"
