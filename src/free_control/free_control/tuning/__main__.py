"""``python -m free_control.tuning``: the tuning CLI."""
import sys

from free_control.tuning.cli import main

sys.exit(main())
