"""Stage 2, training: :func:`train_stage` with checkpoints, resume and re-run skipping."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable, Optional, Union

from .errors import GpuMemoryError, InputError
from .inputs import Inputs
from .metrics.images import view_psnr
from .progress import Run
from .training import TrainConfig, Trainer
from .workdir import fingerprint, write_atomic, write_state


def train_stage(inputs: Inputs, workdir: Union[str, Path], config: TrainConfig, *, adapter: Optional[str] = None,
                resume: bool = False, checkpoint_every: Optional[int] = None, run: Optional[Run] = None,
                state: Optional[dict] = None,
                callback: Optional[Callable[[Trainer, dict], None]] = None) -> tuple[Trainer, list[list[float]], str]:
    """Stage 2: train the Gaussians (or take a finished training from the work directory).

    Writes ``workdir/checkpoints/train.ckpt`` and ``history.json`` every ``checkpoint_every``
    iterations and at the end; on Ctrl-C it checkpoints and re-raises ``KeyboardInterrupt``.

    ``callback(trainer, step)``, when given, runs after every step (the live viewer's hook).

    Returns:
        ``(trainer, history, note)``: the trained trainer, ``[[iteration, loss, #Gaussians], ...]``
        and a note on what happened (skipped, resumed).

    Raises:
        InputError: the loss became NaN/Inf (the message points at ``--resume``), or a resume
            with changed settings.
        GpuMemoryError: the scene outgrew the device (the message names --max-gaussians/--resolution).
    """
    run = run or Run(quiet=True)
    workdir = Path(workdir)
    ckdir = workdir / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    ckpt, hist_path = ckdir / "train.ckpt", ckdir / "history.json"
    state = state if state is not None else {}
    key = fingerprint({"inputs": state.get("inputs", {}).get("key"), "train": dataclasses.asdict(config)})
    prev = state.get("train", {})
    history: list[list[float]] = []
    data = inputs.dataset
    note = ""
    trainer = None
    if ckpt.is_file() and prev.get("key") == key and prev.get("done"):
        trainer = Trainer.resume(ckpt, data, config, adapter)
        history = json.loads(hist_path.read_text()) if hist_path.is_file() else []
        return trainer, history, f"skipped: finished in a previous run ({trainer.iteration} iterations)"
    if resume:
        if not ckpt.is_file():
            run.notice(f"--resume: no checkpoint in {ckdir}; training from the start")
        elif prev.get("key") != key:
            changed = sorted(k for k, v in dataclasses.asdict(config).items() if prev.get("config", {}).get(k) != v)
            raise InputError(
                f"--resume: the checkpoint in {ckdir} was made with other settings (changed: {', '.join(changed) or 'the inputs'}); "
                "re-run with the settings of that run, or drop --resume to train afresh"
            )
        else:
            trainer = Trainer.resume(ckpt, data, config, adapter)
            history = [h for h in (json.loads(hist_path.read_text()) if hist_path.is_file() else []) if h[0] <= trainer.iteration]
            note = f"resumed at iteration {trainer.iteration}"
            run.notice(f"resuming the training from {ckpt} at iteration {trainer.iteration} of {config.iterations}")
    elif ckpt.is_file() and prev.get("key") == key and not prev.get("done"):
        run.notice(f"an interrupted training (iteration {prev.get('iteration', '?')}) is in {ckdir}; starting afresh "
                   "(pass --resume to continue it)")
    if trainer is None:
        trainer = Trainer(data, config, adapter)
    state["train"] = {"key": key, "done": False, "iteration": trainer.iteration, "config": dataclasses.asdict(config)}
    write_state(workdir, state)
    every = checkpoint_every or max(50, config.iterations // 10)
    last_saved = trainer.iteration if note else 0
    psnr: Optional[float] = None  # measured on the first step (fresh or resumed), then every 10

    def save() -> None:
        trainer.save_checkpoint(ckpt)
        write_atomic(hist_path, json.dumps(history))
        state["train"]["iteration"] = trainer.iteration
        write_state(workdir, state)

    bar = run.bar(config.iterations, "train", initial=trainer.iteration)
    try:
        while trainer.iteration < config.iterations:
            try:
                s = trainer.step()
            except InputError as err:
                where = (f"the last checkpoint {ckpt} is at iteration {last_saved}; re-run the same command with "
                         "--resume to continue from it" if last_saved else
                         "no checkpoint was written yet; re-run (perhaps with another --seed)")
                raise InputError(f"training stopped at iteration {trainer.iteration + 1}: {err}. {where}; if it happens "
                                 "again, lower the learning rates (train.lr_* in --config)") from err
            except GpuMemoryError as err:
                raise GpuMemoryError(f"{err}. The scene outgrew the device at {trainer.num_gaussians:,} Gaussians: "
                                     "lower --max-gaussians or --resolution") from err
            history.append([s["iteration"], round(float(s["loss"]), 6), s["num_gaussians"]])
            bar.update(1)
            if callback is not None:
                callback(trainer, s)
            report = s["iteration"] % 10 == 0 or s["iteration"] == config.iterations
            if report or psnr is None:
                # A running PSNR: one training view every 10 iterations, in turn (one extra render).
                k = (s["iteration"] // 10) % len(data.cameras)
                psnr = view_psnr(trainer, data.cameras[k], data.images[k], None if data.masks is None else data.masks[k])
            if report:
                run.event("progress", stage="train", iteration=s["iteration"], total=config.iterations,
                          loss=s["loss"], psnr=psnr, num_gaussians=s["num_gaussians"])
            bar.set_postfix(loss=f"{s['loss']:.4f}", psnr=f"{psnr:.2f}", gaussians=f"{s['num_gaussians']:,}", refresh=False)
            if trainer.iteration % every == 0 and trainer.iteration < config.iterations:
                save()
                last_saved = trainer.iteration
    except KeyboardInterrupt:
        bar.close()
        save()
        msg = (f"interrupted at iteration {trainer.iteration} of {config.iterations}; checkpoint saved to {ckpt}. "
               "Run the same command with --resume to continue")
        run.notice(msg)
        raise
    finally:
        bar.close()
    save()
    state["train"]["done"] = True
    write_state(workdir, state)
    return trainer, history, note
