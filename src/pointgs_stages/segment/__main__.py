"""``python -m pointgs_stages.segment``: runs the segment stage (:func:`pointgs_stages.segment.stage.main`)."""

import sys

from pointgs_stages.segment.stage import main

if __name__ == "__main__":
    sys.exit(main())
