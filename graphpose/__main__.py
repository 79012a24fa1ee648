"""``python -m graphpose``: the ``graphpose`` command (for an environment whose scripts are not on the PATH)."""

import sys

from graphpose.app.cli.main import main

sys.exit(main())
