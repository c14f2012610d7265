"""The package as the .deb lays it out (/usr/lib/python3/dist-packages/lewam) imports and runs with Debian's
python3: from the install rules of runtime/python run into a staging root, and from the unpacked .deb."""
import os
import subprocess

import pytest

from conftest import run


def expect_import_from(site, demo, cwd, extra):
    """Debian's python3 imports lewam (and `extra` modules) from site alone and runs the demo model."""
    code = ("import lewam,%s numpy as np; p = lewam.Policy(%r); img = np.zeros((96, 128, 3), np.uint8); "
            "print(lewam.__file__); print(p.infer(img, img, img, 0).shape)" % (extra, demo))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    r = subprocess.run(["/usr/bin/python3", "-c", code], capture_output=True, text=True, env=env, cwd=cwd)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [str(site / "lewam" / "__init__.py"), "(32, 14)"]


def test_module_imports_from_the_installed_layout(tmp_path, build_dir, demo):
    stage = tmp_path / "root"
    script = build_dir / "runtime" / "python" / "cmake_install.cmake"
    r = run(["cmake", "-DCMAKE_INSTALL_PREFIX=/usr", "-P", script], env={**os.environ, "DESTDIR": str(stage)})
    assert r.returncode == 0, r.stdout + r.stderr
    site = stage / "usr" / "lib" / "python3" / "dist-packages"
    assert sorted(p.name for p in (site / "lewam").iterdir() if p.suffix in (".py", ".so")) == sorted(
        ["__init__.py", "robotwin.py", next(p.name for p in (site / "lewam").iterdir() if p.suffix == ".so")])
    expect_import_from(site, demo, tmp_path, "")


def test_module_imports_from_the_deb(tmp_path, build_dir, demo):
    """The .deb itself (cpack, as install.package_deb builds it), unpacked: the same import from its dist-packages."""
    clis = ["lewam-run", "lewam-infer", "lewam-export", "lewam-bench", "lewam-replay", "lewam-piper", "lewam-fake-piper"]
    if os.environ.get("LEWAM_SANITIZED_BUILD"):
        pytest.skip("a sanitizer build's .deb is not a package anyone installs (and cpack on its binaries outlasts the "
                    "test's timeout); the release build checks the .deb")
    missing = [c for c in clis if not (build_dir / "bin" / c).is_file()]
    if missing:
        pytest.skip(f"the .deb needs the whole build; missing {', '.join(missing)}")
    r = run(["cpack", "-G", "DEB", "--config", build_dir / "CPackConfig.cmake", "-B", tmp_path / "pkg",
             "-D", f"CPACK_OUTPUT_FILE_PREFIX={tmp_path / 'pkg'}"])
    assert r.returncode == 0, r.stdout + r.stderr
    deb = next((tmp_path / "pkg").glob("lewam_*.deb"))
    r = run(["dpkg-deb", "-x", deb, tmp_path / "root"])
    assert r.returncode == 0, r.stderr
    site = tmp_path / "root" / "usr" / "lib" / "python3" / "dist-packages"
    expect_import_from(site, demo, tmp_path, " lewam.robotwin,")
