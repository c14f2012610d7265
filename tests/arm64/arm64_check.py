#!/usr/bin/env python3
"""Checks of the aarch64 cross build that belong to no other part (standard library only).

  host-reference  HOST build: fixed inputs (3 PNGs, noise) + the host lewam-infer's actions for the demo model,
                  written to a reference folder that the arm64 build reads (LEWAM_HOST_REFERENCE_DIR).
  infer           arm64 lewam-infer (under qemu) on the reference inputs must give the host's actions within the
                  parity tolerance (max |arm64 - host| <= 1e-4 * max |host|, the f32 parity bound).
  bench           arm64 lewam-bench (under qemu) on the tiny model: must run and report its figures; if it can write
                  its actions (--actions-out), they must match the host build's within the same tolerance.
  deb             the .deb made by `--target package` (or cpack): metadata, file list (every CLI, and with --files the
                  lewam CMake package: libraries, headers, config), ELF machine of every binary and library object,
                  and every DT_NEEDED library covered by the package's Depends.
Emulated timings measure qemu on an x86 host, not an aarch64 CPU: they are never performance numbers.
"""
import argparse
import hashlib
import json
import math
import os
import random
import re
import shlex
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib

TOL_REL = 1e-4
IMG_W, IMG_H = 320, 240
EMU_BANNER = ("NOTE: timings below ran under qemu-aarch64 user-mode emulation on an x86-64 host; they measure "
              "the emulator, not an aarch64 CPU, and are NOT performance numbers.")


def fail(msg):
    print(f"FAIL: {msg}", flush=True)
    sys.exit(1)


