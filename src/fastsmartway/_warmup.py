"""One call that compiles (or loads from numba's disk cache) every kernel a run needs."""

from __future__ import annotations

from .clearance import warm_clearance
from .describe import DescriberConfig, warm_kernels

__all__ = ["warmup"]


def warmup(config: DescriberConfig | None = None, *, simulator: bool = True) -> None:
    """Compile, or load from numba's disk cache, the kernels of a run.

    The describer's (one view, three frontal views, a 12-view panorama), the
    corridor clearance and motion guard, the metrics' DTW and, unless
    ``simulator`` is False, the built-in simulator's ray caster and grid
    search. Call it once at start-up (``fastsmartway warmup`` does it for a
    container image, CI or a pool of workers) so the first step is not the
    compile; later runs load the compiled code from numba's cache.

    Raises:
        InvalidInputError: ``config`` is not a DescriberConfig.
    """
    warm_kernels(config)
    warm_clearance(config)  # a robot's first step clamps and guards: no compile on the robot
    from .eval import metrics

    metrics.ndtw([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    if simulator:
        from .sim import warm_simulator

        warm_simulator()
