"""The navigation task's definition: what counts as reaching the goal.

The core's success reward and the evaluation metrics (SR, OSR, SPL, SDTW, CLS) both judge
success against this radius, so it lives here, below both, rather than in either.
"""

from __future__ import annotations

SUCCESS_RADIUS_M = 3.0
"""Success threshold ``d_th`` in metres: an agent succeeds when it stops with geodesic distance
to the goal ``< SUCCESS_RADIUS_M`` (strict), as the R2R evaluators do."""

__all__ = ["SUCCESS_RADIUS_M"]
