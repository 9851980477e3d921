"""What a run needs of the machine it runs on, below every stage of the pipeline.

``machine`` (the CPU, cores and load a timing was taken on), ``threads`` (torch's and numba's
thread counts), ``progress`` (bars on a terminal, plain lines elsewhere), ``atomic`` (writes that
land whole or not at all, and the lock on an output folder), ``kernels`` (whether the numba
kernels' on-disk cache is built).
"""
