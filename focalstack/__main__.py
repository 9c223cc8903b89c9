"""``python -m focalstack`` is the ``focalstack`` command line."""

from .recon.cli import main

raise SystemExit(main())
