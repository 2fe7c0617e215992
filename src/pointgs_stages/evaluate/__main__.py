"""``python -m pointgs_stages.evaluate``: runs the evaluate stage (:func:`pointgs_stages.evaluate.stage.main`)."""

from pointgs_stages.cli import exit_process
from pointgs_stages.evaluate.stage import main

if __name__ == "__main__":
    exit_process(main())
