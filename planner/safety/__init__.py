"""Everything a certificate depends on.

- ``gate``: the risk budget, the motion uncertainty and the gate that certifies a command.
- ``certify``: the certifier, one pipeline over batches of pose and swept checks through its
  stages (falsify, bound, SOS); ``adapter``: the gate's view of it.
- ``sos``: polynomial composition and the SOS programs.
- ``link_ellipsoids``: the link ellipsoids and their inflation by the motion noise.
"""
