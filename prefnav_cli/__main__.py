"""``python -m prefnav_cli``: the ``prefnav`` command without its console script (``prefnav serve``
starts its worker this way, with the interpreter it runs on)."""
from prefnav_cli.main import app

app(prog_name="prefnav")
