"""Evaluation of unsupervised semantic segmentation: the Hungarian-matched protocol of GrowSP / LogoSP / PointDC.

Protocol (dataset level, the headline numbers):

1. One confusion histogram ``hist[c, p]`` = number of points of ground-truth class ``c`` predicted as id ``p``,
   accumulated over every evaluated point of every scene of the dataset. Points whose ground truth is the ignore
   label (-1) are dropped before counting. With ``drop_clutter`` the S3DIS ``clutter`` class is turned into the
   ignore label as well and the remaining 12 classes are renumbered (as GrowSP and LogoSP evaluate S3DIS).
2. One Hungarian match over that histogram (``scipy.optimize.linear_sum_assignment``, maximising the number of
   matched points): each ground-truth class receives at most one predicted id and each predicted id at most one
   class. With more predicted ids than classes (a rectangular histogram) the extra ids stay unmatched and every
   point they hold counts as an error. Predicted ids < 0 (unassigned points) are errors too.
3. Metrics, with ``tp_c`` the points of class ``c`` carrying the id matched to ``c``, ``gt_c`` the class's points
   and ``pred_c`` the points carrying the id matched to ``c``:

   * ``oAcc = sum_c tp_c / sum_c gt_c`` (matched points over all evaluated points);
   * ``acc_c = tp_c / gt_c`` and ``mAcc`` the mean of ``acc_c`` over classes present in the ground truth;
   * ``IoU_c = tp_c / (gt_c + pred_c - tp_c)``;
   * ``mIoU`` = nanmean of ``IoU_c``, where ``IoU_c`` is NaN (and so excluded) for every class that has no
     ground-truth point among the evaluated points. A class that is present but received no predicted id (more
     classes than ids) has IoU 0 and counts. A predicted id matched to an absent class is not scored as a class,
     but its points are still errors of the classes they truly belong to (they lower those classes' IoU and
     accuracy, and oAcc). So a partial scene with 9 of the 13 S3DIS classes is scored over its 9 classes.

The per-scene matched variant (``per_scene_matched``; a diagnostic, not the headline): the same metrics, but the
Hungarian match is solved separately for each scene, either on the raw per-scene ``segments`` (many segments vs K
classes, one-to-one, so every segment beyond the K matched ones is an error) or on the dataset-level ``pred``
(an upper bound showing how much the dataset-level grouping loses against a per-scene oracle grouping). Both are
reported per scene and averaged over scenes (the plain mean of the per-scene mIoU / oAcc / mAcc).

The oracle grouping (``oracle_grouping``; a diagnostic that reads the ground truth, never a result): every per-scene
segment takes the majority ground-truth class of its labelled points, and the same metrics are computed with no
match (the segment's class is its prediction). It bounds what any grouping of these segments into classes can reach,
so ``miou`` against ``oracle_grouping.miou`` says how much the grouping loses and how much the segments allow.

Fragmentation (``fragmentation``; a diagnostic that reads the ground truth): per true class, the share of its points
in the predicted class holding most of them (``completeness``) and how many per-scene segments, largest first, hold
90 % of them (``segments_for_90``), per scene in per_scene.json and over the dataset in miou.json (see
:func:`fragmentation` for the averaging). A floor that lands in three classes has a low completeness even where the
Hungarian match gives it a fair IoU; a floor in 25 segments shows why.

Scene spread (``scene_spread``; needs no ground truth, so it is written for unlabelled data too): per predicted
class, the scene holding most of its points and its share, and the effective number of scenes it spreads over (exp
of the entropy of its points over the scenes); ``classes_in_one_scene`` counts those holding 90 % or more of their
points in one scene (:mod:`~pointgs_stages.evaluate.scene_spread`). A grouping that names the rooms apart, each room
with classes of its own, shows there even where nothing is labelled.

Unlabelled data (no scene has a labelled point: a user's own ``format: ply`` scan without a label column, the
ScanNet test split): nothing is scored. ``miou.json`` says ``"labelled": false`` and holds the predicted classes'
sizes (:func:`unlabelled_summary`), no metric; the confusion PNG is a bar chart of those sizes. A labelled dataset's
files say ``"labelled": true``.

CLI::

    python -m pointgs_stages.evaluate --classes results/{ds}/classes.h5 --gt a/gt.h5 --gt b/gt.h5 \
        --metrics results/{ds}/miou.json --per-scene results/{ds}/per_scene.json \
        --confusion results/{ds}/confusion.png --config '{"drop_clutter": false}'

Modules:

- :mod:`~pointgs_stages.evaluate.metrics`: the confusion histogram, the Hungarian match, the metrics computed from
  the histogram, the oracle grouping and :func:`evaluate_dataset` (the dataset-level protocol with its per-scene
  variants).
- :mod:`~pointgs_stages.evaluate.fragments`: the fragmentation diagnostics, :func:`fragment_counts` beside the
  obviously correct :func:`fragment_counts_reference` its tests compare it with, and :func:`fragmentation`.
- :mod:`~pointgs_stages.evaluate.scene_spread`: :func:`scene_spread`, with :func:`class_scene_points` beside its
  loop reference :func:`class_scene_points_reference`.
- :mod:`~pointgs_stages.evaluate.stage`: :class:`EvaluateConfig`, every scene's ground truth checked against the
  others (``gt.h5`` and ``classes.h5`` themselves are read by :mod:`pointgs_stages.io.labels`), the unlabelled
  summary, the PNGs, the JSON files, ``run`` and ``main``.

This ``__init__`` re-exports the public names of those modules (``from pointgs_stages.evaluate import
evaluate_labels``, ``evaluate.evaluate_dataset``).
"""

from pointgs_stages.evaluate.fragments import (
    COVER_PERCENT,
    FRAGMENTATION_NOTE,
    fragment_counts,
    fragment_counts_reference,
    fragmentation,
)
from pointgs_stages.evaluate.metrics import (
    compact_ids,
    confusion_histogram,
    drop_class,
    evaluate_dataset,
    evaluate_labels,
    hungarian_match,
    matched_histogram,
    metrics_from_histogram,
    oracle_grouping,
    unassigned_per_class,
)
from pointgs_stages.evaluate.scene_spread import (
    ONE_SCENE_PERCENT,
    class_scene_points,
    class_scene_points_reference,
    scene_spread,
)
from pointgs_stages.evaluate.stage import (
    PROTOCOL,
    EvaluateConfig,
    main,
    plot_class_sizes,
    plot_confusion,
    run,
    unlabelled_summary,
    write_json,
)

__all__ = [
    "COVER_PERCENT", "FRAGMENTATION_NOTE", "ONE_SCENE_PERCENT", "PROTOCOL", "EvaluateConfig", "class_scene_points",
    "class_scene_points_reference", "compact_ids", "confusion_histogram", "drop_class", "evaluate_dataset",
    "evaluate_labels", "fragment_counts", "fragment_counts_reference", "fragmentation", "hungarian_match", "main",
    "matched_histogram", "metrics_from_histogram", "oracle_grouping", "plot_class_sizes", "plot_confusion",
    "run", "scene_spread", "unassigned_per_class", "unlabelled_summary", "write_json",
]  # fmt: skip
