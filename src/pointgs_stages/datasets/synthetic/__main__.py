"""``python -m pointgs_stages.datasets.synthetic``: generates the synthetic dataset
(:func:`pointgs_stages.datasets.synthetic.generate.main`)."""

import sys

from pointgs_stages.datasets.synthetic.generate import main

if __name__ == "__main__":
    sys.exit(main())
