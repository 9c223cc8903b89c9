"""One module per ``focalstack`` subcommand, imported lazily by :mod:`focalstack.recon.cli`."""
