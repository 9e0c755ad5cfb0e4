"""What a solve returns: :class:`~servocon.results.result.Result`, built from a computed motion by
:mod:`.postprocess`, shown by :mod:`.plotting` and :mod:`.display`."""
