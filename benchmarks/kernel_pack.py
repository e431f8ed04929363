"""A pack of Warp's compiled CUDA modules, built where no GPU is, unpacked into a fresh GPU's cache.

A fresh GPU machine compiles every Warp module a Newton loop uses before its first step: 289 s on
an H200 (2026-12-24), out of a 30-minute device session. Warp's NVRTC needs no GPU or driver, so
``pack`` compiles the modules (``wp.compile_aot_module``) for a CUDA architecture here, as CUBIN
and PTX (the device picks one by its driver's version), and writes them with their ``.meta``
files to a ``.tar.xz`` whose paths are those of Warp's kernel cache; ``unpack`` puts them in the
GPU machine's cache, where the first load finds them. A module's cache directory is named by its
content hash, so a pack built from other code or another Warp is never loaded by mistake: its
directories are just not looked up. ``benchmarks/warm_kernels.py --pack/--unpack`` drive both.
"""

from __future__ import annotations

import os
import pathlib
import re
import tarfile
import tempfile
from concurrent.futures import ThreadPoolExecutor

from planner.errors import InputError

# a member: <module directory>/<file>, both Warp's names (wp_<module>_<hash>), nothing else
_MEMBER = re.compile(r"wp_[A-Za-z0-9_.\-]+/wp_[A-Za-z0-9_.\-]+\.(?:sm\d+\.(?:cubin|ptx)|meta)")


def check_target(out: pathlib.Path, arch: int) -> None:
    """Raise InputError unless ``out``'s folder exists and this Warp's NVRTC compiles for ``arch``."""
    from warp._src.context import runtime

    if not pathlib.Path(out).parent.is_dir():
        raise InputError(f"--pack {out}: the folder {pathlib.Path(out).parent} does not exist")
    archs = sorted(runtime.nvrtc_supported_archs or ())
    if arch not in archs:
        raise InputError(
            f"--pack-arch {arch}: this Warp's NVRTC compiles for {', '.join(map(str, archs)) or 'no CUDA arch'}"
            " (90: H100 and H200)"
        )


def compile_for_arch(modules, arch: int, workers: int = 1) -> tuple[list[pathlib.Path], list[str]]:
    """Compile ``modules`` for CUDA ``arch`` (CUBIN and PTX) into Warp's kernel cache.

    Returns the files a GPU machine loads them from (binaries and ``.meta``) and, for each module
    that could not be compiled, its name and why (a module of only generic kernels has nothing to
    compile until a launch picks its types; the GPU compiles it then).
    """
    import warp as wp

    def one(module) -> tuple[list[pathlib.Path], str | None]:
        try:
            paths = [
                p for ptx in (False, True) for p in wp.compile_aot_module(module, arch=arch, use_ptx=ptx)
            ]
        except RuntimeError as exc:
            return [], f"{module.name} ({str(exc).splitlines()[0]})"
        files = []
        for path in map(pathlib.Path, paths):
            files += [path, path.parent / f"{path.parent.name}.meta"]
        return files, None

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        done = list(pool.map(one, modules))
    files = list(dict.fromkeys(f for fs, _ in done for f in fs if f.is_file()))
    return files, [why for _, why in done if why]


def pack(files: list[pathlib.Path], cache_dir: pathlib.Path, out: pathlib.Path) -> int:
    """Write ``files`` (inside ``cache_dir``) to the ``.tar.xz`` ``out``, atomically; their count."""
    cache_dir = pathlib.Path(cache_dir).resolve()
    names = []
    for f in files:
        name = pathlib.Path(f).resolve().relative_to(cache_dir).as_posix()
        if not _MEMBER.fullmatch(name):
            raise InputError(f"{f}: not a file of a Warp module in {cache_dir}")
        names.append(name)
    out = pathlib.Path(out)
    tmp = out.with_name(f".{out.name}.tmp")
    with tarfile.open(tmp, "w:xz") as tar:
        for name in sorted(names):
            tar.add(cache_dir / name, arcname=name, recursive=False)
    os.replace(tmp, out)
    return len(names)


def unpack(path: pathlib.Path, cache_dir: pathlib.Path) -> set[str]:
    """Put a pack's files into ``cache_dir``; the module directories it filled.

    The pack is untrusted: every member must be a regular file named as Warp names a module's
    files (no links, no absolute or ``..`` paths), else nothing is written. Each file is written
    beside its place and renamed into it, so a cache entry is never half-written.
    """
    path, cache_dir = pathlib.Path(path), pathlib.Path(cache_dir)
    try:
        with tarfile.open(path, "r:*") as tar:
            members = tar.getmembers()
            bad = [m.name for m in members if not (m.isfile() and _MEMBER.fullmatch(m.name))]
            if bad:
                raise InputError(f"{path}: not a pack of Warp modules (member {bad[0]!r})")
            if not members:
                raise InputError(f"{path}: an empty pack")
            contents = {m.name: tar.extractfile(m).read() for m in members}
    except (OSError, tarfile.TarError, EOFError) as exc:
        raise InputError(f"{path}: cannot read the pack ({exc})") from None
    for name, data in contents.items():
        target = cache_dir / name
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
        with open(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, target)
    return {name.split("/")[0] for name in contents}
