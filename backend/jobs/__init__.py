"""Jobs: kinds registered by name (`registry`), created and claimed as rows (`service`), run
by a worker (`runner`) on the Dask cluster (`executor`).

Importing the package registers the built-in kinds, so that `registry` can look them up
without importing the modules that register into it.
"""

from . import kinds, scoring  # noqa: F401
