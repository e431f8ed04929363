"""Learned dynamics of the noisy arm (PyTorch only): RM-DeSKO and the paper's baselines.

- ``rmdesko.dataset``: the trajectory dataset format (``.npz``) and its validation
- ``rmdesko.models``: the model registry (``build_model``, ``default_config``)
- ``rmdesko.koopman`` / ``rmdesko.baselines``: RM-DeSKO (+N, +A), DKU / MLP, LSTM, Transformer
- ``rmdesko.train``: H-step MSE training with the DeSKO entropy constraint
- ``rmdesko.checkpoint``: weights files (config + parameters, ``weights_only`` loading)
- ``rmdesko.evaluate``: Table I / Fig. 4 prediction-error statistics
"""

__all__: list[str] = []
