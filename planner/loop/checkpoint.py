"""Checkpoints of a closed-loop run: stop between two control steps, go on later in another process.

A run of the paper's Table V takes up to 400 steps, several minutes on a shared GPU: longer than a
device call has left (docs/benchmarks.md), and a run cut off by a time limit was lost whole, so
the runs that fail (they use every step) could never end, and a partial table held only the
quick successes. With a checkpoint the loop saves its state between two steps (every ``every``
steps and when a stop is requested, e.g. on SIGTERM) and a later ``ClosedLoop.run`` goes on from
there.

What is saved is everything a step reads that an earlier step wrote: the simulated robot (its
true state, Newton's drive targets, the motion-noise generators), the observed state, MPPI's
plan (mean, variance, sample generator), the command selector (parks, the committed hold set,
counters, the sub-goal and recovery state, its generator), the cost's settings the selector
changes, the recorded steps and the wall so far. On the CPU a resumed run is the uninterrupted
run bit for bit (tests/test_checkpoint.py). On a GPU the generators a captured CUDA graph
advances (MPPI's samples, the speculating spare's) are not read but seeded anew on resume from
the run's seed and the step, float reductions may go another order and Newton's solver
recomputes its cached mass matrix, so the rest of the run is another draw of the same closed
loop, not a copy; a speculated plan in flight at the stop is dropped (the step after the resume
optimises from the observed state, as when a speculation is not usable). A generator state of
another device's kind (a GPU run's file resumed on the CPU) is seeded anew the same way.

The file is ``torch.save`` of tensors and plain Python values only, read back with
``weights_only=True`` (no code is unpickled): numpy arrays, deques and generator states are
encoded (``encode``/``decode``). It is written to a temporary file and renamed, so a kill
during the write leaves the previous checkpoint whole.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import os
import pathlib
import pickle
import time
from dataclasses import fields, is_dataclass

import numpy as np
import torch

from planner.errors import InputError, RunInterrupted
from planner.generators import restore_generator  # noqa: F401 (named in __all__: its old home)

__all__ = [
    "RunCheckpoint",
    "RunInterrupted",
    "current",
    "encode",
    "decode",
    "restore_tensor",
    "restore_generator",
    "object_state",
    "load_object_state",
]

#: the layout of a checkpoint file; a file of another format is refused, not misread
FORMAT = 1


# -- values ---------------------------------------------------------------------------------------
def encode(value):
    """``value`` as tensors and plain Python values (what ``torch.load(weights_only=True)`` reads).

    Handles None, bool, int, float, str, numpy arrays and scalars, torch tensors (to the CPU),
    torch and numpy generators, lists, tuples, deques, dicts with str keys and the dataclasses of
    ``DATACLASSES``; anything else raises TypeError (state that cannot be saved must not be
    dropped silently)."""
    if isinstance(value, enum.Enum):
        if type(value).__name__ not in ENUMS:
            raise TypeError(f"cannot save a {type(value).__qualname__} in a run checkpoint (not in ENUMS)")
        return {"__enum__": type(value).__name__, "value": value.value}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "US":
            return {"__ndarray_str__": value.tolist(), "dtype": value.dtype.str, "shape": list(value.shape)}
        return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, torch.Tensor):
        return {"__tensor__": value.detach().cpu().clone(), "device": str(value.device)}
    if isinstance(value, torch.Generator):
        return {"__torch_generator__": value.get_state(), "device": str(value.device)}
    if isinstance(value, np.random.Generator):
        return {"__numpy_generator__": value.bit_generator.state}
    if isinstance(value, collections.deque):
        return {"__deque__": [encode(v) for v in value], "maxlen": value.maxlen}
    if isinstance(value, tuple):
        return {"__tuple__": [encode(v) for v in value]}
    if isinstance(value, list):
        return [encode(v) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"cannot save a dict with keys {sorted(map(repr, value))[:3]}: str keys only")
        if any(k.startswith("__") for k in value):
            raise TypeError("cannot save a dict whose keys start with '__' (they mark encoded values)")
        return {k: encode(v) for k, v in value.items()}
    if is_dataclass(value) and type(value).__name__ in DATACLASSES:
        return {
            "__dataclass__": type(value).__name__,
            "fields": {f.name: encode(getattr(value, f.name)) for f in fields(value)},
        }
    raise TypeError(f"cannot save a {type(value).__module__}.{type(value).__qualname__} in a run checkpoint")


def _dataclasses() -> dict:
    from planner.safety.gate import GateVerdict

    return {"GateVerdict": GateVerdict}


def _enums() -> dict:
    from planner.loop.select import DecisionKind, Recovery
    from planner.safety.certify import Verdict

    return {"Verdict": Verdict, "DecisionKind": DecisionKind, "Recovery": Recovery}


#: the dataclasses a checkpoint may hold, by name (decode builds only these)
DATACLASSES = ("GateVerdict",)
#: the enums a checkpoint may hold, by name (a certifier's verdicts, the selector's modes)
ENUMS = ("Verdict", "DecisionKind", "Recovery")
#: numpy's bit generators (decode builds only these)
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def decode(value, current=None, device: str | None = None):
    """The value ``encode`` gave; tensors go back to their device (``device`` replaces an
    accelerator's: a CPU tensor, e.g. a generator state, stays on the CPU) and,
    where ``current`` is a tensor of the same shape and dtype, into it in place (a captured CUDA
    graph reads its buffers by address)."""
    if isinstance(value, list):
        return [decode(v, device=device) for v in value]
    if not isinstance(value, dict):
        return value
    if "__tensor__" in value:
        saved_on = value["device"]  # a CPU tensor (a generator state, a host copy) stays one
        return restore_tensor(
            current, value["__tensor__"], saved_on if saved_on == "cpu" else device or saved_on
        )
    if "__ndarray__" in value:
        return value["__ndarray__"].numpy().copy()
    if "__ndarray_str__" in value:
        return np.array(value["__ndarray_str__"], dtype=value["dtype"]).reshape(value["shape"])
    if "__torch_generator__" in value:
        generator = (
            current
            if isinstance(current, torch.Generator)
            else torch.Generator(device=device or value["device"])
        )
        generator.set_state(value["__torch_generator__"])
        return generator
    if "__numpy_generator__" in value:
        kind = value["__numpy_generator__"].get("bit_generator")
        if kind not in BIT_GENERATORS:
            raise InputError(f"run checkpoint: unknown numpy bit generator {kind!r}")
        generator = current if isinstance(current, np.random.Generator) else None
        if generator is None or type(generator.bit_generator).__name__ != kind:
            generator = np.random.Generator(getattr(np.random, kind)())
        generator.bit_generator.state = value["__numpy_generator__"]
        return generator
    if "__deque__" in value:
        return collections.deque(
            (decode(v, device=device) for v in value["__deque__"]), maxlen=value["maxlen"]
        )
    if "__tuple__" in value:
        return tuple(decode(v, device=device) for v in value["__tuple__"])
    if "__enum__" in value:
        kind = _enums().get(value["__enum__"])
        if kind is None:
            raise InputError(f"run checkpoint: unknown mode type {value['__enum__']!r}")
        return kind(value["value"])
    if "__dataclass__" in value:
        kind = _dataclasses().get(value["__dataclass__"])
        if kind is None:
            raise InputError(f"run checkpoint: unknown record type {value['__dataclass__']!r}")
        return kind(**{k: decode(v, device=device) for k, v in value["fields"].items()})
    return {
        k: decode(v, current.get(k) if isinstance(current, dict) else None, device) for k, v in value.items()
    }


def restore_tensor(current, saved: torch.Tensor, device) -> torch.Tensor:
    """``saved`` on ``device``: copied into ``current`` when that is a tensor of its shape and dtype
    (same object after), else a new tensor."""
    if isinstance(current, torch.Tensor) and current.shape == saved.shape and current.dtype == saved.dtype:
        current.copy_(saved)
        return current
    return saved.to(device)


def object_state(obj, components: frozenset[str]) -> dict:
    """Every attribute of ``obj`` but its ``components`` (the parts it was built with and keeps
    unchanged), encoded: a new attribute that is neither saved nor named a component fails
    ``encode`` loudly rather than being dropped (tests/test_checkpoint.py lists them)."""
    state = {}
    for name, value in vars(obj).items():
        if name in components:
            continue
        try:
            state[name] = encode(value)
        except TypeError as exc:
            raise TypeError(f"{type(obj).__name__}.{name}: {exc}") from None
    return state


def load_object_state(obj, state: dict, device: str | None = None) -> None:
    """Set the attributes ``object_state`` saved back on ``obj`` (tensors in place where they fit)."""
    for name, value in state.items():
        setattr(obj, name, decode(value, getattr(obj, name, None), device))


# -- the file -------------------------------------------------------------------------------------
class RunCheckpoint:
    """One run's checkpoint file and when the loop writes it.

    path: the file. key: a dict of str/number/list values naming the run (the experiment's run
    record: scene, task, seed, parameters); a file of another key is refused. every: steps
    between periodic writes (0: only on ``request_stop``; they guard against a kill that gives
    no warning). info: what to record of this process with each segment of the run (commit,
    card); ``segments`` lists the earlier ones after ``load``.
    """

    def __init__(self, path: str | os.PathLike, key: dict, *, every: int = 10, info: dict | None = None):
        if int(every) < 0:
            raise InputError(f"checkpoint every {every} steps: expected >= 0")
        self.path, self.key, self.every = pathlib.Path(path), dict(key), int(every)
        self.info = dict(info or {})
        self.state: dict | None = None  # the loaded checkpoint's loop state (None: from the start)
        self.segments: list[dict] = []  # the earlier parts of the run (``load``)
        self.stop_requested = False
        self.saved_step: int | None = None
        self.writes = 0
        self.write_s = 0.0

    def load(self) -> RunCheckpoint:
        """Read ``path`` if it exists (else leave ``state`` None); InputError naming the file if
        it is unreadable, of another format or of another run. Returns self."""
        if not self.path.exists():
            return self
        try:
            data = torch.load(self.path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same clear refusal
            # not torch's text: it suggests weights_only=False, i.e. running code from the file
            first = (str(exc).splitlines() or [""])[0][:100]
            detail = (
                "not a file of tensors and plain values" if isinstance(exc, pickle.UnpicklingError) else first
            )
            raise InputError(f"run checkpoint {self.path}: unreadable ({type(exc).__name__}"
                             f"{': ' + detail if detail else ''}); delete it to run from the start") from None  # fmt: skip
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise InputError(f"run checkpoint {self.path}: format {data.get('format') if isinstance(data, dict) else None!r}, "
                             f"this version reads {FORMAT}; delete it to run from the start")  # fmt: skip
        if data.get("key") != self.key:
            saved = data.get("key") if isinstance(data.get("key"), dict) else {}
            differ = sorted(k for k in {*saved, *self.key} if saved.get(k) != self.key.get(k))
            raise InputError(f"run checkpoint {self.path} is of another run (its {', '.join(differ)} "
                             f"{'differs' if len(differ) == 1 else 'differ'}); delete it to run from the start")  # fmt: skip
        self.state, self.segments = data["loop"], list(data.get("segments", []))
        return self

    @property
    def resumes(self) -> bool:
        return self.state is not None

    def request_stop(self) -> None:
        """Stop the run after the step in progress, saving the checkpoint (a signal handler may call it)."""
        self.stop_requested = True

    def due(self, step: int, last_step: int) -> bool:
        """Whether to save after step ``step`` (0-based) of a run of ``last_step + 1`` steps."""
        if self.stop_requested:
            return True
        return self.every > 0 and (step + 1) % self.every == 0 and step < last_step

    def save(self, loop_state: dict, step: int, first_step: int, wall_s: float) -> None:
        """Write the loop's state before step ``step`` atomically; this process's segment runs
        from ``first_step`` and has taken ``wall_s`` [s] of loop wall."""
        t0 = time.perf_counter()
        segment = {
            **self.info,
            "from_step": int(first_step),
            "to_step": int(step),
            "loop_wall_s": float(wall_s),
        }
        data = {"format": FORMAT, "key": self.key, "step": int(step), "segments": [*self.segments, segment],
                "loop": loop_state, "saved_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}  # fmt: skip
        self.path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.path.with_name(f".{self.path.name}.{os.getpid()}.partial")
        torch.save(data, partial)
        os.replace(partial, self.path)
        self.saved_step = int(step)
        self.writes += 1
        self.write_s += time.perf_counter() - t0

    def discard(self) -> None:
        """Remove the file (the run ended and its record is written)."""
        self.path.unlink(missing_ok=True)

    def set_aside(self) -> pathlib.Path | None:
        """Rename the file to ``ID.pt.raised`` (the run raised: its last save may hold a state an
        unseen error had already spoiled, so it is not resumed); returns the new path."""
        if not self.path.exists():
            return None
        aside = self.path.with_name(self.path.name + ".raised")
        os.replace(self.path, aside)
        return aside

    @contextlib.contextmanager
    def active(self):
        """While in it, ``current()`` is this checkpoint: a signal handler asks it to stop
        (``riskmppi experiment`` on SIGTERM) instead of losing the run."""
        _ACTIVE.append(self)
        try:
            yield self
        finally:
            _ACTIVE.remove(self)


_ACTIVE: list[RunCheckpoint] = []


def current() -> RunCheckpoint | None:
    """The checkpoint of the run in progress in this process (``RunCheckpoint.active``), or None."""
    return _ACTIVE[-1] if _ACTIVE else None
