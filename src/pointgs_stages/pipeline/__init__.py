"""The workflow's glue in Python: which stage a config section belongs to, dataset variants, sweeps and ablations.

The rule files (``workflow/rules/*.smk``) call into this package; it imports no stage, so editing it reruns no job
(no stage's code hash covers it), and its logic is unit-tested (``tests/test_variants.py``,
``tests/test_snakemake_patches.py``).

Modules:

* ``stages``: one record per stage, in data-flow order: its config section's dataclass, the stages its artifacts
  are computed from, and its rules' threads, memory, run time and priority (read by the rule files and the tests).
* ``variants``: the variant mini-language (``demo~cluster.scale_gate=0.3``), the merged config section of a stage
  for a dataset variant, and the directory that holds a stage's artifacts.
* ``sweeps``: the sweep files (``config/sweeps/*.yaml``) and the ablation (``config/ablation.yaml``) as rows of
  variants, checked against ``workflow/schemas/sweep.schema.yaml`` and ``ablation.schema.yaml``.
* ``snakemake_patches``: every patch of the installed Snakemake (the benchmark sampling interval, one pending
  wake-up of the scheduler), each with why it exists and a check that the name it patches is still there; applied
  by ``workflow/rules/common.smk``.
"""