def write_png(path, w, h, rgb):
    raw = b"".join(b"\x00" + rgb[y * w * 3:(y + 1) * w * 3] for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def make_images(out):
    """Smooth gradients plus seeded noise: every pixel differs per camera, so a swapped or mis-strided image shows."""
    rng = random.Random(20261213)
    for k, name in enumerate(("head", "left", "right")):
        buf = bytearray(IMG_W * IMG_H * 3)
        for y in range(IMG_H):
            for x in range(IMG_W):
                i = (y * IMG_W + x) * 3
                buf[i] = (x * 255 // (IMG_W - 1) + 40 * k + rng.randrange(32)) & 0xFF
                buf[i + 1] = (y * 255 // (IMG_H - 1) + rng.randrange(32)) & 0xFF
                buf[i + 2] = ((x + y) * 2 + 85 * k + rng.randrange(32)) & 0xFF
        write_png(os.path.join(out, f"{name}.png"), IMG_W, IMG_H, bytes(buf))


def run(cmd, timeout=300):
    t0 = time.monotonic()
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout)
    return p.returncode, p.stdout, time.monotonic() - t0


def load_actions(path):
    try:
        with open(path) as f:
            a = json.load(f)["actions"]
    except (OSError, ValueError, KeyError) as e:
        fail(f"{path}: cannot read actions ({e})")
    if not a or not all(isinstance(r, list) and len(r) == len(a[0]) for r in a):
        fail(f"{path}: 'actions' is not a non-empty rectangular list")
    flat = [float(v) for r in a for v in r]
    if not all(math.isfinite(v) for v in flat):
        fail(f"{path}: non-finite action values")
    return len(a), len(a[0]), flat


def compare(ref_path, got_path, what):
    h, d, ref = load_actions(ref_path)
    h2, d2, got = load_actions(got_path)
    if (h, d) != (h2, d2):
        fail(f"{what}: shape {h2}x{d2}, host reference {h}x{d}")
    scale = max(abs(v) for v in ref) or 1.0
    err = max(abs(a - b) for a, b in zip(ref, got))
    rel = err / scale
    print(f"{what}: {h}x{d} actions, max abs difference {err:.3e}, output scale (max |reference|) {scale:.3e}, "
          f"relative {rel:.3e} (tolerance {TOL_REL:.0e})", flush=True)
    if not rel <= TOL_REL:
        fail(f"{what}: relative error {rel:.3e} exceeds {TOL_REL:.0e}")
    return rel


def infer_cmd(emu, exe, ref, weights, out, threads=2):
    return emu + [exe, "--weights", weights, "--head", os.path.join(ref, "head.png"),
                  "--left", os.path.join(ref, "left.png"), "--right", os.path.join(ref, "right.png"),
                  "--task", "0", "--noise", os.path.join(ref, "noise.f32"), "--output", out,
                  "--threads", str(threads)]


def bench_supports_actions(emu, bench):
    rc, out, _ = run(emu + [bench, "--help"], timeout=60)
    return "--actions-out" in out


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for b in iter(lambda: f.read(1 << 20), b""):
            h.update(b)
    return h.hexdigest()


def cmd_host_reference(a):
    if os.path.exists(a.out):
        shutil.rmtree(a.out)
    os.makedirs(a.out)
    make_images(a.out)
    # The noise shape comes from the model: one run with the seeded generator, then the real runs with a file.
    probe = os.path.join(a.out, "probe.json")
    rc, out, _ = run([a.infer, "--weights", a.weights, "--head", os.path.join(a.out, "head.png"),
                      "--left", os.path.join(a.out, "left.png"), "--right", os.path.join(a.out, "right.png"),
                      "--task", "0", "--output", probe])
    if rc != 0:
        fail(f"host lewam-infer (probe) exited {rc}:\n{out}")
    h, d, _ = load_actions(probe)
    rng = random.Random(7)
    with open(os.path.join(a.out, "noise.f32"), "wb") as f:
        f.write(struct.pack(f"<{h * d}f", *[rng.gauss(0.0, 1.0) for _ in range(h * d)]))
    shutil.copyfile(a.weights, os.path.join(a.out, "model.lwm"))
    runs = []
    for k, threads in enumerate((2, 2, 1)):
        dst = os.path.join(a.out, f"run{k}.json")
        rc, out, _ = run(infer_cmd([], a.infer, a.out, a.weights, dst, threads))
        if rc != 0:
            fail(f"host lewam-infer exited {rc}:\n{out}")
        runs.append(dst)
    with open(runs[0]) as f0, open(runs[1]) as f1:
        if json.load(f0)["actions"] != json.load(f1)["actions"]:
            fail("host lewam-infer is not deterministic: two identical runs gave different actions")
    compare(runs[0], runs[2], "host, 1 thread vs 2 threads")
    with open(probe) as fp, open(runs[0]) as fr:
        if json.load(fp)["actions"] == json.load(fr)["actions"]:
            fail("--noise had no effect: actions with noise.f32 equal those with the seeded generator")
    os.replace(runs[0], os.path.join(a.out, "ACTIONS.json"))
    meta = {"weights": os.path.abspath(a.weights), "weights_sha256": sha256(a.weights), "horizon": h,
            "action_dim": d, "threads": 2, "task": 0}
    if a.bench and bench_supports_actions([], a.bench):
        dst = os.path.join(a.out, "BENCH_ACTIONS.json")
        rc, out, _ = run([a.bench, "--weights", a.weights, "--iterations", "1", "--warmup", "0",
                          "--threads", "2", "--actions-out", dst])
        if rc != 0:
            fail(f"host lewam-bench --actions-out exited {rc}:\n{out}")
        meta["bench_actions"] = True
    with open(os.path.join(a.out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    print(f"host reference written to {a.out} ({h}x{d} actions, deterministic, 1 vs 2 threads within tolerance)")


def need_ref(ref):
    if not os.path.isfile(os.path.join(ref, "ACTIONS.json")):
        fail(f"no host reference in {ref}: build and test the host release preset first (ctest --preset release "
             f"writes it), or pass -DLEWAM_HOST_REFERENCE_DIR=<host build>/arm64-ref; toolchain/run-tests.sh does both")
    with open(os.path.join(ref, "meta.json")) as f:
        return json.load(f)


def cmd_infer(a):
    meta = need_ref(a.ref)
    emu = shlex.split(a.emulator)
    weights = a.weights or os.path.join(a.ref, "model.lwm")
    if a.weights:
        same = sha256(a.weights) == meta["weights_sha256"]
        print(f"arm64-exported demo weights {'are byte-identical to' if same else 'DIFFER in bytes from'} "
              f"the host-exported ones (sha256)")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "ACTIONS.json")
        rc, log, secs = run(infer_cmd(emu, a.infer, a.ref, weights, out, meta.get("threads", 2)))
        if rc != 0:
            fail(f"arm64 lewam-infer exited {rc}:\n{log}")
        print(f"arm64 lewam-infer ran in {secs:.2f} s wall under emulation (not a performance number)")
        compare(os.path.join(a.ref, "ACTIONS.json"), out, a.what)


def cmd_bench(a):
    meta = need_ref(a.ref)
    emu = shlex.split(a.emulator)
    weights = a.weights or os.path.join(a.ref, "model.lwm")
    with_actions = bench_supports_actions(emu, a.bench)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = emu + [a.bench, "--weights", weights, "--iterations", "3", "--warmup", "1", "--threads", "2"]
        out = os.path.join(tmp, "BENCH_ACTIONS.json")
        if with_actions:
            cmd += ["--actions-out", out]
        rc, log, secs = run(cmd)
        print(EMU_BANNER)
        print(log.rstrip())
        print(EMU_BANNER.replace("below", "above"))
        if rc != 0:
            fail(f"arm64 lewam-bench exited {rc}")
        if "total" not in log:
            fail("arm64 lewam-bench printed no 'total' stage")
        print(f"arm64 lewam-bench: {secs:.1f} s wall under emulation")
        if with_actions:
            if not meta.get("bench_actions"):
                fail("arm64 lewam-bench writes --actions-out but the host reference has no BENCH_ACTIONS.json")
            compare(os.path.join(a.ref, "BENCH_ACTIONS.json"), out, "lewam-bench actions, arm64 vs host")
        else:
            print("lewam-bench has no --actions-out yet: the action parity of the bench inputs is not checked here; "
                  "the arm64.infer_* tests compare actions on fixed inputs")


# soname (regex) -> Debian package that provides it on the controller
SONAME_PACKAGES = [
    (r"^(libc|libm|libpthread|libdl|librt)\.so\.\d+$|^ld-linux-aarch64\.so\.1$|^ld-linux-x86-64\.so\.2$", "libc6"),
    (r"^libstdc\+\+\.so\.6$", "libstdc++6"),
    (r"^libgcc_s\.so\.1$", "libgcc-s1"),
    (r"^libEGL\.so\.1$", "libegl1"),
    (r"^libGLESv2\.so\.2$", "libgles2"),
    (r"^libopencv_([a-z0-9]+)\.so\.(\d+)$", None),  # -> libopencv-<module><abi>
]


def soname_package(so):
    for pat, pkg in SONAME_PACKAGES:
        m = re.match(pat, so)
        if m:
            if pkg is None:
                return f"libopencv-{m.group(1)}{m.group(2)}"
            return pkg
    return None


def cmd_deb(a):
    a.bins = [b for b in a.bins if b]  # CMake passes "" for CLIs that are not targets of this build
    if not a.bins:
        fail("no CLI targets in this build to check in the package")
    debs = sorted(f for f in os.listdir(a.dir) if f.endswith(f"_{a.arch}.deb")) if os.path.isdir(a.dir) else []
    if len(debs) != 1:
        fail(f"expected one lewam_*_{a.arch}.deb in {a.dir}, found {debs}: run "
             f"`cmake --build <build> --target package` before ctest (toolchain/run-tests.sh does)")
    deb = os.path.join(a.dir, debs[0])
    info = subprocess.run(["dpkg-deb", "-f", deb], stdout=subprocess.PIPE, text=True, check=True).stdout
    fields = dict(re.findall(r"^([A-Za-z-]+): (.*)$", info, re.M))
    print(f"{debs[0]}: {os.path.getsize(deb) / 1e6:.1f} MB")
    print(info.rstrip())
    if fields.get("Package") != "lewam" or fields.get("Architecture") != a.arch:
        fail(f"Package/Architecture are {fields.get('Package')}/{fields.get('Architecture')}, want lewam/{a.arch}")
    depends = {d.strip().split()[0] for d in fields.get("Depends", "").split(",") if d.strip()}
    listing = subprocess.run(["dpkg-deb", "-c", deb], stdout=subprocess.PIPE, text=True, check=True).stdout
    files = {line.split()[-1].lstrip(".") for line in listing.splitlines() if line.strip()}
    want = [f"/usr/bin/{b}" for b in a.bins] + ["/usr/share/lewam/demo.lwm", "/usr/lib/systemd/system/lewam-run.service",
                                                "/usr/share/lewam/lewam-run.default", "/usr/share/doc/lewam/README.md"]
    want += [f"/usr/{f}" for f in a.files]
    missing = [f for f in want if f not in files]
    if missing:
        fail(f"missing from the package: {missing}")
    if a.files:
        libs = [f for f in a.files if f.endswith(".a")]
        print(f"CMake package: {len(libs)} libraries, {sum(f.endswith('.h') for f in a.files)} headers, "
              f"{sum(f.endswith('.cmake') for f in a.files)} config files")
    docs = sorted(f for f in files if f.startswith("/usr/share/doc/lewam/") and f.endswith(".md"))
    print(f"docs: {[os.path.basename(d) for d in docs]}")
    ctrl = subprocess.run(["dpkg-deb", "-I", deb], stdout=subprocess.PIPE, text=True, check=True).stdout
    for script in ("postinst", "prerm", "postrm"):
        if script not in ctrl:
            fail(f"maintainer script {script} missing (dpkg-deb -I)")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["dpkg-deb", "-x", deb, tmp], check=True)
        unit = open(os.path.join(tmp, "usr/lib/systemd/system/lewam-run.service")).read()
        for need in ("Restart=no", "LimitRTPRIO=", "LimitMEMLOCK=infinity", "ExecStart=/usr/bin/lewam-run"):
            if need not in unit:
                fail(f"lewam-run.service lacks {need}")
        if re.search(r"^\[Install\]", unit, re.M):
            fail("lewam-run.service has an [Install] section: it must not be enabled to start at boot")
        machine = {"arm64": "AArch64", "amd64": "X86-64"}[a.arch]
        elves = [(b, os.path.join(tmp, "usr/bin", b)) for b in a.bins]
        if a.python_module:
            pkg = "usr/lib/python3/dist-packages/lewam"
            for f in ("__init__.py", "robotwin.py", a.python_module):
                if not os.path.isfile(os.path.join(tmp, pkg, f)):
                    fail(f"the Python package lacks /{pkg}/{f}")
            if "python3-numpy" not in fields.get("Recommends", ""):
                fail(f"Recommends lacks python3-numpy: {fields.get('Recommends')}")
            elves.append((a.python_module, os.path.join(tmp, pkg, a.python_module)))
        for b, path in elves:
            hdr = subprocess.run(["readelf", "-h", path], stdout=subprocess.PIPE, text=True, check=True).stdout
            if machine not in hdr:
                fail(f"{b}: not an {machine} ELF:\n{hdr}")
            dyn = subprocess.run(["readelf", "-d", path], stdout=subprocess.PIPE, text=True, check=True).stdout
            needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", dyn)
            uncovered = [so for so in needed if soname_package(so) not in depends]
            kind = "static" if not needed else f"needs {', '.join(needed)}"
            print(f"  {b}: {machine}, {kind}")
            if uncovered:
                fail(f"{b}: {uncovered} not covered by Depends ({sorted(depends)}); add the package to "
                     f"LEWAM_DEB_DEPENDS in toolchain/cmake/LewamPackaging.cmake and to SONAME_PACKAGES here")
        # The static libraries hold objects of the same machine (readelf reads every member of an archive).
        for lib in (f for f in a.files if f.endswith(".a")):
            hdr = subprocess.run(["readelf", "-h", os.path.join(tmp, "usr", lib)], stdout=subprocess.PIPE, text=True,
                                 check=True).stdout
            machines = set(re.findall(r"Machine:\s+(.+)", hdr))
            if not machines or any(machine not in m for m in machines):
                fail(f"{lib}: objects for {sorted(machines)}, want {machine}")
        if a.files:
            print(f"  libraries: {machine} objects")
    print("package OK")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("host-reference")
    p.add_argument("--infer", required=True)
    p.add_argument("--bench")
    p.add_argument("--weights", required=True)
    p.add_argument("--out", required=True)
    for name in ("infer", "bench"):
        p = sub.add_parser(name)
        p.add_argument("--ref", required=True)
        p.add_argument(f"--{name}", required=True)
        p.add_argument("--weights", help="default: the host's model.lwm in --ref")
        p.add_argument("--emulator", default="")
        p.add_argument("--what", default=f"lewam-{name}, arm64 vs host")
    p = sub.add_parser("deb")
    p.add_argument("--dir", required=True)
    p.add_argument("--arch", required=True)
    p.add_argument("--bins", nargs="*", default=[])
    p.add_argument("--files", nargs="*", default=[], help="more paths the package must hold, relative to /usr")
    p.add_argument("--python-module", default="",
                   help="file name of the lewam native module the package must hold in dist-packages/lewam")
    a = ap.parse_args()
    {"host-reference": cmd_host_reference, "infer": cmd_infer, "bench": cmd_bench, "deb": cmd_deb}[a.cmd](a)


if __name__ == "__main__":
    main()
