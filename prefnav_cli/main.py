"""The ``prefnav`` command: one typer app, a sub-app or command per package.

Each ``*_cmds`` module owns its commands; this file only assembles them, so parts of the
project can add commands without touching each other.
"""
from __future__ import annotations

import importlib

import typer

app = typer.Typer(help="prefnav: adaptable RL navigation tuned to human preference.", no_args_is_help=True,
                  add_completion=False)



@app.callback()
def _root() -> None:
    """prefnav: adaptable RL navigation tuned to human preference (Choi et al., ICRA 2020)."""


# (module, sub-app name or None to merge its commands at top level)
_PARTS = [
    ("prefnav_cli.sim_cmds", "sim"),
    ("prefnav_cli.policy_cmds", None),
    ("prefnav_cli.preference_cmds", None),
    ("prefnav_cli.server_cmds", None),
    ("prefnav_cli.bots_cmds", None),
]

for _module, _name in _PARTS:
    try:
        _mod = importlib.import_module(_module)
    except ModuleNotFoundError as exc:
        if exc.name != _module:
            raise
        continue
    if _name:
        app.add_typer(_mod.app, name=_name)
    else:
        app.registered_commands.extend(_mod.app.registered_commands)
        app.registered_groups.extend(_mod.app.registered_groups)


if __name__ == "__main__":
    app()
