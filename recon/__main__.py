"""``python -m recon`` is the ``focalstack`` command line."""

from .cli import main

raise SystemExit(main())
