"""What a run leaves behind: ``results`` (results.json / .csv), ``tables`` (the terminal tables), ``charts`` (bar
charts), ``plots`` (pictures of scans), ``recording`` (a Rerun recording), ``predictions`` (.label / .npz files)."""
