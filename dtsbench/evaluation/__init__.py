"""The evaluation: the loop that drives reader -> stream -> segmenter -> fusers -> scorers -> report.

``loop`` (``evaluate``, ``run_sequence``: one sequence scan by scan), ``resolve`` (the data and
the agent), ``records`` (records and totals), ``resume`` (what a rerun must find unchanged),
``predictions`` (``--save-predictions``), ``bench`` (``dtsbench bench``: time per stage),
``streaming_clock`` (which scans a single worker takes, when its outputs are ready),
``scorers`` (temporal consistency, and streaming IoU with the fusers replayed on the clock),
``figures`` (``evaluate --figures``: a window of the agent rerun and drawn by ``dtsbench.plots``).

The scores themselves are in ``dtsbench.metrics`` (which imports nothing of this package), the
results files and tables in ``dtsbench.report``; ``dtsbench.evaluate`` re-exports the public names.
"""
