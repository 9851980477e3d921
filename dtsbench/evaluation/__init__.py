"""The evaluation: agents driven over sequences by the one scan loop (``loop``), scored
(``scorers``, ``records``), resumable (``evaluate``, ``resume``), planned on the machine (``plan``,
``cluster``), timed (``bench``, ``bench_workers``), swept (``sweep``) and drawn (``figures``).

The scores themselves are in ``dtsbench.metrics`` (which imports nothing of this package), the
files, tables and figures in ``dtsbench.outputs``.
"""
