"""On-disk data set readers, one module per format, found through the ``dtsbench.datasets`` entry points."""
from dtsbench.datasets.base import Dataset, Frame, Sequence, open_dataset

__all__ = ["Dataset", "Frame", "Sequence", "open_dataset"]
