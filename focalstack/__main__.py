"""``python -m focalstack`` is the ``focalstack`` command line."""

from focalstack.cli import main

raise SystemExit(main())
