"""`python -m agents.cli` is `dreamgrasp`."""

import sys

from agents.cli import main

sys.exit(main())
