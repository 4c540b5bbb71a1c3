"""``python -m firmware_sim`` is ``heli-rig``."""
import sys

from .cli import main

sys.exit(main())
