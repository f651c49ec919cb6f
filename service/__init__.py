"""The HTTP service around the ``fracture`` engine: FastAPI app, worker pool, job store and cache.

Importing this package is cheap on purpose: worker processes import ``service.jobs.worker``
and must not pull in the web stack.
"""

__version__ = "0.1.0"
