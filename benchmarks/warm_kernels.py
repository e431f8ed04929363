"""Compile the Warp modules a closed loop uses, in parallel, before timed or sharded runs.

    python benchmarks/warm_kernels.py SCENE [riskmppi plan's flags] [--hints FILE] [--workers N]
                                      [--record FILE] [--pack FILE [--pack-arch N]] [--unpack FILE]

A closed loop compiles its Warp modules (ours, Newton's contact pipeline and Featherstone solver)
on first use, one after another: on a fresh GPU machine the first three steps of a Newton plan
took 289 s (H200, 2026-12-24). Here the loop is built as ``riskmppi plan`` builds it, the modules
named in ``--hints`` (one name per line; default benchmarks/warm_modules.txt) are compiled at
once on ``--workers`` threads (``wp.force_load``), and then ``--steps`` (default 3) steps run,
compiling whatever the hints missed. Printed: the seconds to build the loop, to compile the
hinted modules and to run the steps, and the modules the steps still loaded (hints to add).
Compiled modules land in Warp's kernel cache, where later processes load them in seconds.

``--record FILE`` writes the names of every module the run loaded on its device (a new hint
list: rerun on the CPU with ``--collision both`` after a Newton upgrade renames its kernels). A
hint that names no module is skipped, and a failed parallel load falls back to loading on use:
the hints only change how soon the modules are ready, never what runs.

``--pack FILE`` then compiles every module the run loaded for CUDA architecture ``--pack-arch``
(default 90: H100 and H200) into a ``.tar.xz`` (benchmarks/kernel_pack.py), on a machine with no
GPU: run here on the CPU with a Newton loop, it holds what a fresh GPU would spend its first
minutes compiling. ``--unpack FILE`` puts such a pack into Warp's kernel cache before the run and
then says how many of the modules the run loaded were in it (a module whose code or Warp differs
has another hash and compiles as before).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import kernel_pack  # noqa: E402  (benchmarks/, beside this script)

from planner.commands import positive_int  # noqa: E402
from planner.errors import InputError, exit_with_user_errors  # noqa: E402

HINTS = ROOT / "benchmarks" / "warm_modules.txt"


def _modules() -> dict:
    """Warp's registry of modules with kernels, by name (Warp's own ``user_modules``)."""
    from warp._src import context

    return context.user_modules


def _loaded_on(device) -> set[str]:
    """The names of the modules with a loaded variant on ``device``."""
    return {name for name, m in _modules().items() if any(ctx == device.context for ctx, _ in m.execs)}


def read_hints(path: pathlib.Path) -> list[str]:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise InputError(f"--hints {path}: {exc.strerror or exc}") from None
    return [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]


def main(argv: list[str] | None = None) -> int:
    from planner.commands import plan

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    plan.add_arguments(parser)
    parser.add_argument(
        "--hints", type=pathlib.Path, default=HINTS, help="module names to compile in parallel"
    )
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="compile threads")
    parser.add_argument("--record", type=pathlib.Path, help="write the modules the run loaded here")
    parser.add_argument("--pack", type=pathlib.Path, help="write the loaded modules, compiled for CUDA, here")
    parser.add_argument("--pack-arch", type=positive_int, default=90, help="CUDA architecture of --pack")
    parser.add_argument("--unpack", type=pathlib.Path, help="put this pack in Warp's kernel cache first")
    parser.set_defaults(steps=3)
    args = parser.parse_args(argv)
    hints = read_hints(args.hints) if args.hints else []

    import warp as wp

    import scenes
    from planner.device import resolve_device
    from planner.loop.closed_loop import ClosedLoop

    if args.scene is None:
        raise InputError("give a SCENE file")
    device = resolve_device(args.device)
    config = plan.build_config(args)
    wp_device = wp.get_device(device)
    wp.init()
    cache_dir = pathlib.Path(wp.config.kernel_cache_dir)
    if args.pack:  # before minutes of steps and compiling, not after
        kernel_pack.check_target(args.pack, args.pack_arch)
    packed = kernel_pack.unpack(args.unpack, cache_dir) if args.unpack else None
    if packed is not None:  # now, not after the steps: a run cut off by a time limit still says it
        print(f"unpacked {len(packed)} module directories from {args.unpack} into {cache_dir}", flush=True)
    registry = _modules()
    hows = []

    def load_hinted() -> None:
        """Compile the hinted modules that exist by now and are not loaded yet, in parallel."""
        loaded = _loaded_on(wp_device)
        wanted = [registry[name] for name in dict.fromkeys(hints) if name in registry and name not in loaded]
        try:
            wp.force_load(device=wp_device, modules=wanted, max_workers=args.workers)
            hows.append(f"{len(wanted)}")
        except Exception as exc:  # noqa: BLE001 (a speed hint: the steps below load on use)
            hows.append(f"failed ({type(exc).__name__}: {exc}); loading on use")

    # before the loop: the modules that exist once Newton and ours are imported (the Featherstone
    # solver's, the contact pipeline's); the loop then builds its model on them; after it, those
    # the loop made (the contact pipeline's generated kernels)
    import importlib

    for name in hints:  # a hint that is a Python module (kernels.refine, newton._src.sim.collide)
        if "." in name:
            try:
                importlib.import_module(name)
            except ImportError:
                pass  # a generated kernel's module, made when the loop is built

    t0 = time.perf_counter()
    load_hinted()
    loop = ClosedLoop(scenes.load(args.scene), config, device=device)
    load_hinted()
    t1 = time.perf_counter()
    skipped = [name for name in hints if name not in registry]
    how = f"hinted modules compiled before + after building it: {' + '.join(hows)} on {args.workers} threads"
    hinted = _loaded_on(wp_device)
    result = loop.run(max_steps=args.steps)
    t2 = time.perf_counter()
    after = _loaded_on(wp_device)
    missed = sorted(after - hinted)
    print(f"{device}: loop built in {t1 - t0:.1f} s ({how}); {result.outcome['steps']} steps "
          f"in {t2 - t1:.1f} s; {len(after)} modules loaded in all")  # fmt: skip
    if skipped:
        print(f"hints naming no module here ({len(skipped)}): {', '.join(skipped)}")
    if missed:
        print(f"loaded by the steps, not hinted ({len(missed)}): {', '.join(missed)}")
    if args.record:
        args.record.write_text("".join(f"{name}\n" for name in sorted(after)))
        print(f"wrote {len(after)} module names to {args.record}")
    if packed is not None:
        ids = {name: registry[name].get_module_identifier() for name in after}
        absent = sorted(name for name, ident in ids.items() if ident not in packed)
        print(f"{len(ids) - len(absent)} of the {len(ids)} modules loaded were in {args.unpack}"
              + (f"; not in it: {', '.join(absent)}" if absent else ""))  # fmt: skip
    if args.pack:
        t3 = time.perf_counter()
        files, skipped = kernel_pack.compile_for_arch(
            [registry[n] for n in sorted(after)], args.pack_arch, args.workers
        )
        count = kernel_pack.pack(files, cache_dir, args.pack)
        print(f"packed {count} files for sm_{args.pack_arch} into {args.pack} in {time.perf_counter() - t3:.1f} s"
              + (f"; not compiled: {'; '.join(skipped)}" if skipped else ""))  # fmt: skip
    return 0


if __name__ == "__main__":
    exit_with_user_errors(main)
