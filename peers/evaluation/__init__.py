"""The offline and online evaluation of the pipeline (``gazegrasp evaluate``, ``gazegrasp vision-eval``).

- :mod:`~peers.evaluation.protocol`: the paper's protocol over subjects, its variants, report.json;
- :mod:`~peers.evaluation.jobs`: the prepare and split jobs and their stored results;
- :mod:`~peers.evaluation.run`: running the jobs of every unit (variant x subject) on an executor;
- :mod:`~peers.evaluation.exec`: the executors (local process pool, Dask);
- :mod:`~peers.evaluation.report`: per-subject entries, summaries, tables, variant comparisons;
- :mod:`~peers.evaluation.plots` (and :mod:`~peers.evaluation.figures`, matplotlib set-up): the report's PNGs;
- :mod:`~peers.evaluation.online`: held-out repetitions through the online pipeline (``evaluate --online``);
- :mod:`~peers.evaluation.vision`: segmentation IoU and CNN feature quality.

The commands themselves are leaves in :mod:`peers.commands`.
"""
