"""lewam.export and lewam.inspect run the exporter and the reader lewam-export and the runtime use."""
import lewam
from conftest import run


def test_export_matches_lewam_export(tmp_path, tool):
    ours, theirs = tmp_path / "py.lwm", tmp_path / "cli.lwm"
    rep = lewam.export(None, str(ours), dtype="bf16", steps=4, synthetic="tiny", seed=3)
    r = run([tool("lewam-export"), "--synthetic", "tiny", "--seed", "3", "--dtype", "bf16", "--steps", "4", "--quiet",
             "-o", theirs])
    assert r.returncode == 0, r.stderr
    assert ours.read_bytes() == theirs.read_bytes()
    assert rep["file_bytes"] == ours.stat().st_size and rep["config"]["weight_dtype"] == "bf16"


def test_inspect(demo):
    info = lewam.inspect(demo)
    assert info["checksums"] == "verified"
    assert info["header"]["tensor_count"] == len(info["tensors"])
    names = [t["name"] for t in info["tensors"]]
    assert "task_embed" in names and "action.mean" in names
    t = info["tensors"][0]
    assert set(t) == {"name", "dtype", "layout", "shape", "offset", "nbytes", "crc32c"} and t["offset"] % 4096 == 0
    A = info["config"]["predictor"]["action_dim"]
    assert len(info["action_stats"]["mean"]) == A and min(info["action_stats"]["std"]) >= 1e-6
