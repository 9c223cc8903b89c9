"""One module per ``focalstack`` subcommand, imported lazily by :mod:`recon.cli`."""
