"""``python -m pointgs_stages.group``: runs the group stage (:func:`pointgs_stages.group.stage.main`)."""

from pointgs_stages.cli import exit_process
from pointgs_stages.group.stage import main

if __name__ == "__main__":
    exit_process(main())
