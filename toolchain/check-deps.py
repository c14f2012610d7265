#!/usr/bin/python3
"""Checks that everything the tests use comes from a Debian package that the project's install scripts name.

A green run on a developer's machine can hide a package someone installed by hand; a fresh machine then fails.
This check makes that mistake fail first, with the line to add:

- every Python module imported by a .py file under tests/ (and toolchain/) is in the standard library, is one of the
  project's own files, or is owned by a Debian package that toolchain/install-deps.sh or install-cross.sh names
  (or that one of those pulls in through Depends/Pre-Depends, which apt installs with it);
- every program the tests and build call (CMake find_program() names, literal subprocess commands in Python, the
  commands of toolchain/*.sh and tests/**/*.sh that are present here) is owned by such a package, or by an Essential
  or Priority: required package that every Debian system has.

Run by `toolchain/install-deps.sh --check` and as the first ctest (label quick). Exit 0 = fine, 1 = a problem
(each printed with the file and line that uses it and the fix), 2 = the check itself could not run.
Usage: check-deps.py [--root DIR] [--verbose] [--without PKG]   (DIR: the repository, default this file's folder's parent;
       --verbose lists every module and program with the package that provides it; --without PKG checks as if
       no script named PKG)
"""
from __future__ import annotations

import ast
import importlib.util
import os
import re
import shutil
import subprocess
import sys

INSTALL_SCRIPTS = ["toolchain/install-deps.sh", "toolchain/install-cross.sh"]
# Package arrays in those scripts that are installed on the host (sysroot_pkgs go into the arm64 sysroot).
HOST_ARRAYS = ("pkgs", "host_pkgs")
# Debian's package for a Python module, for the message when the module is not installed at all.
KNOWN_MODULE_PACKAGES = {
    "PIL": "python3-pil", "numpy": "python3-numpy", "torch": "python3-torch", "yaml": "python3-yaml",
    "scipy": "python3-scipy", "cv2": "python3-opencv", "safetensors": "python3-safetensors",
}
SHELL_WORDS = set("""if then else elif fi for while until do done case esac in function select time return exit
    local export readonly declare typeset set unset shift source . eval exec trap wait read echo printf cd pwd true
    false test [ [[ ]] ]] { } ! break continue alias let getopts command type hash ulimit umask builtin caller
    mapfile readarray pushd popd dirs shopt enable kill jobs fg bg disown suspend logout times compgen complete""".split())


def fail_setup(msg: str) -> None:
    print(f"check-deps: cannot run the check: {msg}", file=sys.stderr)
    sys.exit(2)


def named_packages(root: str) -> dict[str, str]:
    """Package name -> the script that names it."""
    out: dict[str, str] = {}
    for rel in INSTALL_SCRIPTS:
        path = os.path.join(root, rel)
        if not os.path.isfile(path):
            continue
        # Comments first (a ')' inside one must not end the array); '#' only starts a comment after a blank.
        text = re.sub(r"(^|[ \t])#[^\n]*", r"\1", open(path, encoding="utf-8").read(), flags=re.M)
        for m in re.finditer(r"^\s*(\w+)=\((.*?)\)", text, re.S | re.M):
            if m.group(1) not in HOST_ARRAYS:
                continue
            for p in m.group(2).split():
                out.setdefault(p.split(":")[0], rel)
    if not out:
        fail_setup(f"no package list ({'/'.join(HOST_ARRAYS)}=( ... )) found in {', '.join(INSTALL_SCRIPTS)}")
    return out


