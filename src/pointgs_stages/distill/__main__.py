"""``python -m pointgs_stages.distill``: runs the distill stage (:func:`pointgs_stages.distill.stage.main`)."""

from pointgs_stages.cli import exit_process
from pointgs_stages.distill.stage import main

if __name__ == "__main__":
    exit_process(main())
