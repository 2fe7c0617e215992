"""``python -m pointgs_stages.distill``: runs the distill stage (:func:`pointgs_stages.distill.stage.main`)."""

import sys

from pointgs_stages.distill.stage import main

if __name__ == "__main__":
    sys.exit(main())
