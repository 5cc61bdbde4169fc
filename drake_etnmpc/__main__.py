"""``python -m drake_etnmpc`` is ``drake-etnmpc``."""
import sys

from drake_etnmpc.cli import main

# Guarded: dask's worker processes (spawned for ``sweep``) import the main module again.
if __name__ == "__main__":
    sys.exit(main())
