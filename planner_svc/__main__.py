"""``python -m planner_svc``: the same as the ``planner-svc`` command."""

import sys

from planner_svc.cli import main

sys.exit(main())
