"""Registry of the learned dynamics models, by the names the CLI and the planner use.

    rmdesko      RM-DeSKO (ours; paper section III-B)
    rmdesko-n    RM-DeSKO-N, control net B(x, u)
    rmdesko-a    RM-DeSKO-A, state-dependent control matrix B(x)
    dku          deep Koopman with control (Shi & Meng 2022)
    lstm, mlp, transformer   the paper's baselines

``default_config(name, nq, robot)`` gives the paper's sizes: hidden width 64 for the Panda,
[64, 128, 64] for the UR5e (RM-DeSKO family); DKU observables 34; LSTM 4 x 64; Transformer 64-d, 2 layers.
"""

from __future__ import annotations

from typing import Any

from .base import DynamicsModel, ModelConfig
from .baselines import LSTMModel, MLPModel, TransformerModel
from .koopman import DKU, RMDeSKO, RMDeSKOControlNet, RMDeSKOStateInput

__all__ = ["MODELS", "default_config", "build_model", "DynamicsModel", "ModelConfig"]

MODELS: dict[str, type[DynamicsModel]] = {
    "rmdesko": RMDeSKO,
    "rmdesko-n": RMDeSKOControlNet,
    "rmdesko-a": RMDeSKOStateInput,
    "dku": DKU,
    "lstm": LSTMModel,
    "mlp": MLPModel,
    "transformer": TransformerModel,
}


def _check_name(name: str) -> str:
    key = name.strip().lower()
    if key not in MODELS:
        raise ValueError(f"model {name!r}: expected one of {', '.join(MODELS)}")
    return key


def default_config(name: str, nq: int, robot: str = "", **overrides: Any) -> ModelConfig:
    """The paper's architecture for model ``name`` on a robot with ``nq`` joints; ``overrides`` win."""
    key = _check_name(name)
    if nq < 1:
        raise ValueError(f"nq: expected a positive joint count, got {nq}")
    fields: dict[str, Any] = {"name": key, "nq": nq, "robot": robot}
    if key.startswith("rmdesko"):
        fields.update(hidden=(64, 128, 64) if "ur5" in robot.lower() else (64,), latent_dim=64)
    elif key == "dku":
        fields.update(latent_dim=34)
    elif key == "lstm":
        fields.update(layers=4, width=64)
    elif key == "transformer":
        fields.update(layers=2, width=64, heads=4)
    fields.update({k: v for k, v in overrides.items() if v is not None})
    if "hidden" in fields:
        fields["hidden"] = tuple(int(h) for h in fields["hidden"])
    return ModelConfig(**fields)


def build_model(config: ModelConfig) -> DynamicsModel:
    """A freshly initialised model for ``config`` (use ``torch.manual_seed`` for reproducibility)."""
    return MODELS[_check_name(config.name)](config)