def installed_db() -> tuple[dict[str, list[str]], set[str]]:
    """Installed packages -> their Depends/Pre-Depends names; and the set of Essential/required packages."""
    try:
        txt = subprocess.run(
            ["dpkg-query", "-W", "-f=${Package}\t${Status}\t${Essential}\t${Priority}\t${Pre-Depends}, ${Depends}\n"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        fail_setup(f"dpkg-query failed ({e})")
    deps: dict[str, list[str]] = {}
    base: set[str] = set()
    for line in txt.splitlines():
        parts = line.split("\t")
        if len(parts) < 5 or "install ok installed" not in parts[1]:
            continue
        name = parts[0]
        alts = []
        for clause in parts[4].split(","):
            # "a (>= 1) | b" : every alternative may be the one installed; take all that are installed later.
            for alt in clause.split("|"):
                alt = alt.strip().split(" ")[0].split(":")[0]
                if alt:
                    alts.append(alt)
        deps[name] = alts
        if parts[2] == "yes" or parts[3] == "required":
            base.add(name)
    return deps, base


def provided_by_closure(named: dict[str, str], deps: dict[str, list[str]]) -> dict[str, str]:
    """Every installed package that installing the named ones brings in -> the named package it comes with."""
    closure: dict[str, str] = {}
    for top in named:
        stack = [top]
        while stack:
            p = stack.pop()
            if p in closure or p not in deps:
                continue
            closure[p] = top
            stack.extend(deps[p])
    return closure


_OWNERS: dict[str, str] = {}


def owner(path: str) -> str | None:
    """The Debian package that owns a file (the path as given and resolved, and the /usr-merged twin), read from
    dpkg's file lists once."""
    if not _OWNERS:
        info = "/var/lib/dpkg/info"
        for f in os.listdir(info):
            if f.endswith(".list"):
                pkg = f[:-5].split(":")[0]
                with open(os.path.join(info, f), encoding="utf-8", errors="replace") as fh:
                    for line in fh:
                        _OWNERS.setdefault(line.rstrip("\n"), pkg)
    cands = [path, os.path.realpath(path)]
    for c in list(cands):
        cands.append(c[4:] if c.startswith("/usr/") else "/usr" + c)
    for c in cands:
        if c in _OWNERS:
            return _OWNERS[c]
    return None


def py_files(root: str) -> list[str]:
    out = []
    for top in ("tests", "toolchain"):
        for d, dirs, files in os.walk(os.path.join(root, top)):
            dirs[:] = [x for x in dirs if x not in ("__pycache__", "corpus")]
            out += [os.path.join(d, f) for f in files if f.endswith(".py")]
    return sorted(out)


def imports(path: str) -> list[tuple[str, int]]:
    try:
        tree = ast.parse(open(path, encoding="utf-8").read(), filename=path)
    except SyntaxError as e:
        fail_setup(f"{path}: {e}")
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name.split(".")[0], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.module.split(".")[0], node.lineno))
    return out


def subprocess_programs(path: str) -> list[tuple[str, int]]:
    """Literal program names in subprocess.run/call/check_output/Popen([...]) and shutil.which("...")."""
    tree = ast.parse(open(path, encoding="utf-8").read(), filename=path)
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call) or not node.args:
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        a0 = node.args[0]
        if name in ("run", "call", "check_call", "check_output", "Popen") and isinstance(a0, (ast.List, ast.Tuple)):
            if a0.elts and isinstance(a0.elts[0], ast.Constant) and isinstance(a0.elts[0].value, str):
                out.append((a0.elts[0].value, node.lineno))
        elif name == "which" and isinstance(a0, ast.Constant) and isinstance(a0.value, str):
            out.append((a0.value, node.lineno))
    return out


