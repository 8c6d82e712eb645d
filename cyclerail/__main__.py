"""``python -m cyclerail`` = the ``cyclerail`` command."""

import sys

from cyclerail.cli import main

sys.exit(main())
