"""The host runtime: controllers, the fixed-rate loop, safety, metrics, logging, command line.

Knows loops, control, safety and metrics, never a transport's internals.
"""
import os as _os

# Threaded BLAS on 2 cores made small matrix calls 10-20x slower and erratic
# (controllers-notes.md); set before numpy is first imported by any submodule.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
