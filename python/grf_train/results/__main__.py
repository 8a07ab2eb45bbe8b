"""``python -m grf_train.results``: regenerate ``docs/results.md``."""

import sys

from grf_train import cli
from grf_train.results import main

if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("results: interrupted; the finished steps are kept and the next run reuses them",
              file=sys.stderr)
        sys.exit(cli.INTERRUPTED)
