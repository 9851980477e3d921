"""The evaluation: agents driven over sequences by the one scan loop (``loop``), scored (``scorers``,
``records``), resumable (``evaluate``, ``resume``), planned (``plan``, ``cluster``), timed (``bench``),
swept (``sweep``) and drawn (``figures``); the scores are in ``dtsbench.metrics``."""
