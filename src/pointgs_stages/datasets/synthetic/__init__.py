"""Procedural indoor rooms in the S3DIS on-disk layout: the embedded ``demo`` dataset.

Each room is an axis-aligned box (z up, floor at z = 0) furnished with every S3DIS class: floor, ceiling, four walls
with doors and windows (separate instances in the wall plane) and boards hung flat on them (less than 1 cm in front
of the wall, another colour: the paper's motivating hard case), beams under the ceiling, columns in corners, tables
(top + legs) with chairs (seat, back, legs) around them, a sofa and bookcases (with shelves and books) against the
walls, and clutter on the tables and on the floor.

Points are sampled uniformly on visible surfaces only (area-proportional): surfaces inside or touching another solid
(the floor under a sofa, the wall behind a bookcase or board, the table top under a laptop) and faces pressed
against the room's shell or facing the floor are removed, then exactly ``points_per_room`` points are drawn.
Positions get scanner-like noise (4 mm along the normal, 1.5 mm isotropic); colours get texture (floor and ceiling
tiles, wood grain, board frames, window mullions), shading from a light under the ceiling, and noise.

Output (``root/Area_1/room_<i>/Annotations/<class>_<j>.txt``, lines ``x y z r g b`` in metres and 0-255) is read by
the ``s3dis`` reader with scene ids ``Area_1_room_<i>``; ``root/manifest.json`` lists rooms, sizes, wall planes,
instances, classes, seed, preset and point counts. Everything is deterministic given the seed: room ``i`` depends
only on ``(seed, i, preset)``, and the files are byte-identical across runs.

CLI::

    python -m pointgs_stages.datasets.synthetic --manifest data/demo/manifest.json \\
        --config '{"rooms": 3, "seed": 0, "points_per_room": 100000, "preset": "default"}'

Modules:

* :mod:`~pointgs_stages.datasets.synthetic.generate`: presets, ``SyntheticConfig``, room sizes,
  ``generate_room``, ``generate_dataset`` (the atomic writer), ``run`` and ``main``.
* :mod:`~pointgs_stages.datasets.synthetic.room`: ``_Room``, the builder of one room (``build`` puts every class in).
* :mod:`~pointgs_stages.datasets.synthetic.shell`: ``_RoomShell``: surface primitives, wall frames, free-space
  bookkeeping, floor, ceiling, walls, columns and beams.
* :mod:`~pointgs_stages.datasets.synthetic.wall_fixtures`: doors, windows and boards.
* :mod:`~pointgs_stages.datasets.synthetic.furniture`: bookcases, sofa, tables with chairs, clutter.
* :mod:`~pointgs_stages.datasets.synthetic.sampling`: visible-surface sampling, scanner noise and shading.
* :mod:`~pointgs_stages.datasets.synthetic.materials`: colour palettes, jitter and surface textures.
* :mod:`~pointgs_stages.datasets.synthetic.geometry`: sampled surfaces and solid boxes.
* :mod:`~pointgs_stages.datasets.synthetic.text_format`: the vectorised ``x y z r g b`` text writer.
"""
