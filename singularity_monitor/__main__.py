"""python -m singularity_monitor <command> ..."""
import sys

from singularity_monitor.cli import main

sys.exit(main())
