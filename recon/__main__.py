"""``python -m focalstack.recon`` is the ``focalstack`` command line too."""

from .cli import main

raise SystemExit(main())
