"""``python -m drake_etnmpc`` is ``drake-etnmpc``."""
import sys

from .cli import main

sys.exit(main())
