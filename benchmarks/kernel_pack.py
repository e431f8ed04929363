"""A pack of Warp's compiled CUDA modules, built where no GPU is, unpacked into a fresh GPU's cache.

A fresh GPU machine compiles every Warp module a Newton loop uses before its first step: 289 s on
an H200 (2026-12-24), out of a 30-minute device session. Warp's NVRTC needs no GPU or driver, so
``pack`` compiles the modules (``wp.compile_aot_module``) for a CUDA architecture here, as CUBIN
and PTX (the device picks one by its driver's version), and writes them with their ``.meta``
files to a ``.tar.xz`` whose paths are those of Warp's kernel cache; ``unpack`` puts them in the
GPU machine's cache, where the first load finds them. A module's cache directory is named by its
content hash, so a pack built from other code or another Warp is never loaded by mistake: its
directories are just not looked up. ``benchmarks/warm_kernels.py --pack/--unpack`` drive both.

A pack built here holds only the modules whose code is the same on the CPU and on CUDA: Newton's
contact pipeline generates other kernels for a CUDA device (block and tile sizes, a split GJK/MPR
phase), which the GPU compiles on its first session. ``python benchmarks/kernel_pack.py save OUT``
run on the GPU machine packs every CUDA module in its kernel cache (``gpu_session.sh`` does it
after a session's first shards): carried into the next fresh machine, it holds those too.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import tarfile
import tempfile
from concurrent.futures import ThreadPoolExecutor

if __name__ == "__main__":  # run as a script: the repository's packages
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from planner.errors import InputError, exit_with_user_errors  # noqa: E402

# a member: <module directory>/<file>, both Warp's names (wp_<module>_<hash>), nothing else
_MEMBER = re.compile(r"wp_[A-Za-z0-9_.\-]+/wp_[A-Za-z0-9_.\-]+\.(?:sm\d+\.(?:cubin|ptx)|meta)")


def _meta(module_dir: pathlib.Path) -> pathlib.Path:
    """A module's ``.meta`` file in its cache directory (Warp names both after the module)."""
    return module_dir / f"{module_dir.name}.meta"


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
            files += [path, _meta(path.parent)]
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
    # xz preset 1: 20 MiB of binaries in about 2 s to 3.1 MB (the default, 6: 12 s to 2.3 MB)
    with tarfile.open(tmp, "w:xz", preset=1) as tar:
        for name in sorted(names):
            tar.add(cache_dir / name, arcname=name, recursive=False)
    os.replace(tmp, out)
    return len(names)


def cuda_cache_files(cache_dir: pathlib.Path) -> list[pathlib.Path]:
    """The CUDA binaries in a Warp kernel cache, each with its module's ``.meta`` (CPU objects,
    sources and a module with no CUDA binary or no ``.meta`` left out)."""
    cache_dir = pathlib.Path(cache_dir)
    files = []
    for module_dir in sorted(p for p in cache_dir.glob("wp_*") if p.is_dir()):
        meta = _meta(module_dir)
        binaries = [
            f
            for f in sorted(module_dir.iterdir())
            if f.is_file() and not f.is_symlink() and f.suffix in (".cubin", ".ptx")
            and _MEMBER.fullmatch(f"{module_dir.name}/{f.name}")
        ]  # fmt: skip
        if binaries and meta.is_file():
            files += [*binaries, meta]
    return files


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="pack the CUDA modules in a Warp kernel cache")
    sub = parser.add_subparsers(dest="command", required=True)
    save = sub.add_parser("save", help="write the cache's CUDA binaries and .meta files to OUT (.tar.xz)")
    save.add_argument("out", type=pathlib.Path)
    save.add_argument("--cache", type=pathlib.Path, help="the kernel cache (default: this Warp's)")
    args = parser.parse_args(argv)
    cache_dir = args.cache
    if cache_dir is None:
        import warp as wp

        wp.init()
        cache_dir = pathlib.Path(wp.config.kernel_cache_dir)
    if not cache_dir.is_dir():
        raise InputError(f"--cache {cache_dir}: no such folder")
    if not args.out.parent.is_dir():
        raise InputError(f"{args.out}: the folder {args.out.parent} does not exist")
    files = cuda_cache_files(cache_dir)
    if not files:
        raise InputError(f"{cache_dir}: no CUDA module in this kernel cache")
    count = pack(files, cache_dir, args.out)
    modules = len({f.parent.name for f in files})
    print(f"packed {count} files of {modules} CUDA modules from {cache_dir} into {args.out} "
          f"({args.out.stat().st_size / 1e6:.1f} MB)")  # fmt: skip
    return 0


if __name__ == "__main__":
    exit_with_user_errors(main)
