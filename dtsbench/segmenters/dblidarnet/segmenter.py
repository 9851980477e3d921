"""``--segmenter dblidarnet``: a trained DBLiDARNet checkpoint as a per-scan segmenter.

Scan -> range image in the checkpoint's view -> the checkpoint's input normalisation -> network
-> softmax -> every point reads its pixel's probabilities (``coverage``: over which directions); no
thread counts are set.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtsbench.errors import CheckpointError
from dtsbench.labels import OBJECTS, ClassSet
from dtsbench.scan import Scan

DEFAULT_WEIGHTS = "dblidarnet-sim-v2-real-kitti-tracking.pt"
"""The shipped weights, loaded by default: sim-v2's train split, then unlabelled real KITTI scans."""
SIM_ONLY_WEIGHTS = "dblidarnet-sim-v2-kitti-tracking.pt"
"""Shipped weights trained on sim-v2's train split alone; loaded with ``weights=``."""

COVERAGES = ("auto", "full", "view")

BACKENDS = ("fast", "fast-numba", "plain")
"""CPU inference backends, all equal to the plain module to float32 rounding: the fast runner
with torch ops (``fast.py``), with its numba kernels, and the plain PyTorch module."""


def shipped_weights_path() -> Path:
    """The shipped checkpoint: in a checkout (or editable install) repo/baselines/weights/, else
    where a wheel installs it (``<prefix>/share/dtsbench/weights/``); the checkout's path when
    neither exists (the error names it)."""
    import sys
    checkout = Path(__file__).resolve().parents[3] / "baselines" / "weights" / DEFAULT_WEIGHTS
    if checkout.exists():
        return checkout
    for prefix in dict.fromkeys([sys.prefix, sys.base_prefix]):
        installed = Path(prefix) / "share" / "dtsbench" / "weights" / DEFAULT_WEIGHTS
        if installed.exists():
            return installed
    return checkout


