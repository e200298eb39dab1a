"""Placeholder: implemented by its own issue."""
from __future__ import annotations

import argparse

from singularity_monitor.cli import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    raise CommandError("not implemented yet")
