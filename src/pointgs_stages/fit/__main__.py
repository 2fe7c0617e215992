"""``python -m pointgs_stages.fit``: runs the fit stage (:func:`pointgs_stages.fit.stage.main`)."""

from pointgs_stages.cli import exit_process
from pointgs_stages.fit.stage import main

if __name__ == "__main__":
    exit_process(main())
