"""The one-line error rule as the tests check it (a plain module: tests import it by name):
exit code 2, one non-empty stderr line, no traceback."""
from __future__ import annotations


def one_line(code: int, err: str, *words: str) -> str:
    """The single stderr line of a bad-input run, checked to contain ``words``."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w.lower() in lines[0].lower(), lines[0]
    return lines[0]


def bad_usage(capsys, argv) -> str:
    """Run ``python -m singularity_monitor argv`` in-process; its one-line error."""
    from singularity_monitor.commands.main import main

    try:
        code = main(argv)
    except SystemExit as exc:  # a command's own argparse parser exits (play)
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err
