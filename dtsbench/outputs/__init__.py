"""What a run leaves behind: files, tables and figures, written from its records and outputs.

``results`` (results.json / results.csv, written atomically), ``tables`` (the terminal tables),
``charts`` (bar charts of the numbers: iou.png, consistency.png, sweep.png), ``plots`` (pictures
of scans: the range-image strip and the bird's-eye view), ``recording`` (a Rerun recording of a
run), ``predictions`` (each scan's labels as ``.label`` files and its probabilities as ``.npz``).
"""
