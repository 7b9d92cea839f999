"""``python -m planner_replay``: the same as the ``planner-replay`` command."""

import sys

from .cli import main

sys.exit(main())
