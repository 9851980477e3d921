"""What a run leaves behind: ``results`` (results.json / .csv), ``tables`` (the terminal tables),
``charts`` (bar charts of the numbers), ``plots`` (pictures of scans), ``recording`` (a Rerun
recording), ``predictions`` (each scan's ``.label`` and ``.npz`` files)."""
