"""The live viewer's cost per training iteration on the sample (issue 22): the same training run in
one process with no viewer, with the viewer open and no browser, and with headless chromium
connected (WebGL through SwiftShader: on a CPU-only machine the browser's drawing competes with
the training for the cores); ratios against the run without viewer, and the time spent inside the
viewer's updates (read-back, conversion, sending); losses checked bit-identical.

    python benchmarks/viewer.py WORKDIR [--iterations 200] [--repeats 2] [--adapter cpu] [--browser-cpus 1]

``--browser-cpus`` stands in for a browser on another machine: chromium (and Playwright's driver)
run on those CPUs only (every thread, SwiftShader's self-pinned workers included), and every mode's
training on the others (lavapipe's threads capped to them), so the ratio holds what the viewer
costs the training process, not the cores it shares.

WORKDIR is a work directory of ``gs2m reconstruct examples/sample --preset fast`` (its SfM is reused,
the training is the fast preset's schedule at 128 px). The modes alternate, ``--repeats`` times,
so that a change in the machine's load falls on all of them. Not a test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np

import gs2m
from gs2m.inputs import reload_sfm
from gs2m.options import PRESETS, resolve_options, train_config
from gs2m.viewer import LiveView, Viewer
from gs2m.workdir import read_state
from timing import commit

ROOT = Path(__file__).resolve().parents[1]
MODES = ("no viewer", "viewer, no browser", "viewer + chromium")


def _pin(cpus: set[int], pid: str = "self") -> None:
    """Every thread of process ``pid`` onto ``cpus``; threads started later inherit it."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except (ProcessLookupError, PermissionError):  # a thread that ended, or not ours to move
            pass


def _pin_descendants(cpus: set[int]) -> None:
    """Every thread of every process below this one onto ``cpus``. Chromium's GPU process runs
    SwiftShader, whose worker threads pin themselves one per core (and at nice −8), so the mask
    they inherited does not hold them."""
    parent = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        parent[pid] = next(line.split()[1] for line in status.splitlines() if line.startswith("PPid:"))
    ours, grew = {str(os.getpid())}, True
    while grew:
        new = {pid for pid, pp in parent.items() if pp in ours} - ours
        ours |= new
        grew = bool(new)
    for pid in ours - {str(os.getpid())}:
        _pin(cpus, pid)


def _run(data, config, adapter, live=None) -> tuple[float, float, list]:
    """Seconds of the whole run (steps and viewer updates), seconds inside the viewer's updates,
    and the run's losses."""
    trainer = gs2m.Trainer(data, config, adapter)
    losses = []
    in_viewer = 0.0
    start = time.perf_counter()
    while trainer.iteration < config.iterations:
        s = trainer.step()
        losses.append(s["loss"])
        if live is not None:
            t0 = time.perf_counter()
            live.update(trainer, s)
            in_viewer += time.perf_counter() - t0
    return time.perf_counter() - start, in_viewer, losses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("workdir", type=Path)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--adapter", default=None)
    ap.add_argument("--browser-cpus", type=lambda v: {int(c) for c in v.split(",")}, default=None,
                    help="comma-separated CPUs for the browser alone (the training gets the rest)")
    args = ap.parse_args()
    train_cpus = os.sched_getaffinity(0) - (args.browser_cpus or set())
    if args.browser_cpus:
        if not train_cpus:
            ap.error("--browser-cpus leaves no CPU for the training")
        os.environ["LP_NUM_THREADS"] = str(len(train_cpus))  # read when lavapipe's device starts
    from playwright.sync_api import sync_playwright

    inputs = reload_sfm(ROOT / "examples" / "sample", args.workdir, read_state(args.workdir)["inputs"], lambda _: None)
    data = inputs.dataset
    config = train_config(resolve_options({"preset": "fast", "iterations": args.iterations}),
                          PRESETS["fast"]["max_gaussians"])
    info = gs2m.adapter_info(args.adapter)
    print(f"gs2m viewer benchmark — the sample, {len(data.cameras)} views at {data.cameras[0].width}x"
          f"{data.cameras[0].height}, {args.iterations} iterations (fast preset), adapter {info['name']} "
          f"({info['backend']}), commit {commit()}, training on CPUs {sorted(train_cpus)}, browser on "
          f"{sorted(args.browser_cpus or train_cpus)}")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = Viewer(port=port)
    seconds: dict[str, list[float]] = {m: [] for m in MODES}
    direct: dict[str, list[float]] = {m: [] for m in MODES}
    losses = {}
    if args.browser_cpus:
        _pin(args.browser_cpus)  # the driver and chromium, started now, inherit these CPUs
    with sync_playwright() as p:
        _pin(train_cpus)
        browser = p.chromium.launch(executable_path=shutil.which("chromium"),
                                    args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                                          "--ignore-gpu-blocklist"])
        for _ in range(args.repeats):
            for mode in MODES:
                page = None
                if mode == MODES[2]:
                    page = browser.new_page(viewport={"width": 1280, "height": 720})
                    page.goto(f"http://127.0.0.1:{port}")
                    while not viewer.server.get_clients():
                        time.sleep(0.1)
                    if args.browser_cpus:
                        time.sleep(2)  # the page's WebGL context (SwiftShader's threads) comes up
                        _pin_descendants(args.browser_cpus)
                live = None if mode == MODES[0] else LiveView(viewer, config.iterations)
                t, t_viewer, losses[mode] = _run(data, config, args.adapter, live)
                seconds[mode].append(t)
                direct[mode].append(t_viewer)
                if live is not None:
                    live.remove()
                if page is not None:
                    page.close()
                    while viewer.server.get_clients():
                        time.sleep(0.1)
                print(f"  {mode:<20} {1e3 * t / args.iterations:8.1f} ms/it, in the viewer's updates "
                      f"{1e3 * t_viewer / args.iterations:6.2f} ms/it")
        browser.close()
    viewer.close()
    # The wall-time ratio holds the browser's share of the cores too; the time inside the updates
    # (read-back, conversion, sending) is the viewer's own cost, against the same run's step time.
    base = float(np.median(seconds[MODES[0]]))
    print(f"{'mode':<20} {'ms/it':>8} {'vs none':>8} {'in updates ms/it':>17} {'share of the run':>17}")
    for mode in MODES:
        t, d = float(np.median(seconds[mode])), float(np.median(direct[mode]))
        share = np.median([v / w for v, w in zip(direct[mode], seconds[mode])])
        print(f"{mode:<20} {1e3 * t / args.iterations:8.1f} {t / base:8.3f} {1e3 * d / args.iterations:17.2f} "
              f"{100 * share:16.2f}%")
    same = all(losses[m] == losses[MODES[0]] for m in MODES)
    print(f"losses bit-identical in the three modes: {same}")


if __name__ == "__main__":
    main()
