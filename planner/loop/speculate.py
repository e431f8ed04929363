"""MPPI for the next control step, started before the gate has certified this one.

A control step is MPPI (on the GPU, ~6 ms at N = 1000, H = 15 on an H100) and then the gate (on
the host, ~7.6 ms); one after the other they cap the loop near 70 Hz. With ``RunConfig.speculate``
the loop starts the next step's optimisation as soon as u*_t is known, from the state the gate
predicts it leads to, on a second MPPI (its own rollout, cost and buffers, on its own CUDA stream)
while the host certifies u*_t::

    x^_{t+1} = (q_t + dt (u*_t + E[w]), u*_t + E[w])     the nominal next state
    spare.mean = shift(mppi.mean); spare.optimize(x^_{t+1})   launched, not waited for
    decision = CommandSelector.select(x_t)                    the gate, unchanged
    next step: if the decision applied u*_t itself (PLAN, nothing rejected) and the command
        choice changed no cost setting meanwhile, the spare's plan is adopted (copied into the
        loop's MPPI) instead of optimising from x_{t+1}; otherwise it is dropped and MPPI
        optimises from x_{t+1} as without speculation.

Safety does not depend on it: every command is still certified by the gate from the observed
state x_{t+1}; only the plan MPPI proposes was optimised from x^_{t+1}, which differs from x_{t+1}
by one step's motion noise (the warm start of a delay-compensated MPC). On the CPU the spare runs
in turn (no gain; it is for tests). On by default on CUDA (RunConfig.speculate unset), off on the CPU.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from planner.generators import generator_state, restore_generator
from planner.mpc.mppi import MPPI

__all__ = ["SPARE_SEED_OFFSET", "Speculation"]

#: the spare MPPI samples with seed + this: its own Halton rotation and random stream. With the
#: loop's seed its k-th sample set is the loop's k-th, so the plans of consecutive steps (one the
#: loop's, one the spare's) were optimised over the same sample set (fewer distinct samples over a
#: run: on franka_hearts' through-obstacles tasks 0-4, 9 of 15 runs reached against 12 of the same
#: 15 without speculation; with its own seed 26/30 against 25/30, docs/benchmarks.md)
SPARE_SEED_OFFSET = 7_919_000


def _settings(cost) -> tuple:
    """What the command choice changes in MPPI's cost (planner/loop/select.py): the goal position
    as a copy on the device (no host sync here), the rest as host values."""
    goal = cost.joint_goal
    return (
        cost.goal_position.clone(),
        cost.collision_scale,
        None if goal is None else goal.clone(),
        cost.joint_weight,
        cost.rejection.radius,
    )


def _same(one: tuple, two: tuple) -> bool:
    return all(
        (a is None and b is None)
        or (torch.is_tensor(a) and torch.is_tensor(b) and torch.equal(a, b))
        or a == b
        for a, b in zip(one, two)
    )


class Speculation:
    """spare: a second MPPI like the loop's (same config but its seed, ``SPARE_SEED_OFFSET``; its own
    rollout and cost). dt [s];
    noise_mean: E[w] (nq,) [rad/s] of the declared motion noise."""

    def __init__(self, spare: MPPI, dt: float, noise_mean: np.ndarray):
        self.spare, self.dt = spare, float(dt)
        self.noise_mean = torch.as_tensor(noise_mean, dtype=spare.mean.dtype, device=spare.device)
        self.cuda = spare.device.type == "cuda"
        self.stream = torch.cuda.Stream(device=spare.device) if self.cuda else None
        # x^_{t+1}, kept: a temporary freed on the loop's stream could be reused by the loop's next
        # allocation before the spare's stream has read it (seen with MPPIConfig.graph, where the
        # loop's stream runs far behind the host: NaN states in the spare's plan)
        self._guess = torch.zeros_like(spare.state)
        self._command: torch.Tensor | None = None
        self._settings: tuple | None = None
        self.launched = self.adopted = 0

    def launch(self, mppi: MPPI, state: torch.Tensor) -> None:
        """Start the spare on x^_{t+1} from ``mppi``'s plan (after ``mppi.optimize(state)``)."""
        spare, cost = self.spare, mppi.cost
        command = mppi.command.clone()
        nq = command.shape[0]
        velocity = command + self.noise_mean
        torch.add(state[:nq].to(command.dtype), velocity, alpha=self.dt, out=self._guess[:nq])
        self._guess[nq:].copy_(velocity)
        self._command, self._settings = command, _settings(cost)
        spare.cost.goal_position.copy_(cost.goal_position)
        spare.cost.collision_scale = cost.collision_scale
        spare.cost.joint_goal, spare.cost.joint_weight = cost.joint_goal, cost.joint_weight
        spare.cost.rejection.radius = cost.rejection.radius
        spare.cost.rejection.clear()  # a PLAN step clears the rejections (CommandSelector.begin_step)
        # the loop's plan is copied on the loop's stream, before the spare's stream forks from it: a
        # re-optimisation after a rejection writes the loop's mean while the spare may still run
        for name in ("mean", "variance", "std"):
            getattr(spare, name).copy_(getattr(mppi, name))
        if self.cuda:
            self.stream.wait_stream(torch.cuda.current_stream(spare.device))
        with torch.cuda.stream(self.stream) if self.cuda else contextlib.nullcontext():
            spare.shift()
            spare.optimize(self._guess)
        self.launched += 1

    def usable(self, mppi: MPPI, decision) -> bool:
        """Whether the spare's plan may be adopted at the next step: ``decision`` applied the
        command it was launched for, and the cost settings are those it was launched with."""
        if self._command is None or decision.command is None or decision.rejections != 0:
            return False
        return bool(torch.equal(decision.command, self._command)) and _same(
            _settings(mppi.cost), self._settings
        )

    def adopt(self, mppi: MPPI) -> None:
        """The spare's plan and last iteration become ``mppi``'s (as if it had optimised)."""
        spare = self.spare
        if self.cuda:
            torch.cuda.current_stream(spare.device).wait_stream(self.stream)
        for name in ("mean", "variance", "std", "controls", "states", "total_costs", "step_costs", "weights"):
            getattr(mppi, name).copy_(getattr(spare, name))
        self.adopted += 1
        self._command = None

    def grow_contacts(self) -> bool:
        """The spare's Newton contact buffer doubled if its last optimisation filled it (as the
        loop's own, ``ContactForceCost.grow_if_overflowed``; read after ``adopt`` or ``drop``)."""
        grow = getattr(self.spare.cost.contact, "grow_if_overflowed", None)
        if grow is None or not grow():
            return False
        self.spare.invalidate_graph()
        return True

    def state_dict(self) -> dict:
        """The counters and, on the CPU, the spare's sample generator (planner/loop/checkpoint.py;
        a CUDA one is reseeded on resume, as MPPI's); a plan in flight is not saved (the loop
        resumes without adopting one, and the spare copies the loop's plan at its next launch)."""
        return {
            "launched": self.launched,
            "adopted": self.adopted,
            "generator": generator_state(self.spare.sampler.generator),
        }

    def load_state_dict(self, state: dict, resume_seed: int = 0) -> None:
        self.launched, self.adopted = int(state["launched"]), int(state["adopted"])
        generator = self.spare.sampler.generator
        # a CUDA one from the resume seed (2026-12-24's files saved its state: not used)
        saved = state.get("generator") if generator.device.type == "cpu" else None
        restore_generator(generator, saved, resume_seed)

    def drop(self) -> None:
        """Forget the launched plan (the loop optimises from the observed state instead)."""
        if self.cuda:
            torch.cuda.current_stream(self.spare.device).wait_stream(self.stream)
        self._command = None
