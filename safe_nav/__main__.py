"""``python -m safe_nav``: the ``safe-nav`` command."""

import sys

from safe_nav.cli import main

sys.exit(main())
