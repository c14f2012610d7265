"""lewam.Policy against lewam-infer: the same images, task and noise give the same bytes, on every kernel path."""
import struct
import zlib

import numpy as np
import pytest

import lewam
from conftest import images, run


def write_png(path, rgb):
    """An 8-bit RGB PNG (lossless, filter 0 on every row): lewam-infer decodes exactly these pixels."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) +
                     chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def write_inputs(tmp, imgs, noise):
    paths = []
    for name, img in zip(("head", "left", "right"), imgs):
        p = tmp / f"{name}.png"
        write_png(p, img)
        paths.append(p)
    noise_path = tmp / "noise.f32"
    noise.astype("<f4").tofile(noise_path)
    return paths, noise_path


def infer_cli(tool, tmp, weights, paths, noise_path, task, isa):
    dump = tmp / f"dump-{isa}-{task}"
    dump.mkdir()
    r = run([tool("lewam-infer"), "--weights", weights, "--head", paths[0], "--left", paths[1], "--right", paths[2],
             "--task", task, "--noise", noise_path, "--backend", "cpu", "--isa", isa, "--threads", "2",
             "--dump-stages", dump, "--output", dump / "actions.json"])
    assert r.returncode == 0, r.stderr
    return np.fromfile(dump / "actions.f32", dtype="<f4")


@pytest.mark.parametrize("isa", lewam.supported_isas())
def test_infer_is_bit_identical_to_lewam_infer(tmp_path, tool, demo, isa):
    p = lewam.Policy(demo, backend="cpu", threads=2, isa=isa)
    imgs = images(7)
    noise = np.random.default_rng(3).standard_normal((p.horizon, p.action_dim)).astype(np.float32)
    paths, noise_path = write_inputs(tmp_path, imgs, noise)
    for task in (0, 2):
        ours = p.infer(*imgs, task, noise=noise)
        assert ours.shape == (p.horizon, p.action_dim) and ours.dtype == np.float32
        theirs = infer_cli(tool, tmp_path, demo, paths, noise_path, task, isa)
        assert ours.tobytes() == theirs.tobytes(), f"isa {isa} task {task}: Policy.infer differs from lewam-infer"
    # A different task gives a different chunk: the comparison above can fail.
    assert not np.array_equal(p.infer(*imgs, 0, noise=noise), p.infer(*imgs, 1, noise=noise))


def test_padded_rows_read_in_place(demo):
    p = lewam.Policy(demo, backend="cpu")
    imgs = images(11)
    noise = p.draw_noise()
    wide = [np.zeros((96, 160, 3), np.uint8) for _ in imgs]
    for w, img in zip(wide, imgs):
        w[:, :128] = img
    views = [w[:, :128] for w in wide]  # row stride 480 bytes, pixels packed: no copy needed
    assert not views[0].flags.c_contiguous
    assert np.array_equal(p.infer(*views, 0, noise=noise), p.infer(*imgs, 0, noise=noise))


def test_draw_noise_is_the_stream_infer_uses(demo):
    imgs = images(5)
    a = lewam.Policy(demo, backend="cpu", noise_seed=9)
    b = lewam.Policy(demo, backend="cpu", noise_seed=9)
    n = a.draw_noise()
    assert n.shape == (a.horizon, a.action_dim) and np.isfinite(n).all()
    assert a.infer(*imgs, 0, noise=n).tobytes() == b.infer(*imgs, 0).tobytes()
    b.reseed_noise(9)
    assert np.array_equal(b.draw_noise(), n)


def test_out_buffer_and_metadata(demo):
    p = lewam.Policy(demo, backend="cpu")
    out = np.empty((p.horizon, p.action_dim), np.float32)
    r = p.infer(*images(1), 0, noise=np.zeros_like(out), out=out)
    assert r is out or np.shares_memory(r, out)
    cfg = p.config
    assert cfg["predictor"]["horizon"] == p.horizon and cfg["predictor"]["action_dim"] == p.action_dim
    assert p.backend.startswith("cpu")
    t = p.last_timings()
    assert t["total_ms"] > 0 and len(t["step_ms"]) == cfg["schedule"]["steps"]


def test_task_names_from_the_file(tmp_path, tool, demo):
    info = lewam.inspect(demo)
    n = info["config"]["predictor"]["num_tasks"]
    names = {"task_" + (chr(97 + i) if i < 26 else "z" + chr(97 + i - 26)): i for i in range(n)}
    (tmp_path / "tasks.json").write_text(__import__("json").dumps(names))
    out = tmp_path / "named.lwm"
    r = run([tool("lewam-export"), "--synthetic", "tiny", "--seed", "1", "--quiet", "--tasks", tmp_path / "tasks.json",
             "-o", out])
    assert r.returncode == 0, r.stderr
    named = lewam.inspect(str(out))
    assert named["task_names"] == list(names) and named["header"]["version"] == "1.3"
    assert info["task_names"] == [] and info["header"]["version"] == "1.2"  # the world model's tensors, no names
    p = lewam.Policy(str(out), backend="cpu")
    imgs, noise = images(2), p.draw_noise()
    assert p.infer(*imgs, "task_c", noise=noise).tobytes() == p.infer(*imgs, 2, noise=noise).tobytes()
    # Same weights as the demo: only the names differ.
    assert p.infer(*imgs, 2, noise=noise).tobytes() == lewam.Policy(demo, backend="cpu").infer(*imgs, 2, noise=noise).tobytes()
    with pytest.raises(ValueError, match="unknown task \"nope\".*task_a, task_b"):
        p.infer(*imgs, "nope")
    with pytest.raises(ValueError, match="stores no task names"):
        lewam.Policy(demo, backend="cpu").infer(*imgs, "task_a")
    # lewam-infer takes the name as well.
    paths, noise_path = write_inputs(tmp_path, imgs, noise)
    for task in ("task_c", "2"):
        r = run([tool("lewam-infer"), "--weights", out, "--head", paths[0], "--left", paths[1], "--right", paths[2],
                 "--task", task, "--noise", noise_path, "--backend", "cpu", "--output", tmp_path / "a.json"])
        assert r.returncode == 0, r.stderr
    r = run([tool("lewam-infer"), "--weights", out, "--head", paths[0], "--left", paths[1], "--right", paths[2],
             "--task", "nope", "--backend", "cpu"])
    assert r.returncode == 1 and "the weight file knows: task_a" in r.stderr, r.stderr
