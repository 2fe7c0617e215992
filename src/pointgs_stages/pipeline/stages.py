"""The stages in data-flow order: one definition for the rule files (which overrides reach which artifact, the
order of a variant's overrides in its directory name) and for ``tests/test_layout.py`` (what a stage may import)."""

from __future__ import annotations

#: The chain's stages in data-flow order, each with the stages its artifacts are computed from (direct inputs; the
#: rest follows transitively). An override of a stage's section affects that stage and every stage downstream of it
#: here, and nothing else: align reads the Gaussians that render kept (after the consistency check), not the
#: clusters, so a variant of segment, distill or cluster (or of their seeds) reuses the alignment, and a variant of
#: render (the check off) reuses the fit. ``vote`` (direct mask voting, cluster.method=vote; its code is in
#: ``pointgs_stages.ablation``) feeds cluster: its parameters change the labels.
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "partition": (), "project": ("partition",), "fit": ("project",), "render": ("fit",), "segment": ("render",),
    "distill": ("segment",), "vote": ("segment",), "cluster": ("distill", "vote"), "align": ("render",),
    "transfer": ("align", "cluster"), "group": ("transfer",), "evaluate": ("group",),
}  # fmt: skip
#: Sections that form no part of the chain: the baseline depends on ingest only (and, with ``grouping: learned``,
#: on ``group.learned``).
SIDE_STAGES: tuple[str, ...] = ("baseline",)
#: The stages whose sections a variant may override, in the order a variant's overrides take in its name.
VARIANT_STAGES: tuple[str, ...] = (*STAGE_INPUTS, *SIDE_STAGES)
#: Every stage in data-flow order: ingest (which has no config section; it reads what the dataset declares), the
#: chain, the side stages. A stage module imports only stages before it (the baseline imports the group stage's
#: learned grouping).
STAGE_ORDER: tuple[str, ...] = ("ingest", *VARIANT_STAGES)


def upstream_stages(stage: str) -> set[str]:
    """``stage`` and every chain stage whose artifacts it is computed from, directly or not."""
    found, todo = set(), [stage]
    while todo:
        current = todo.pop()
        if current not in found:
            found.add(current)
            todo.extend(STAGE_INPUTS[current])
    return found


#: The stages of the ablation's projection-only path (no 3D-GS): masks on the projected point images, labels by the
#: vote stage's rule, grouped and scored (workflow/rules/ablation.smk).
PROJECTION_CHAIN: tuple[str, ...] = ("partition", "project", "segment", "vote", "group", "evaluate")
