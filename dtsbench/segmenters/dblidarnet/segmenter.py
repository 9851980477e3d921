"""``--segmenter dblidarnet``: a trained DBLiDARNet checkpoint as a per-scan segmenter.

Scan -> range image in the checkpoint's view -> the checkpoint's input normalisation ->
network -> softmax -> every point reads its pixel's probabilities (points sharing a pixel share
its prediction).

Coverage: a checkpoint trained on a front view (the 90-degree KITTI-tracking or SqueezeSeg view)
has only seen points ahead of the sensor: its x input is positive and |y| < x. ``coverage="full"``
labels the whole turn the way the network was trained: the scan is turned about z so that each
of ``sectors`` directions (default 8, 45 degrees apart) faces forward, the network runs on the
checkpoint's own view of each turned scan, and each point's probabilities are the mean over the
views that saw it (two each for 8 sectors of a 90-degree view). ``coverage="view"`` runs on the
checkpoint's own view only. ``"auto"`` (the default) is "view" when the data set scores only the
camera's field of view (KITTI tracking, SqueezeSeg: ``Dataset.scored_field``, set by the
evaluation) and "full" otherwise. A checkpoint trained on the full turn (the 64 x 2048 view)
runs on it in one pass.

Points the network does not see (outside the view, above / below the vertical field of view, or
with no valid range) get probability 1 for class 0 (background); ``outside="uniform"`` gives
them 1/C for every class instead.

By default it loads the shipped weights ``baselines/weights/dblidarnet-sim-v2-real-kitti-tracking.pt``
(trained on the embedded benchmark's train split and fine-tuned on unlabelled real KITTI scans
with a teacher's pseudo-labels; see the model card there); ``weights=PATH`` loads any other
DBLiDARNet checkpoint, e.g. the shipped simulator-only weights
``baselines/weights/dblidarnet-sim-v2-kitti-tracking.pt``. Runs on CUDA when present, else on
the CPU with the fastest exact backend (``BACKENDS``; ``backend=`` picks one).

The segmenter sets no thread counts: it runs with torch's and numba's as the evaluation set them.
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
"""What the network runs on (the module's docstring, "Coverage")."""

BACKENDS = {
    "fast": "the fast runner with torch ops only (fast.py, kernels='torch')",
    "fast-numba": "the fast runner with its numba kernels (kernels='numba'); faster than 'fast' "
                  "only on a loaded machine, slower on a quiet one",
    "plain": "the plain PyTorch module",
}
"""CPU inference backends, all equal to the plain module to float32 rounding (``backend="auto"``,
the default, times "fast" and "fast-numba" and keeps the faster); ``dtsbench bench --backends``
times them side by side on this machine (docs/segmenters.md, "CPU backends")."""


def shipped_weights_path() -> Path:
    """Where the shipped checkpoint lives: in a source checkout (or an editable install)
    repo/baselines/weights/, else where a wheel installs it (``<prefix>/share/dtsbench/weights/``,
    pyproject's data-files). The checkout's path when neither exists (the error names it)."""
    import sys

    checkout = Path(__file__).resolve().parents[3] / "baselines" / "weights" / DEFAULT_WEIGHTS
    if checkout.exists():
        return checkout
    for prefix in dict.fromkeys([sys.prefix, sys.base_prefix]):
        installed = Path(prefix) / "share" / "dtsbench" / "weights" / DEFAULT_WEIGHTS
        if installed.exists():
            return installed
    return checkout


def _class_set(names: list[str], name: str) -> ClassSet:
    if tuple(names) == OBJECTS.names:
        return OBJECTS
    grey = (0.5, 0.5, 0.5)
    return ClassSet(name=name or "checkpoint", names=tuple(names), colors=tuple(grey for _ in names))


class DBLiDARNetSegmenter:
    """DBLiDARNet segmenter.

    weights      checkpoint path (default: the shipped weights)
    device       "cpu", "cuda", ... (default: cuda if available, else cpu)
    backend      CPU only: "auto" (default): the fastest backend at the size the network runs on
                 and torch's thread count for the scan, timed once per machine, size and count
                 and remembered (``dtsbench.segmenters.dblidarnet.backend``); or "fast",
                 "fast-numba" or "plain", see ``BACKENDS``
    outside      "background" (default) or "uniform": probabilities of points outside the view
    num_classes  refuse a checkpoint with another class count
    view         refuse a checkpoint made for another view (a name in ``projection.VIEWS``)
    precision    CPU fast runner only: "float32" (default; the module's outputs to float
                 rounding) or "bfloat16" (opt-in: bfloat16 convolutions, faster on CPUs with
                 AMX / AVX512-BF16, probabilities within about 1e-2 of float32)
    adapt        "none" (default) or "bn": test-time adaptation of the BatchNorm statistics
                 over the stream, scan by scan, from each sequence's start
                 (``dtsbench.segmenters.dblidarnet.bn_adapt``; one extra forward pass per scan)
    adapt_prior  adapt=bn: weight of the checkpoint's statistics, in network passes (one per
                 scan; one per sector with coverage="full") (default 0: the first pass's
                 statistics replace them)
    adapt_momentum  adapt=bn: the smallest weight of a new scan's statistics (default 0.1)
    coverage     "auto" (default), "full" or "view": see the module's docstring
    sectors      coverage="full" with a checkpoint of a partial view: directions the scan is turned
                 to (default: twice the number of views that tile the turn, 8 for 90 degrees)
    """

    name = "dblidarnet"

    def __init__(self, weights: "str | os.PathLike[str] | None" = None, device: str | None = None,
                 outside: str = "background", num_classes: int | None = None,
                 view: str | None = None, precision: str = "float32", backend: str = "auto",
                 coverage: str = "auto", adapt: str = "none", adapt_prior: float = 0.0,
                 adapt_momentum: float = 0.1, sectors: int | None = None):
        import torch

        from dtsbench.projection import get_view
        from dtsbench.segmenters.dblidarnet import checkpoint as ckpt

        path = Path(weights) if weights is not None else shipped_weights_path()
        if weights is None and not path.exists():
            raise CheckpointError(
                f"{path}: the shipped DBLiDARNet weights are missing; pass weights=PATH "
                "(--weights) or train some with `dtsbench train`"
            )
        if outside not in ("background", "uniform"):
            raise CheckpointError(f"outside must be 'background' or 'uniform', got {outside!r}")
        if coverage not in COVERAGES:
            raise CheckpointError(f"coverage must be one of {', '.join(map(repr, COVERAGES))}, "
                                  f"got {coverage!r}")
        self.coverage = coverage
        self.scored_field = "full"     # what the data scores; the evaluation sets it (see coverage)
        obj = ckpt.load(path)
        try:
            want_view = get_view(view) if view is not None else None
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        ckpt.check_compatible(obj, path, view=want_view, num_classes=num_classes)
        self.path = path
        self.view = ckpt.view_of(obj, path)
        tiles = int(np.ceil(360.0 / self.view.hfov_deg - 1e-9))
        self.sectors = 2 * tiles if sectors is None else int(sectors)
        if not self.view.full_turn and self.sectors < tiles:
            raise CheckpointError(f"sectors={self.sectors}: {tiles} views of {self.view.hfov_deg:g} "
                                  f"degrees are needed to cover the turn")
        self.classes = _class_set(list(obj["classes"]["names"]), obj["classes"].get("name", ""))
        self.meta = obj.get("meta", {})
        mean = np.asarray(obj["norm"]["mean"], np.float32)
        std = np.asarray(obj["norm"]["std"], np.float32)
        if mean.shape != (5,) or std.shape != (5,) or not (std > 0).all():
            raise CheckpointError(f"{path}: bad input normalisation in checkpoint")
        self._mean, self._std = mean, std
        self.model = ckpt.build_model(obj, path)
        if self.model.config.in_channels != 5:
            raise CheckpointError(f"{path}: network takes {self.model.config.in_channels} channels, "
                                  "range images have 5")
        if self.model.config.num_classes != len(self.classes):
            raise CheckpointError(f"{path}: network has {self.model.config.num_classes} outputs for "
                                  f"{len(self.classes)} classes")
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.outside = outside
        if adapt not in ("none", "bn"):
            raise CheckpointError(f"adapt must be 'none' or 'bn', got {adapt!r}")
        self._adapter = None
        if adapt == "bn":
            from dtsbench.segmenters.dblidarnet.bn_adapt import BNAdapter

            try:
                self._adapter = BNAdapter(self.model, prior=adapt_prior, momentum=adapt_momentum)
            except ValueError as exc:
                raise CheckpointError(f"{path}: {exc}") from None
        # backend=auto: chosen by measurement at the size and thread count of each scan (the size
        # depends on the coverage, the thread count on the evaluation); "fast" until then
        self._auto_backend = backend == "auto" and self.device.type == "cpu"
        self._auto_choice: dict[tuple, tuple[str, object]] = {}
        self.backend = "fast" if backend == "auto" else self._check_backend(backend)
        self._precision = precision
        self._runner = None
        if self.device.type == "cpu" and self.backend != "plain":
            from dtsbench.segmenters.dblidarnet.fast import PRECISIONS

            if precision not in PRECISIONS:
                raise CheckpointError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
            self._runner = self._new_runner("numba" if self.backend == "fast-numba" else "torch")
        else:
            if self.device.type != "cpu":
                self.backend = "plain"
            self.model = self.model.to(self.device)

    @staticmethod
    def _check_backend(backend: str) -> str:
        """``backend`` itself, refused in one line if unknown or not installed."""
        from dtsbench.segmenters.dblidarnet.fast import numba_kernels

        if backend not in BACKENDS:
            raise CheckpointError(f"backend must be one of auto, {', '.join(BACKENDS)}, got {backend!r}")
        if backend == "fast-numba":
            try:
                numba_kernels()
            except ImportError as exc:
                raise CheckpointError(f"backend 'fast-numba': {exc}") from None
        return backend

    @property
    def stateless(self) -> bool:
        """Each scan's output depends on that scan alone (not with adapt=bn): copies (``clone``) may
        run on different scans at once in the evaluation's threads. On the CPU only: a GPU runs
        one scan at a time anyway."""
        return self._adapter is None and self.device.type == "cpu"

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
        """A fast CPU runner ("torch" or "numba" kernels) built from the module as it is now."""
        from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet

        return FastDBLiDARNet(self.model, precision=self._precision, kernels=kernels)

    def reset(self) -> None:
        """A new sequence: with adapt=bn, back to the checkpoint's BatchNorm statistics; else no
        state between scans."""
        if self._adapter is not None and self._adapter.steps:
            self._adapter.reset()
            self._refold()

    def _refold(self) -> None:
        """Rebuild the fast runners from the module (after its BatchNorm statistics changed)."""
        def rebuilt(runner):
            return None if runner is None else self._new_runner(runner.kernels)

        fresh: dict[int, object] = {}
        for key, (name, runner) in self._auto_choice.items():
            if runner is not None and id(runner) not in fresh:
                fresh[id(runner)] = rebuilt(runner)
            self._auto_choice[key] = (name, None if runner is None else fresh[id(runner)])
        if self._runner is not None:
            self._runner = fresh.get(id(self._runner)) or rebuilt(self._runner)

    def _choose_backend(self, size: tuple[int, int]) -> None:
        """backend=auto: the fastest CPU backend at ``size`` with torch's present thread count on
        this machine (timed once per size and count, remembered; one runner per backend kept)."""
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
        if self._adapter is not None:
            self._adapter.update(t.to(self.device))
            if self._runner is not None:
                self._refold()
        with torch.inference_mode():
            if self._runner is not None:
                logits = self._runner(t)
            else:
                logits = self.model(t.to(self.device))
            probs = torch.softmax(logits.float(), dim=1)[0].permute(1, 2, 0)
            return probs.cpu().numpy().astype(np.float32, copy=False)

    def active_mode(self) -> str:
        """What the network runs on for this data: "view" or "full" (``coverage``)."""
        mode = self.coverage
        if mode == "auto":
            mode = "view" if self.scored_field == "camera" else "full"
        if self.view.full_turn:
            return "view"          # a full-turn checkpoint: its own view is the turn
        return mode

    def sector_angles(self) -> np.ndarray:
        """coverage="full": the directions (degrees, anticlockwise from +x) turned to face forward."""
        return np.arange(self.sectors) * (360.0 / self.sectors)

    def _probabilities(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, C) probabilities of the points in one pass over the view, and which points it saw."""
        from dtsbench.projection import project

        proj = project(points, self.view)
        probs = self.pixel_probabilities(proj.image)
        return proj.gather(probs, fill=0.0).astype(np.float32, copy=False), proj.in_view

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
            hit = seen > 0
            out[hit] /= seen[hit, None]
            inside = hit
        else:
            out, inside = self._probabilities(points)
        outside = ~inside
        if outside.any():
            c = len(self.classes)
            out[outside] = 1.0 / c if self.outside == "uniform" else 0.0
            if self.outside == "background":
                out[outside, 0] = 1.0
        return out
