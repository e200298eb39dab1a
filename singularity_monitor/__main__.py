"""python -m singularity_monitor <command> ..."""
import sys

try:  # a Ctrl-C while the package imports is exit 130 too, not a traceback
    from singularity_monitor.commands.main import main

    code = main()
except KeyboardInterrupt:
    code = 130
sys.exit(code)
