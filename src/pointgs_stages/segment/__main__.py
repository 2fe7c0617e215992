"""``python -m pointgs_stages.segment``: runs the segment stage (:func:`pointgs_stages.segment.stage.main`)."""

from pointgs_stages.cli import exit_process
from pointgs_stages.segment.stage import main

if __name__ == "__main__":
    exit_process(main())
