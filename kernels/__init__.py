"""Warp kernels of riskmppi, one module per pipeline stage. No torch here."""

import warp as wp

# No banner or per-module load lines on stdout (``--json`` output must stay one object);
# warnings and errors still show.
wp.config.log_level = wp.LOG_WARNING
