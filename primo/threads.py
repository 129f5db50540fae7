"""How many threads the numerical libraries may use: one helper, one meaning.

A frame's systems and the embedding's products are small: on a shared laptop-class
CPU, thread pools hand work back and forth for longer than the work takes (one thread
ran the default scene's frames 2 to 5 times faster than the default pool; an embedding
product of 1.7 ms took 60 ms under load with threads).
"""
from __future__ import annotations

import contextlib

from threadpoolctl import threadpool_limits


def thread_limit(n: int = 1) -> contextlib.AbstractContextManager:
    """A context manager limiting every BLAS (OpenBLAS, MKL) and OpenMP thread pool to ``n`` threads.

    Parameters
    ----------
    n : int
        Threads per pool; 0 leaves the libraries' default (no limit).

    Only libraries loaded when the context is entered are limited (threadpoolctl's rule):
    a caller that loads one later (e.g. MKL for Pardiso) loads it first to include it.
    """
    return contextlib.nullcontext() if n == 0 else threadpool_limits(limits=n)
