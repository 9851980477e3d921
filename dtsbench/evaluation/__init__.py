"""The evaluation: agents driven over sequences by the scan loop (``loop``), scored (``scorers``), resumable
(``evaluate``, ``resume``), planned (``plan``, ``cluster``), timed (``bench``) and swept (``sweep``)."""
