"""Every bad input raises the documented exception (docs/python.md, "Errors"); none crashes the interpreter."""
import numpy as np
import pytest

import lewam
from conftest import images


@pytest.fixture(scope="module")
def policy(demo):
    return lewam.Policy(demo, backend="cpu")


def test_images(policy):
    head, left, right = images(1)
    with pytest.raises(TypeError, match="head image: expected a numpy.ndarray"):
        policy.infer(head.tolist(), left, right, 0)
    with pytest.raises(TypeError, match="left image: dtype float32, expected uint8"):
        policy.infer(head, left.astype(np.float32), right, 0)
    with pytest.raises(ValueError, match=r"right image: shape \(96, 128\), expected \(H, W, 3\)"):
        policy.infer(head, left, right[:, :, 0], 0)
    with pytest.raises(ValueError, match="not a 4:3 image"):
        policy.infer(head[:, :100], left, right, 0)
    with pytest.raises(ValueError, match="not packed RGB rows"):
        policy.infer(np.asfortranarray(head), left, right, 0)
    with pytest.raises(ValueError, match="not packed RGB rows"):
        policy.infer(head[:, :, ::-1], left, right, 0)  # BGR view: no silent copy
    with pytest.raises(ValueError, match="exceeds the runtime"):
        policy.infer(np.zeros((6000, 8000, 3), np.uint8), left, right, 0)


def test_noise_task_and_out(policy):
    imgs = images(2)
    H, A = policy.horizon, policy.action_dim
    nan = np.zeros((H, A), np.float32)
    nan[3, 4] = np.nan
    with pytest.raises(ValueError, match="noise: element 46 is not finite"):
        policy.infer(*imgs, 0, noise=nan)
    with pytest.raises(ValueError, match=r"noise: shape \(14, 32\)"):
        policy.infer(*imgs, 0, noise=np.zeros((A, H), np.float32))
    with pytest.raises(TypeError, match="noise: dtype float64"):
        policy.infer(*imgs, 0, noise=np.zeros((H, A)))
    with pytest.raises(ValueError, match="out of range: the model has"):
        policy.infer(*imgs, 99)
    with pytest.raises(ValueError, match="out of range"):
        policy.infer(*imgs, -1)
    with pytest.raises(TypeError, match="got bool"):
        policy.infer(*imgs, True)
    with pytest.raises(TypeError, match="got float"):
        policy.infer(*imgs, 1.0)
    ro = np.zeros((H, A), np.float32)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        policy.infer(*imgs, 0, out=ro)
    # The Policy is still usable after all of that.
    assert policy.infer(*imgs, 0).shape == (H, A)


def test_files(tmp_path, demo):
    with pytest.raises(lewam.Error, match="cannot open"):
        lewam.Policy(str(tmp_path / "missing.lwm"))
    junk = tmp_path / "junk.lwm"
    junk.write_bytes(b"not a weight file" * 100)
    with pytest.raises(lewam.Error, match="bad magic"):
        lewam.Policy(str(junk))
    with pytest.raises(lewam.Error, match="bad magic"):
        lewam.inspect(str(junk))
    data = bytearray(open(demo, "rb").read())
    data[len(data) // 2] ^= 0xFF
    flipped = tmp_path / "flipped.lwm"
    flipped.write_bytes(bytes(data))
    with pytest.raises(lewam.Error, match="checksum|CRC"):
        lewam.inspect(str(flipped))
    assert isinstance(lewam.Error("x"), RuntimeError)
    with pytest.raises(ValueError, match="backend"):
        lewam.Policy(demo, backend="cuda")
    with pytest.raises(ValueError, match="threads"):
        lewam.Policy(demo, threads=99)
    with pytest.raises(ValueError, match="isa"):
        lewam.Policy(demo, isa="sse9")


def test_int8_file_on_gles_is_refused(tmp_path):
    out = tmp_path / "int8.lwm"
    lewam.export(None, str(out), dtype="int8", synthetic="tiny")
    with pytest.raises(lewam.Error, match="int8"):
        lewam.Policy(str(out), backend="gles")
    assert lewam.Policy(str(out), backend="cpu").infer(*images(3), 0).shape[1] == 14


def test_export_errors(tmp_path):
    with pytest.raises(lewam.Error, match="not a directory"):
        lewam.export(str(tmp_path / "nope"), str(tmp_path / "x.lwm"))
    with pytest.raises(ValueError, match="dtype"):
        lewam.export(None, str(tmp_path / "x.lwm"), dtype="f16", synthetic="tiny")
    with pytest.raises(ValueError, match="exactly one of"):
        lewam.export(None, str(tmp_path / "x.lwm"))
    bad = tmp_path / "tasks.json"
    bad.write_text('{"a": 0, "b": 2}')
    with pytest.raises(lewam.Error, match="no task has id 1"):
        lewam.export(None, str(tmp_path / "x.lwm"), synthetic="tiny", tasks=str(bad))
    bad.write_text('{"a": 0, "b": 1}')
    with pytest.raises(lewam.Error, match="2 task names for a model with num_tasks"):
        lewam.export(None, str(tmp_path / "x.lwm"), synthetic="tiny", tasks=str(bad))