def cmake_programs(root: str) -> list[tuple[str, list[str] | None, str, int]]:
    """find_program() calls: (names a|b, the PATHS it is limited to with NO_DEFAULT_PATH or None, file, line)."""
    out = []
    keywords = {"NAMES", "PATHS", "HINTS", "DOC", "REQUIRED", "NO_CACHE", "PATH_SUFFIXES", "NAMES_PER_DIR",
                "VALIDATOR", "ENV"}
    for d, dirs, files in os.walk(root):
        dirs[:] = [x for x in dirs if not x.startswith(".") and x != "build"]
        for f in files:
            if f != "CMakeLists.txt" and not f.endswith(".cmake"):
                continue
            p = os.path.join(d, f)
            text = open(p, encoding="utf-8").read()
            for m in re.finditer(r"find_program\s*\(([^)]*)\)", text):
                words = m.group(1).split()[1:]
                names, paths, mode = [], [], "NAMES"
                for w in words:
                    if w in keywords or w.startswith("NO_") or w.startswith("ONLY_CMAKE") or w.startswith("CMAKE_"):
                        mode = w
                        continue
                    if mode == "NAMES":
                        names.append(w)
                    elif mode == "PATHS":
                        paths.append(w)
                if not names or any("$" in n for n in names):
                    continue
                only = paths if "NO_DEFAULT_PATH" in words and paths and not any("$" in x for x in paths) else None
                line = text.count("\n", 0, m.start()) + 1
                out.append(("|".join(names), only, os.path.relpath(p, root), line))
    return out


def shell_programs(root: str) -> list[tuple[str, str, int]]:
    """First words of simple commands in the project's shell scripts (only those present here can be checked)."""
    paths = []
    for top in ("toolchain", "tests", ".ci"):
        for d, dirs, files in os.walk(os.path.join(root, top)):
            dirs[:] = [x for x in dirs if x != "corpus"]
            for f in files:
                p = os.path.join(d, f)
                if f.endswith(".sh") or (top == ".ci" and f == "run"):
                    paths.append(p)
    out = []
    for p in sorted(paths):
        text = open(p, encoding="utf-8").read()
        funcs = set(re.findall(r"^\s*(?:function\s+)?([\w-]+)\s*\(\)", text, re.M))
        for ln, line in enumerate(text.splitlines(), 1):
            line = re.sub(r"(^|\s)#.*", "", line)
            line = re.sub(r"'[^']*'|\"[^\"]*\"", " ", line)
            for seg in re.split(r"\|\||&&|[|;&(){}`]|\$\(", line):
                words = seg.split()
                while words and (re.match(r"^\w+=", words[0]) or words[0] in ("sudo", "exec", "then", "do", "else",
                                                                                 "!", "time", "nice", "env")):
                    words = words[1:]
                    if words and words[0].startswith("-"):
                        words = words[1:]
                if not words:
                    continue
                w = words[0]
                if w in SHELL_WORDS or w in funcs or not re.match(r"^[A-Za-z][\w.+-]*$", w):
                    continue
                if shutil.which(w):
                    out.append((w, os.path.relpath(p, root), ln))
    return out