class DBLiDARNetSegmenter:
    """DBLiDARNet segmenter.

    weights      checkpoint path (default: the shipped weights)
    device       "cpu", "cuda", ... (default: cuda if available, else cpu)
    backend      CPU only: "auto" (default: the faster of "fast" and "fast-numba", timed once, ``backend.py``)
                 or one of ``BACKENDS``
    outside      "background" (default) or "uniform": probabilities of points outside the view
    num_classes  refuse a checkpoint with another class count
    view         refuse a checkpoint made for another view (a name in ``projection.VIEWS``)
    precision    CPU fast runner only: "float32" (default) or "bfloat16" (opt-in: faster on CPUs
                 with AMX / AVX512-BF16, probabilities within about 1e-2 of float32)
    coverage     "auto" (default): "view" where the data scores only the camera's field of view
                 (``scored_field``, set by the evaluation), else "full"; "full": the scan turned so that
                 each of ``sectors`` directions faces the view, the views that saw a point averaged;
                 "view": the checkpoint's view only (docs/segmenters.md, "The whole turn")
    sectors      coverage="full", partial view: directions turned to (default: twice the views needed)
    """

    name = "dblidarnet"

    def __init__(self, weights: "str | os.PathLike[str] | None" = None, device: str | None = None,
                 outside: str = "background", num_classes: int | None = None,
                 view: str | None = None, precision: str = "float32", backend: str = "auto",
                 coverage: str = "auto", sectors: int | None = None):
        import torch
        from dtsbench.projection import get_view
        from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
        path = Path(weights) if weights is not None else shipped_weights_path()
        if weights is None and not path.exists():
            raise CheckpointError(f"{path}: the shipped DBLiDARNet weights are missing; pass weights=PATH "
                                  "(--weights) or train some with `dtsbench train`")
        if outside not in ("background", "uniform"):
            raise CheckpointError(f"outside must be 'background' or 'uniform', got {outside!r}")
        if coverage not in COVERAGES:
            raise CheckpointError(f"coverage must be one of {', '.join(map(repr, COVERAGES))}, got {coverage!r}")
        self.coverage, self.outside = coverage, outside
        self.scored_field = "full"     # what the data scores; the evaluation sets it (see coverage)
        obj = ckpt.load(path)
        try:
            want_view = get_view(view) if view is not None else None
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        ckpt.check_compatible(obj, path, view=want_view, num_classes=num_classes)
        self.path, self.view = path, ckpt.view_of(obj, path)
        tiles = int(np.ceil(360.0 / self.view.hfov_deg - 1e-9))
        self.sectors = 2 * tiles if sectors is None else int(sectors)
        if not self.view.full_turn and self.sectors < tiles:
            raise CheckpointError(f"sectors={self.sectors}: {tiles} views of {self.view.hfov_deg:g} "
                                  f"degrees are needed to cover the turn")
        names = tuple(obj["classes"]["names"])
        self.classes = OBJECTS if names == OBJECTS.names else ClassSet(
            name=obj["classes"].get("name") or "checkpoint", names=names, colors=((0.5, 0.5, 0.5),) * len(names))
        self.meta = obj.get("meta", {})
        self._mean, self._std = (np.asarray(obj["norm"][k], np.float32) for k in ("mean", "std"))
        if self._mean.shape != (5,) or self._std.shape != (5,) or not (self._std > 0).all():
            raise CheckpointError(f"{path}: bad input normalisation in checkpoint")
        self.model = ckpt.build_model(obj, path)
        if self.model.config.in_channels != 5:
            raise CheckpointError(f"{path}: network takes {self.model.config.in_channels} channels, "
                                  "range images have 5")
        if self.model.config.num_classes != len(self.classes):
            raise CheckpointError(f"{path}: network has {self.model.config.num_classes} outputs for "
                                  f"{len(self.classes)} classes")
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        # backend=auto: chosen by measurement at the size and thread count of each scan; "fast" until then
        self._auto_backend = backend == "auto" and self.device.type == "cpu"
        self._auto_choice: dict[tuple, tuple[str, object]] = {}
        if backend != "auto" and backend not in BACKENDS:
            raise CheckpointError(f"backend must be one of auto, {', '.join(BACKENDS)}, got {backend!r}")
        if backend == "fast-numba":
            from dtsbench.segmenters.dblidarnet.fast import numba_kernels
            try:
                numba_kernels()
            except ImportError as exc:
                raise CheckpointError(f"backend 'fast-numba': {exc}") from None
        self.backend = "fast" if backend == "auto" else backend
        self._precision, self._runner = precision, None
        if self.device.type == "cpu" and self.backend != "plain":
            from dtsbench.segmenters.dblidarnet.fast import PRECISIONS
            if precision not in PRECISIONS:
                raise CheckpointError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
            self._runner = self._new_runner("numba" if self.backend == "fast-numba" else "torch")
        else:
            if self.device.type != "cpu":
                self.backend = "plain"
            self.model = self.model.to(self.device)

    @property
    def stateless(self) -> bool:
        """Copies (``clone``) may run on different scans at once: on the CPU (a GPU runs one
        scan at a time anyway)."""
        return self.device.type == "cpu"

    def clone(self) -> "DBLiDARNetSegmenter":
        """A copy for another thread: the same network (read only), its own fast runners (they
        keep scratch buffers)."""
        import copy
        twin = copy.copy(self)
        twin._auto_choice = {}
        if self._runner is not None:
            twin._runner = self._new_runner(self._runner.kernels)
        return twin

    def _new_runner(self, kernels: str):
        from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
        return FastDBLiDARNet(self.model, precision=self._precision, kernels=kernels)

    def reset(self) -> None:
        """No state between scans."""

    def _choose_backend(self, size: tuple[int, int]) -> None:
        """backend=auto: the fastest CPU backend at ``size`` and torch's present thread count
        (timed once per size and count; one runner per backend kept)."""
        import torch
        from dtsbench.segmenters.dblidarnet.backend import choose
        key = (tuple(size), torch.get_num_threads())
        if key not in self._auto_choice:
            name = choose(self.model, key[0])
            runner = next((r for b, r in self._auto_choice.values() if b == name), None)
            if runner is None and name != "plain":
                runner = self._new_runner("numba" if name == "fast-numba" else "torch")
            self._auto_choice[key] = (name, runner)
        self.backend, self._runner = self._auto_choice[key]

    def pixel_probabilities(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 5) raw range image -> (H, W, C) float32 softmax probabilities."""
        import torch
        if self._auto_backend:
            self._choose_backend(tuple(np.shape(image)[:2]))
        x = (np.asarray(image, np.float32) - self._mean) / self._std
        t = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]
        with torch.inference_mode():
            logits = self._runner(t) if self._runner is not None else self.model(t.to(self.device))
            probs = torch.softmax(logits.float(), dim=1)[0].permute(1, 2, 0)
            return probs.cpu().numpy().astype(np.float32, copy=False)

    def active_mode(self) -> str:
        """What the network runs on for this data: "view" or "full" (``coverage``)."""
        if self.view.full_turn:
            return "view"          # a full-turn checkpoint: its own view is the turn
        if self.coverage == "auto":
            return "view" if self.scored_field == "camera" else "full"
        return self.coverage

    def sector_angles(self) -> np.ndarray:
        """coverage="full": the directions (degrees, anticlockwise from +x) turned to face forward."""
        return np.arange(self.sectors) * (360.0 / self.sectors)

    def _probabilities(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, C) probabilities of the points in one pass over the view, and which points it saw."""
        from dtsbench.projection import project
        proj = project(points, self.view)
        return proj.gather(self.pixel_probabilities(proj.image), fill=0.0).astype(np.float32, copy=False), proj.in_view

    def predict(self, scan: Scan) -> np.ndarray:
        """(N, C) float32 probabilities for the scan's points."""
        points = scan.points
        if self.active_mode() == "full":
            out = np.zeros((len(points), len(self.classes)), np.float32)
            seen = np.zeros(len(points), np.int32)
            turned = np.array(points, np.float32, copy=True)
            for deg in self.sector_angles():
                # the scan turned by -deg about z: direction `deg` now faces +x
                c, s = np.float32(np.cos(np.radians(deg))), np.float32(np.sin(np.radians(deg)))
                turned[:, 0] = c * points[:, 0] + s * points[:, 1]
                turned[:, 1] = c * points[:, 1] - s * points[:, 0]
                probs, inside = self._probabilities(turned)
                out[inside] += probs[inside]
                seen += inside
            inside = seen > 0
            out[inside] /= seen[inside, None]
        else:
            out, inside = self._probabilities(points)
        outside = ~inside
        if outside.any():
            out[outside] = 1.0 / len(self.classes) if self.outside == "uniform" else 0.0
            if self.outside == "background":
                out[outside, 0] = 1.0
        return out
