"""``python -m pointgs_stages.group``: runs the group stage (:func:`pointgs_stages.group.stage.main`)."""

import sys

from pointgs_stages.group.stage import main

if __name__ == "__main__":
    sys.exit(main())
