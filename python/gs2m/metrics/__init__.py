"""Evaluation metrics: mesh Chamfer distance / F-score (:mod:`.mesh`), the DTU protocol (:mod:`.dtu`),
image PSNR and SSIM and rendered views (:mod:`.images`).

Mesh metrics compare point sets sampled uniformly (area-weighted) on the
triangles of both meshes, with nearest neighbours from ``scipy.spatial.cKDTree``
(sample-to-sample distances, as the DTU and Tanks-and-Temples scripts do; the
sampling adds a bias of roughly half the sample spacing). Image metrics follow
3DGS's ``metrics.py``: PSNR ``= -10 log10(MSE)`` for data in [0, 1] and SSIM
with an 11×11 Gaussian window (σ = 1.5), zero padding, C1 = 0.01², C2 = 0.03².
:func:`evaluate_views` applies them to a trained scene's renders of a dataset's
views (the held-out test split, usually), averaging per view as 3DGS does.

:func:`dtu_chamfer` is the DTU MVS 2014 protocol (observation mask, ground plane, 0.2 mm
down-sampling, 20 mm outlier cut-off) as the neural-surface community runs it: a step-for-step
reimplementation of jzhangbs's DTUeval-python ``eval.py`` (github.com/jzhangbs/DTUeval-python),
the script behind NeuS's, 2DGS's and PGSR's ``eval_dtu``.
"""

from __future__ import annotations

from .dtu import DtuProtocol, dtu_chamfer, dtu_downsample, dtu_sample_mesh
from .images import evaluate_views, psnr, ssim
from .mesh import chamfer, sample_surface

__all__ = [
    "DtuProtocol",
    "chamfer",
    "dtu_chamfer",
    "dtu_downsample",
    "dtu_sample_mesh",
    "evaluate_views",
    "psnr",
    "sample_surface",
    "ssim",
]
