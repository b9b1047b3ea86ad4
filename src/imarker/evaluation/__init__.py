"""Evaluation harness: metrics, the paper's experiments on simulated scenes, recorded data with
motion-capture ground truth, reports (Markdown, CSV, PNG) and batch processing.

Modules:

- :mod:`~imarker.evaluation.metrics`: pose/rotation error, corner RMSE, detection and
  false-positive matching, Wilson 95 % intervals.
- :mod:`~imarker.evaluation.experiments`: ``pose-vs-angle``, ``range-vs-angle``, ``low-light``,
  ``profile`` (the paper's section 4) on :mod:`imarker.sim` scenes.
- :mod:`~imarker.evaluation.report`: Markdown, CSV and matplotlib PNG output.
- :mod:`~imarker.evaluation.recorded`: TUM ground truth, time association, fixed transforms.
- :mod:`~imarker.evaluation.batch`: many recordings through a process pool or Ray.

matplotlib (``pip install 'imarker[eval]'``) and Ray (``imarker[ray]``) are imported only by
the functions that need them.
"""
