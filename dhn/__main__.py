"""`python -m dhn` is the `dhn` command."""
import sys

from dhn.launch.cli import main

sys.exit(main())
