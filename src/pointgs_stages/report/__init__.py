"""Report-only code: figures, the metrics page, the 3D viewer, mask diagnostics and sweep tables.

Nothing here is part of the method: these modules read the stages' artifacts (and, for diagnostics, the ground
truth) and write pictures and tables. They may import any stage; no stage imports them.

- :mod:`~pointgs_stages.report.figures`: per-scene pictures of points, ground truth and predictions.
- :mod:`~pointgs_stages.report.metrics_table`: the metrics page (as run beside the oracle grouping).
- :mod:`~pointgs_stages.report.viewer`: every scene of a dataset in 3D on one page that opens from disk, layers to
  switch (its HTML and script in :mod:`~pointgs_stages.report.viewer_page`); :mod:`~pointgs_stages.report.browser`
  drives headless Chromium over the DevTools protocol to test and time it.
- :mod:`~pointgs_stages.report.mask_diagnostics`: purity of the 2D masks against the projected ground truth.
- :mod:`~pointgs_stages.report.sweep`: sweep tables (mean ± std over repeats) and their plots.
- :mod:`~pointgs_stages.report.regroup`: a finished run's cached segments grouped again in one process (the group
  stage and the baseline over several seeds, with setting overrides or on some of its scenes) and scored as
  ``evaluate`` scores them, beside the oracle: grouping settings compared without the DAG's files.
"""
