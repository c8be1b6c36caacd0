"""``python -m altitude_lqg.cli <command>``: the same as ``altitude-lqg <command>``."""

import sys

from altitude_lqg.cli.commands import main

sys.exit(main())
