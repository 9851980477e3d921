"""On-disk data set readers, one module per format, found through the ``dtsbench.datasets`` entry points; ``base``
holds the reader interface and ``open_dataset``, ``io`` the file checks every reader shares."""
