"""What the training benchmarks share: a run with the wall time of every iteration."""

from __future__ import annotations

import time

import gs2m


def timed_training(data: gs2m.Dataset, cfg: gs2m.TrainConfig, adapter: str | None) -> tuple[gs2m.Trainer, list[float]]:
    """Trains ``cfg.iterations`` iterations; returns the trainer and each iteration's seconds."""
    trainer = gs2m.Trainer(data, cfg, adapter=adapter)
    times = []
    while trainer.iteration < cfg.iterations:
        t0 = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - t0)
    return trainer, times