def main() -> int:
    root = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    if "--root" in sys.argv:
        root = os.path.abspath(sys.argv[sys.argv.index("--root") + 1])
    verbose = "--verbose" in sys.argv
    named = named_packages(root)
    # --without PKG: check as if no install script named PKG (the suite's own test that the check can fail).
    for i, a in enumerate(sys.argv):
        if a == "--without" and i + 1 < len(sys.argv):
            named.pop(sys.argv[i + 1], None)
    deps, base = installed_db()
    missing_named = sorted(p for p in named if p not in deps)
    closure = provided_by_closure(named, deps)
    problems: list[str] = []
    checked = 0

    def accept(pkg: str | None) -> bool:
        return pkg is not None and (pkg in closure or pkg in base)

    # Python modules.
    own = set()
    for p in py_files(root):
        own.add(os.path.splitext(os.path.basename(p))[0])
    # The project's own Python package (runtime/python/lewam), which the tests import from the build tree.
    for d, _, files in os.walk(os.path.join(root, "runtime", "python")):
        if "__init__.py" in files:
            own.add(os.path.basename(d))
    stdlib = set(getattr(sys, "stdlib_module_names", ())) | set(sys.builtin_module_names)
    if not stdlib:
        fail_setup("this Python has no sys.stdlib_module_names (need Python >= 3.10: run it with /usr/bin/python3)")
    seen: set[str] = set()
    for p in py_files(root):
        rel = os.path.relpath(p, root)
        for mod, line in imports(p):
            if mod in stdlib or mod in own or mod == "__future__" or mod in seen:
                continue
            seen.add(mod)
            checked += 1
            spec = importlib.util.find_spec(mod)
            origin = None
            if spec is not None:
                origin = spec.origin if spec.origin not in (None, "namespace") else \
                    (list(spec.submodule_search_locations or [None])[0])
            if origin is None:
                pkg = KNOWN_MODULE_PACKAGES.get(mod, f"python3-{mod.lower()} (probably; `apt-cache search` to confirm)")
                problems.append(f"python module '{mod}' ({rel}:{line}) is not installed for {sys.executable}; "
                                f"Debian package {pkg}: add it to pkgs in toolchain/install-deps.sh")
                continue
            pkg = owner(origin)
            if verbose:
                print(f"  module  {mod:<14} {pkg or '-':<24} {rel}:{line}")
            if not accept(pkg):
                why = f"comes from Debian package '{pkg}'" if pkg else f"is at {origin}, which no Debian package owns"
                fix = f"add {pkg} to pkgs in toolchain/install-deps.sh" if pkg else \
                    "install it from a Debian package named in toolchain/install-deps.sh"
                problems.append(f"python module '{mod}' ({rel}:{line}) {why}, which no install script of the project "
                                f"names: {fix}")

    # Programs.
    # (names a|b, directories it is looked up in (None: PATH), file, line, must exist)
    progs: list[tuple[str, list[str] | None, str, int, bool]] = []
    for names, only, rel, line in cmake_programs(root):
        progs.append((names, only, rel, line, True))
    for p in py_files(root):
        for prog, line in subprocess_programs(p):
            progs.append((prog, None, os.path.relpath(p, root), line, True))
    for prog, rel, line in shell_programs(root):
        progs.append((prog, None, rel, line, False))
    done: set[str] = set()
    for names, only, rel, line, must in progs:
        if names in done:
            continue
        done.add(names)
        checked += 1
        # Every candidate it could run (a shell-local wrapper or shim earlier on PATH does not make the packaged
        # program absent; a fresh machine has only the packaged one).
        cands = []
        dirs = only if only is not None else os.environ.get("PATH", "").split(os.pathsep)
        for n in names.split("|"):
            for dpath in ([""] if os.path.isabs(n) else dirs):
                c = os.path.join(dpath, n)
                if os.path.isfile(c) and os.access(c, os.X_OK):
                    cands.append(c)
        packaged = [c for c in cands if accept(owner(c))]
        found = packaged[0] if packaged else (cands[0] if cands else None)
        if not found:
            # Cross-only programs are checked when the cross packages are installed (install-deps.sh --cross).
            cross_only = rel.startswith("toolchain/aarch64") and "install-cross.sh" not in [named.get(x) for x in named]
            if must and not cross_only:
                problems.append(f"program '{names.replace('|', ' or ')}' ({rel}:{line}) is not on this machine: "
                                "add the Debian package that provides it to toolchain/install-deps.sh")
            continue
        pkg = owner(found)
        if verbose:
            print(f"  program {os.path.basename(found):<14} {pkg or '-':<24} {rel}:{line}")
        if not accept(pkg):
            why = f"comes from Debian package '{pkg}'" if pkg else f"({found}) belongs to no Debian package"
            problems.append(f"program '{os.path.basename(found)}' ({rel}:{line}) {why}, which no install script of "
                            f"the project names: " + (f"add {pkg} to pkgs in toolchain/install-deps.sh" if pkg else
                                                      "provide it from a Debian package named by an install script"))

    if missing_named:
        problems.append("named but not installed (run toolchain/install-deps.sh as root): " + " ".join(missing_named))
    for msg in problems:
        print(f"check-deps: {msg}", file=sys.stderr)
    if problems:
        print(f"check-deps: FAILED: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    print(f"check-deps: ok: {checked} Python modules and programs come from packages the install scripts name "
          f"({len(named)} named, {len(closure)} with their dependencies)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
