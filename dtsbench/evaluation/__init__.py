"""The evaluation: agents driven over sequences by the one scan loop, scored, timed, compared.

``loop`` (the scan loop: a sequence's scans through an agent, one ``ScanOutput`` each),
``plan`` (how a run uses the machine: serial, scans in threads, Ray tasks), ``scorers`` (IoU,
temporal consistency, streaming IoU; one sequence scored), ``records`` (records and totals),
``evaluate`` (``evaluate``: every sequence, resumable, the ``Results``), ``resolve`` (the data
and the agent), ``resume`` (what a rerun must find unchanged, the lock on ``--out``),
``cluster`` (the sequences as Ray tasks), ``streaming_clock`` (which scans a single worker takes
and when its outputs are ready), ``bench`` and ``bench_workers`` (``dtsbench bench``),
``figures`` (a window of scans drawn), ``sweep`` (``dtsbench sweep``: a fuser's options over a
grid on one recording of the segmenter's outputs).

The scores themselves are in ``dtsbench.metrics`` (which imports nothing of this package), the
files, tables and figures in ``dtsbench.outputs``.
"""
