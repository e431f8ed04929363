"""The closed loop (Algorithm 1): optimize -> select -> execute -> record.

- ``closed_loop``: ``ClosedLoop`` and its config, wiring the parts below.
- ``select``: the command choice (one typed ``Decision`` per step); ``park``: the certified hold
  set and the backup policy behind it.
- ``record``: the step record; ``run_file``: RUN.npz + RUN.json; ``metrics``: outcomes and the
  collision audit; ``tasks``: the task generator of the benchmark protocol.
"""
