"""``python -m servocon.cli``: the ``servocon`` command."""

import sys

from servocon.cli.app import main

sys.exit(main())
