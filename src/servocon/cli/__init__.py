"""The ``servocon`` command (:mod:`servocon.cli.app`), its shared options and its report of failures."""
