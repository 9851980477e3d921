"""What an evaluation runs: the data set (a path, a Dataset or an embedded benchmark) and the agent on it."""
from __future__ import annotations

import os
from typing import Any, Mapping

from dtsbench.agent import Agent, build_agent
from dtsbench.datasets.base import Dataset
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.labels import ClassSet


def resolve_data(data: Any = None, benchmark: str | None = None, split: str = "test", progress: bool = False):
    """A path (or Dataset) to evaluate: ``data``, else the named (or default) embedded benchmark."""
    if data is not None and benchmark is not None:
        raise DtsbenchError("give either a data path or a benchmark name, not both")
    if data is not None:
        return data
    try:
        from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path
    except ImportError as exc:
        raise DtsbenchError(f"the embedded benchmark is not available ({exc}); give --data PATH") from exc
    return benchmark_path(benchmark or DEFAULT_BENCHMARK, split, progress=progress)


def open_for(data: Any, seg_classes: ClassSet | None, classes: str | None, format: str | None = None,
             data_opts: Mapping[str, Any] | None = None) -> Dataset:
    """Open ``data`` on the class set the segmenter predicts (or ``classes``), or refuse clearly;
    ``data_opts``: the reader's own options (``open_dataset``'s ``options``)."""
    want = classes or (seg_classes.name if seg_classes is not None else None)
    if isinstance(data, Dataset):
        ds = data
    else:
        from dtsbench.datasets.base import open_dataset
        try:
            ds = open_dataset(data, format=format, classes=want, options=data_opts)
        except DataError:
            if want is None:
                raise
            # A reader with one class set may refuse any ``classes`` argument: open it plainly
            # and check below that its class set is the one asked for.
            ds = open_dataset(data, format=format, options=data_opts)
    where = getattr(ds, "root", data)
    if want is not None and ds.classes.name != want:
        raise DtsbenchError(f"{where}: the data is scored on class set {ds.classes.name!r} "
                            f"({', '.join(ds.classes.names)}) and offers no {want!r} reduction; "
                            "pass --classes with a class set it offers, or a segmenter trained for it")
    if seg_classes is not None and tuple(seg_classes.names) != tuple(ds.classes.names):
        raise DtsbenchError(f"{where}: the segmenter predicts {seg_classes.name!r} ({', '.join(seg_classes.names)}) "
                            f"but the data is scored on {ds.classes.name!r} ({', '.join(ds.classes.names)})")
    return ds


def with_weights(segmenter_opts: Mapping[str, Any] | None, weights: str | os.PathLike[str] | None) -> dict:
    """The segmenter's options with the checkpoint ``weights`` (when given) as its ``weights`` option."""
    opts = dict(segmenter_opts or {})
    if weights is not None:
        opts["weights"] = os.fspath(weights)
    return opts


def open_agent(segmenter: Any, fusers: Any, segmenter_opts: Mapping[str, Any] | None = None,
               fuser_opts: Mapping[str, Mapping[str, Any]] | None = None, *,
               weights: str | os.PathLike[str] | None = None, data: Any = None,
               benchmark: str | None = None, split: str = "test", classes: str | None = None,
               format: str | None = None, data_opts: Mapping[str, Any] | None = None,
               progress: bool = False) -> tuple[Agent, Dataset, Any]:
    """(agent, dataset, source path or Dataset); ``weights`` goes to the segmenter as its
    ``weights`` option; a segmenter without a class set of its own (the oracle) takes the data's."""
    agent = build_agent(segmenter, fusers, with_weights(segmenter_opts, weights), fuser_opts)
    seg = agent.segmenter
    source = resolve_data(data, benchmark, split, progress=progress)
    dataset = open_for(source, getattr(seg, "classes", None), classes, format, data_opts)
    if getattr(seg, "classes", None) is None:
        seg.classes = dataset.classes  # a segmenter that follows the data (the oracle)
    if hasattr(seg, "scored_field"):
        seg.scored_field = getattr(dataset, "scored_field", "full")   # DBLiDARNet's coverage="auto"
    return agent, dataset, source
