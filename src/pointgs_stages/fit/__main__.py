"""``python -m pointgs_stages.fit``: runs the fit stage (:func:`pointgs_stages.fit.stage.main`)."""

import sys

from pointgs_stages.fit.stage import main

if __name__ == "__main__":
    sys.exit(main())
