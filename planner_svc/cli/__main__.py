"""``python -m planner_svc.cli``: the same as the ``planner-svc`` command."""

import sys

from planner_svc.cli.app import main

sys.exit(main())
