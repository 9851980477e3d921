"""What a run needs of the machine it runs on: ``machine`` (what a timing was taken on), ``threads``,
``progress`` (bars), ``atomic`` (whole-or-nothing writes, the output folder's lock), ``kernels``
(the numba kernels' on-disk cache)."""
