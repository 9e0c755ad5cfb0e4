"""``python -m servocon.cli``: the ``servocon`` command."""

from servocon.cli.app import run

run()
