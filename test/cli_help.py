"""A command's --help text through the public parser (argparse prints it and exits 0)."""
from __future__ import annotations

import contextlib
import io


def command_help(command: str) -> str:
    from singularity_monitor.commands.main import build_parser

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        build_parser().parse_args([command, "--help"])
    return out.getvalue()
