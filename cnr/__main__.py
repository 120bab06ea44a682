"""``python -m cnr``: the same command line as the ``cnr`` script."""

from cnr.cli import app

app(prog_name="cnr")
