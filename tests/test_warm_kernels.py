"""benchmarks/warm_kernels.py: the modules a run loads, recorded, then compiled up front from the record."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import ROOT

SCRIPT = ROOT / "benchmarks" / "warm_kernels.py"


def _run(*argv: str) -> subprocess.CompletedProcess:
    scene = str(ROOT / "scenes" / "sphere_radius.usda")
    args = [sys.executable, str(SCRIPT), scene, "--device", "cpu", "--samples", "16", "--horizon", "4", *argv]
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def test_recorded_modules_cover_the_next_run_and_unknown_hints_are_named(tmp_path):
    record, hints = tmp_path / "loaded.txt", tmp_path / "hints.txt"
    done = _run("--collision", "both", "--steps", "2", "--hints", "/dev/null", "--record", str(record))
    assert done.returncode == 0, done.stderr
    names = record.read_text().split()
    # the loop's own kernels and Newton's contact pipeline (--collision both) were loaded
    assert {"kernels.kinematics", "kernels.contact_cost", "newton._src.sim.collide"} <= set(names), names
    assert "loaded by the steps, not hinted" in done.stdout  # nothing was hinted
    hints.write_text("# a comment\n" + "\n".join(names) + "\nno_such_module_abc\n")
    done = _run("--collision", "both", "--steps", "2", "--hints", str(hints))
    assert done.returncode == 0, done.stderr
    # every module the run loaded was compiled before its steps: the steps loaded none
    assert "loaded by the steps, not hinted" not in done.stdout, done.stdout
    assert "hints naming no module here (1): no_such_module_abc" in done.stdout
    missing = _run("--hints", str(tmp_path / "absent.txt"))
    assert missing.returncode == 2 and "--hints" in missing.stderr and "absent.txt" in missing.stderr


def _kernel_pack():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import kernel_pack

    return kernel_pack


def _sm90_or_skip():
    import warp as wp

    wp.init()
    from warp._src.context import runtime

    if 90 not in (runtime.nvrtc_supported_archs or ()):
        pytest.skip("this Warp's NVRTC cannot compile for sm_90")
    return wp


def test_a_pack_holds_real_cuda_binaries_and_a_later_run_finds_them(tmp_path):
    """Compiled for sm_90 without a GPU, packed, unpacked: the next process's run finds the module.

    The module's cache directory is named by its content hash; that a separate process (loading on
    the CPU) reports the packed module as found shows the pack lands where a fresh machine looks.
    """
    wp = _sm90_or_skip()
    kernel_pack = _kernel_pack()
    import kernels.kinematics

    module = wp.get_module(kernels.kinematics.__name__)
    files, skipped = kernel_pack.compile_for_arch([module], 90)
    assert not skipped
    kinds = sorted(f.name.split(".", 2)[-1] if ".sm90." in f.name else "meta" for f in files)
    assert any(k.endswith("sm90.cubin") for k in kinds) and any(k.endswith("sm90.ptx") for k in kinds)
    cubin = next(f for f in files if f.name.endswith(".sm90.cubin"))
    ptx = next(f for f in files if f.name.endswith(".sm90.ptx"))
    assert cubin.read_bytes()[:4] == b"\x7fELF"  # a CUDA binary is an ELF file
    assert ".target sm_90" in ptx.read_text()
    out = tmp_path / "kernels-sm90.tar.xz"
    assert kernel_pack.pack(files, wp.config.kernel_cache_dir, out) == len(files)
    cache = tmp_path / "cache"
    dirs = kernel_pack.unpack(out, cache)
    assert dirs == {module.get_module_identifier()}
    for f in files:  # byte for byte
        assert (cache / f.parent.name / f.name).read_bytes() == f.read_bytes()
    done = _run("--steps", "1", "--hints", "/dev/null", "--unpack", str(out))
    assert done.returncode == 0, done.stderr
    assert f"unpacked 1 module directories from {out}" in done.stdout
    line = next(line for line in done.stdout.splitlines() if f"were in {out}" in line)
    assert line.startswith("1 of the ") and "kernels.kinematics" not in line, line

    # `kernel_pack.py save`, as the GPU machine runs it on its cache: the CUDA binaries and their
    # .meta, not a CPU object, a stray file or a module with no .meta; the pack unpacks the same
    ident = module.get_module_identifier()
    (cache / ident / f"{ident}.o").write_bytes(b"cpu object")
    (cache / ident / "notes.txt").write_text("stray")
    (cache / "wp_other_abc1234").mkdir()
    (cache / "wp_other_abc1234" / "wp_other_abc1234.sm90.cubin").write_bytes(b"no meta beside it")
    saved = tmp_path / "saved.tar.xz"
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "kernel_pack.py"), "save", str(saved), "--cache", str(cache)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"packed {len(files)} files of 1 CUDA modules" in done.stdout, done.stdout
    again = tmp_path / "again"
    assert kernel_pack.unpack(saved, again) == {ident}
    assert sorted(p.name for p in (again / ident).iterdir()) == sorted(f.name for f in files)
    for f in files:
        assert (again / ident / f.name).read_bytes() == f.read_bytes()
    for argv, fragment in (
        (["save", str(tmp_path / "x.tar.xz"), "--cache", str(tmp_path / "no_cache")], "no such folder"),
        (["save", str(tmp_path / "x.tar.xz"), "--cache", str(tmp_path)], "no CUDA module"),
        (["save", str(tmp_path / "no_dir" / "x.tar.xz"), "--cache", str(cache)], "does not exist"),
    ):
        bad = subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / "kernel_pack.py"), *argv],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert bad.returncode == 2 and fragment in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
    assert not (tmp_path / "x.tar.xz").exists()


def test_a_bad_pack_is_refused_whole(tmp_path):
    import io
    import tarfile

    from planner.errors import InputError

    kernel_pack = _kernel_pack()
    good = "wp_kernels.x_abc1234/wp_kernels.x_abc1234.sm90.cubin"

    def tar(path, members, link=False):
        with tarfile.open(path, "w:xz") as t:
            for name in members:
                info = tarfile.TarInfo(name)
                info.size = 3
                t.addfile(info, io.BytesIO(b"abc"))
            if link:
                info = tarfile.TarInfo("wp_kernels.y_abc1234/wp_kernels.y_abc1234.meta")
                info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
                t.addfile(info)
        return path

    cache = tmp_path / "cache"
    cases = {
        "dotdot": tar(tmp_path / "a.tar.xz", [good, "../evil.cubin"]),
        "absolute": tar(tmp_path / "b.tar.xz", [good, "/tmp/wp_x/wp_x.meta"]),
        "other file": tar(tmp_path / "c.tar.xz", [good, "wp_kernels.x_abc1234/run.sh"]),
        "link": tar(tmp_path / "d.tar.xz", [good], link=True),
        "empty": tar(tmp_path / "e.tar.xz", []),
    }
    (tmp_path / "f.tar.xz").write_bytes(b"not a tarball")
    cases["not a tar"] = tmp_path / "f.tar.xz"
    cases["missing"] = tmp_path / "absent.tar.xz"
    for why, path in cases.items():
        with pytest.raises(InputError, match=path.name):
            kernel_pack.unpack(path, cache)
        assert not cache.exists(), why  # nothing written
    assert kernel_pack.unpack(tar(tmp_path / "ok.tar.xz", [good]), cache) == {"wp_kernels.x_abc1234"}
    assert (cache / good).read_bytes() == b"abc"
    bad = _run("--steps", "1", "--unpack", str(cases["dotdot"]))
    assert bad.returncode == 2 and "a.tar.xz" in bad.stderr and "Traceback" not in bad.stderr
    for argv, fragment in (
        (["--pack", str(tmp_path / "no_such_dir" / "k.tar.xz")], "does not exist"),
        (["--pack", str(tmp_path / "k.tar.xz"), "--pack-arch", "12"], "--pack-arch 12"),
    ):
        bad = _run("--steps", "1", *argv)
        assert bad.returncode == 2 and fragment in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
        assert "steps in" not in bad.stdout  # refused before the run


def test_warp_start_holds_back_only_the_missing_driver_line():
    """A CPU-only machine's every start printed Warp's native "Could not find or load the NVIDIA
    CUDA driver" line; ``init_warp`` holds back that line alone and shows the rest."""
    import kernels

    text = (
        "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not"
        " be available.\nWarp CUDA warning: Unable to determine CUDA driver version\n"
    )
    shown, held = kernels.split_init_output(text)
    assert shown == "Warp CUDA warning: Unable to determine CUDA driver version\n"
    assert held == [text.splitlines()[0]]
    assert kernels.split_init_output("") == ("", [])

    # A real start in a fresh process (Warp initialises once per process): whatever this machine
    # has, the missing-driver line does not reach stderr, and a GPU-less machine keeps it as a note.
    code = (
        "import kernels, warp as wp; kernels.init_warp(); "
        "print(wp.get_cuda_device_count(), kernels.init_notes())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "Could not find or load the NVIDIA CUDA driver" not in out.stderr
    count = int(out.stdout.split()[0])
    if count > 0:
        assert "[]" in out.stdout
