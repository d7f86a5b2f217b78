"""Allow ``python -m cdpr_dq.cli``."""

import sys

from cdpr_dq.cli import main

sys.exit(main())
